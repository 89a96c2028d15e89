"""Processes started by others: workers that end with the process that started them,
and child jobs whose output is followed and which can be stopped with their children.

A verb killed outright (SIGKILL, a crash, Blender's job ended) cannot stop its workers
itself; left alone they would go on writing into its output after it is gone. The other
way round, the Blender add-on runs verbs as child jobs (:class:`ChildJob`) and must be able
to stop one, and whatever it started, without waiting for it.
"""

from __future__ import annotations

import ctypes
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time

_PR_SET_PDEATHSIG = 1  # linux/prctl.h


def die_with_parent(parent: int) -> None:
    """Have the kernel kill this process when its parent dies (Linux; elsewhere nothing),
    and leave at once if the parent, process ``parent``, is already gone."""
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        if os.getppid() != parent:  # the parent died before the line above
            os._exit(1)


_PROGRESS = re.compile(r"(\d+)/(\d+)")
# After a polite stop (SIGTERM: the pipeline removes its temporary outputs on the way
# out), how long a job has before its whole process group is killed outright.
STOP_GRACE_SECONDS = 15.0


def progress_fraction(line: str) -> float | None:
    """The done/total of a progress line (``core.progress``) as a fraction, or None."""
    match = _PROGRESS.search(line)
    if match is None or int(match.group(2)) <= 0:
        return None
    return min(1.0, int(match.group(1)) / int(match.group(2)))


class ChildJob:
    """A command run as a child whose output lines are followed without blocking.

    The child leads a process group of its own, so :meth:`stop` reaches the processes it
    starts too (a Blender job, refinement workers): SIGTERM first, which the pipeline's
    verbs answer like Ctrl-C by removing their temporary outputs and ending their workers,
    then SIGKILL for whatever is still there after :data:`STOP_GRACE_SECONDS`. A thread
    reads the output (stderr merged into stdout) so that the caller, Blender's UI timer,
    only takes what has arrived (:meth:`poll`).
    """

    def __init__(self, command, cwd=None, env=None):
        kwargs = {"start_new_session": True} if os.name == "posix" else {}
        # a Python child would hold its stdout lines back in a pipe's buffer until it ends
        env = {**(os.environ if env is None else env), "PYTHONUNBUFFERED": "1"}
        self.process = subprocess.Popen(
            list(map(str, command)),
            cwd=cwd,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            bufsize=1,
            **kwargs,
        )
        self.lines: list[str] = []
        self.fraction: float | None = None
        self.stopping_since: float | None = None
        self._queue: queue.Queue = queue.Queue()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.process.stdout:
            self._queue.put(line.rstrip("\n"))
        self.process.stdout.close()

    def poll(self, timeout: float = 0.0) -> list[str]:
        """The lines that arrived since the last call, waiting up to ``timeout`` seconds for
        the first (kept in :attr:`lines` too); updates :attr:`fraction` from progress lines,
        and ends a stopped job that outstays its grace."""
        new = []
        while True:
            try:
                line = self._queue.get(timeout=timeout) if timeout > 0 and not new else self._queue.get_nowait()
            except queue.Empty:
                break
            if line.strip():
                new.append(line)
                fraction = progress_fraction(line)
                if fraction is not None:
                    self.fraction = fraction
        self.lines += new
        if self.stopping_since is not None and self.process.poll() is None:
            if time.monotonic() - self.stopping_since > STOP_GRACE_SECONDS:
                self._signal_group(signal.SIGKILL if os.name == "posix" else None)
        return new

    @property
    def returncode(self) -> int | None:
        """None while the child runs (or its output is still being read)."""
        code = self.process.poll()
        if code is None:
            return None
        if self.stopping_since is not None:
            # the child is gone; so must be anything of its group that outlived it (and
            # may hold the output pipe open)
            self._signal_group(signal.SIGKILL if os.name == "posix" else None)
        return None if self._reader.is_alive() else code

    def wait(self) -> int:
        """Block until the child ends and its output is read; its return code."""
        self.process.wait()
        self.returncode  # noqa: B018 - ends what a stopped job left of its group
        self._reader.join()
        self.poll()
        return self.returncode

    def stop(self) -> None:
        """Ask the child and its process group to end (see the class docstring)."""
        if self.stopping_since is None:
            self.stopping_since = time.monotonic()
            self._signal_group(signal.SIGTERM if os.name == "posix" else None)

    def _signal_group(self, signum) -> None:
        if os.name != "posix" or signum is None:
            # no process groups to signal: the child alone (its workers end with it)
            if self.process.poll() is None:
                self.process.kill()
            return
        try:
            os.killpg(self.process.pid, signum)
        except (ProcessLookupError, PermissionError):
            pass  # the group is gone already

    def error_message(self) -> str:
        """What a failed job said last: its final ``error:`` line, else its last line."""
        errors = [ln[len("error: ") :] for ln in self.lines if ln.startswith("error: ")]
        if errors:
            return errors[-1]
        return self.lines[-1] if self.lines else f"exit code {self.process.returncode}"
