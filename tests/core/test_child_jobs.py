"""A child job followed line by line and stopped with everything it started."""

import os
import sys
import time

from support import process_running

from pipeline.core import ChildJob, progress_fraction


def test_progress_lines_give_the_fraction_and_the_last_error_is_the_message():
    script = (
        "import sys\nfor i in range(1, 5):\n    print(f'work {i}/4 it')\n"
        "print('error: bad input', file=sys.stderr)\nsys.exit(2)"
    )
    job = ChildJob([sys.executable, "-c", script])
    assert job.wait() == 2
    assert job.lines == ["work 1/4 it", "work 2/4 it", "work 3/4 it", "work 4/4 it", "error: bad input"]
    assert job.fraction == 1.0 and job.error_message() == "bad input"
    assert progress_fraction("render 3/12 views (25.0%)") == 0.25
    assert progress_fraction("no numbers") is None and progress_fraction("0/0") is None


def test_stop_ends_the_child_and_the_processes_it_started():
    # the child starts a grandchild that ignores SIGTERM, says so, and waits
    grandchild = (
        "import signal, time\nsignal.signal(signal.SIGTERM, signal.SIG_IGN)\n"
        "print('ready', flush=True)\ntime.sleep(600)"
    )
    script = (
        "import subprocess, sys, time\n"
        f"p = subprocess.Popen([sys.executable, '-c', {grandchild!r}], stdout=subprocess.PIPE, text=True)\n"
        "p.stdout.readline()\n"
        "print('grandchild', p.pid, flush=True)\n"
        "time.sleep(600)\n"
    )
    job = ChildJob([sys.executable, "-c", script])
    while not any(line.startswith("grandchild") for line in job.lines):
        assert job.process.poll() is None, job.lines
        job.poll(timeout=1.0)
    pid = int(next(line for line in job.lines if line.startswith("grandchild")).split()[1])
    os.kill(pid, 0)  # alive before the stop
    job.stop()
    job.process.wait(timeout=60)
    while job.returncode is None:
        job.poll(timeout=0.1)
    assert job.returncode != 0
    # the grandchild outlived its SIGTERM and was killed with the group once the child ended
    deadline = time.monotonic() + 60
    while process_running(pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not process_running(pid), f"process {pid} of the stopped job is still running"
