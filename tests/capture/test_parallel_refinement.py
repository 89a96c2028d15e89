"""A refined capture in several processes: the take cut into segments that agree with the
one-process refinement, one progress line, and Ctrl-C or SIGTERM ends every worker and
leaves no take behind."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from support import ASSETS, REPO, ok, run_cli, write_masks

from pipeline.capture import capture
from pipeline.capture.parallel_refinement import OVERLAP, segment_ends
from pipeline.core import ChildJob, PipelineError
from pipeline.render.dataset import open_dataset

CALIB = ASSETS / "calib" / "pose2sim_Calib_scene.toml"


@pytest.mark.parametrize("total, workers, longest", [(24, 2, 128), (50, 2, 128), (1000, 2, 128), (300, 3, 64)])
def test_segments_are_balanced_and_cover_the_take(total, workers, longest):
    ends = segment_ends(total, workers, longest)
    assert ends[-1] == total and ends == sorted(set(ends))
    assert len(ends) % workers == 0
    # each segment refines its frames and the warm-up before it (the first has none)
    work = [ends[0]] + [e - s + OVERLAP for s, e in zip(ends, ends[1:])]
    assert len(set(work[:-1])) <= 1 and work[-1] <= work[0]
    assert max(work) <= longest + OVERLAP
    assert min(e - s for s, e in zip([0, *ends], ends)) >= OVERLAP


def test_a_short_take_is_one_segment():
    assert segment_ends(20, 2, 128) == [20]
    assert segment_ends(0, 2, 128) == []


def test_two_workers_agree_with_one(trained, tmp_path):
    frames = 24  # two segments: frames 0-15, and 16-23 tracked from frame 8
    assert segment_ends(frames, 2, 128) == [16, 24]
    write_masks(open_dataset(trained / "test"), tmp_path / "masks", limit=frames)
    runs = {}
    for workers in ("1", "2"):
        args = ["--masks", tmp_path / "masks", "--out", tmp_path / workers, "--smooth", "0", "--fps", "20"]
        refine = ["--refine", "--refine-passes", "1", "--workers", workers]
        runs[workers] = ok(run_cli("capture", trained / "model", "--cameras", CALIB, *args, *refine))
    proc = ok(
        run_cli(
            "evaluate",
            "--asf",
            tmp_path / "1" / "actor.asf",
            tmp_path / "1" / "capture_raw.amc",
            tmp_path / "2" / "capture_raw.amc",
        )
    )
    agreement = json.loads(proc.stdout)
    assert agreement["frames"] == frames
    assert agreement["bone_axis_deg"] < 0.5
    # one progress line, advanced segment by segment: a segment's frames before the whole take
    lines = [ln for ln in runs["2"].stderr.splitlines() if ln.startswith("capture ")]
    done = [int(ln.split()[1].split("/")[0]) for ln in lines]
    assert all(ln.split()[1].endswith(f"/{frames}") for ln in lines)
    assert done[-1] == frames and done[0] in (8, 16) and done == sorted(done)


def _children(pid: int) -> list[int]:
    path = Path(f"/proc/{pid}/task/{pid}/children")
    return [int(p) for p in path.read_text().split()] if path.exists() else []


def _alive(pid: int) -> bool:
    """Whether process ``pid`` runs (a zombie, dead but not yet reaped, does not)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state not in ("Z", "X")


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _poll(condition, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.1)
    pytest.fail(f"timed out after {timeout} s waiting for {what}")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize(
    "target, signum, code, last",
    [
        ("capture", signal.SIGINT, 130, "interrupted"),  # Ctrl-C
        ("capture", signal.SIGTERM, 130, "interrupted"),  # the add-on's Esc
        ("worker", signal.SIGKILL, 2, "error: a refinement worker"),  # e.g. out of memory
    ],
)
def test_stopping_a_parallel_capture_ends_its_workers_and_leaves_no_take(trained, tmp_path, target, signum, code, last):
    write_masks(open_dataset(trained / "test"), tmp_path / "masks", limit=40)
    take = tmp_path / "take"
    command = [sys.executable, "-m", "pipeline", "capture", str(trained / "model"), "--cameras", str(CALIB)]
    command += ["--masks", str(tmp_path / "masks"), "--out", str(take), "--refine", "--workers", "2"]
    proc = subprocess.Popen(
        command,
        cwd=REPO,
        env={**os.environ, "PYTHONPATH": str(REPO)},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        # a test run started in the background ignores Ctrl-C, and so would the capture
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        workers = _poll(lambda: len(_children(proc.pid)) == 2 and _children(proc.pid), 120, "two workers")
        # both refining (a worker that only started has next to no CPU time)
        _poll(lambda: all(_cpu_seconds(w) > 1.0 for w in workers), 300, "the workers to refine")
        assert proc.poll() is None
        os.kill(proc.pid if target == "capture" else workers[0], signum)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    stderr = proc.stderr.read()
    assert proc.returncode == code, stderr[-3000:]
    assert "Traceback" not in stderr and stderr.strip().splitlines()[-1].startswith(last), stderr[-3000:]
    _poll(lambda: not any(_alive(w) for w in [*workers, *_children(proc.pid)]), 30, "the workers to end")
    assert not take.exists()
    assert [p.name for p in tmp_path.iterdir()] == ["masks"]  # no temporary take beside it


def test_workers_below_one_are_refused(trained, tmp_path):
    with pytest.raises(PipelineError, match="--workers must be 1 or more"):
        capture(trained / "model", CALIB, tmp_path / "take", masks_dir=tmp_path, refine=True, workers=0)
    assert not (tmp_path / "take").exists()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_the_add_ons_stop_ends_a_parallel_capture_and_leaves_no_take(trained, tmp_path):
    """The add-on's Esc signals the job's whole process group (``ChildJob.stop``): the
    workers get SIGTERM as well as the capture."""
    write_masks(open_dataset(trained / "test"), tmp_path / "masks", limit=40)
    take = tmp_path / "take"
    command = [sys.executable, "-m", "pipeline", "capture", str(trained / "model"), "--cameras", str(CALIB)]
    command += ["--masks", str(tmp_path / "masks"), "--out", str(take), "--refine", "--workers", "2"]
    job = ChildJob(command, cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)})
    try:
        workers = _poll(lambda: len(_children(job.process.pid)) == 2 and _children(job.process.pid), 120, "two workers")
        _poll(lambda: all(_cpu_seconds(w) > 1.0 for w in workers), 300, "the workers to refine")
        job.stop()
        while job.returncode is None:
            job.poll(timeout=0.1)
    finally:
        if job.process.poll() is None:
            job.process.kill()
            job.process.wait()
    assert job.returncode != 0 and not any("Traceback" in line for line in job.lines), job.lines[-20:]
    _poll(lambda: not any(_alive(w) for w in workers), 30, "the workers to end")
    assert not take.exists()
    assert [p.name for p in tmp_path.iterdir()] == ["masks"]  # no temporary take beside it
