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

import numpy as np
import pytest
from support import ASSETS, REPO, ok, run_cli, write_masks

from pipeline.capture import capture
from pipeline.capture.parallel_refinement import OVERLAP, segment_ends
from pipeline.core import ChildJob, PipelineError
from pipeline.render.dataset import open_dataset

CALIB = ASSETS / "calib" / "pose2sim_Calib_scene.toml"


@pytest.mark.parametrize("total, longest", [(24, 128), (50, 128), (1000, 128), (300, 64)])
def test_segments_are_balanced_and_cover_the_take(total, longest):
    ends = segment_ends(total, longest)
    assert ends[-1] == total and ends == sorted(set(ends))
    assert len(ends) % 2 == 0  # two workers are equally busy
    # each segment refines its frames and the warm-up before it (the first has none)
    work = [ends[0]] + [e - s + OVERLAP for s, e in zip(ends, ends[1:])]
    assert len(set(work[:-1])) <= 1 and work[-1] <= work[0]
    assert max(work) <= longest + OVERLAP
    assert min(e - s for s, e in zip([0, *ends], ends)) >= OVERLAP


def test_a_short_take_is_one_segment():
    assert segment_ends(20, 128) == [20]
    assert segment_ends(0, 128) == []


def test_the_take_is_the_same_from_one_worker_as_from_two(trained, tmp_path, monkeypatch):
    """The segments fall where the take's length puts them: one worker refines them in
    turn, in its own process, two in parallel, and the frames come out the same."""
    from pipeline.capture import parallel_refinement
    from pipeline.motion.acclaim import load_motion

    frames = 24  # two segments: frames 0-15, and 16-23 tracked from frame 8
    assert segment_ends(frames, 128) == [16, 24]
    write_masks(open_dataset(trained / "test"), tmp_path / "masks", limit=frames)
    refined = []
    real = parallel_refinement.refine_sequence

    def recording(*args, **kwargs):
        refined.append(len(args[2]))
        return real(*args, **kwargs)

    monkeypatch.setattr(parallel_refinement, "refine_sequence", recording)
    args = dict(masks_dir=tmp_path / "masks", smooth=0, fps=20, refine=True, refine_passes=1, workers=1)
    capture(trained / "model", CALIB, tmp_path / "1", **args)
    assert refined == [16, 8 + OVERLAP]  # in this process, segment by segment
    # the two segments agree on the frames they share: no seam to repair, and none recorded
    assert json.loads((tmp_path / "1" / "quality.json").read_text())["refinement_seams"] == []
    runs = {}
    for workers in ("1", "2"):
        command = ["--masks", tmp_path / "masks", "--out", tmp_path / f"cli{workers}", "--smooth", "0", "--fps", "20"]
        command += ["--refine", "--refine-passes", "1", "--workers", workers]
        runs[workers] = ok(run_cli("capture", trained / "model", "--cameras", CALIB, *command))
    takes = [load_motion(tmp_path / t / "capture_raw.amc")[1] for t in ("1", "cli1", "cli2")]
    assert all(t.n_frames == frames for t in takes)
    for take in takes[1:]:
        assert take.channels.keys() == takes[0].channels.keys()
        for bone, values in take.channels.items():
            np.testing.assert_allclose(values, takes[0].channels[bone], atol=1e-4, err_msg=bone)
    # one progress line, advanced segment by segment: a segment's frames before the whole take
    for run in runs.values():
        lines = [ln for ln in run.stderr.splitlines() if ln.startswith("capture ")]
        done = [int(ln.split()[1].split("/")[0]) for ln in lines]
        assert all(ln.split()[1].endswith(f"/{frames}") for ln in lines)
        assert done[-1] == frames and done[0] in (8, 16) and done == sorted(done)


def test_a_parallel_capture_after_opencv_has_run_threads_in_the_same_process(trained, tmp_path):
    """A program that captures twice (an unrefined take, then a refined one, as the demo
    and the experiments do) has OpenCV's threads idle when the workers fork; a worker that
    stopped them itself would wait for ever."""
    write_masks(open_dataset(trained / "test"), tmp_path / "masks", limit=12)
    script = f"""
import time
from pipeline.capture import capture
common = dict(masks_dir={str(tmp_path / "masks")!r}, smooth=0, fps=20)
capture({str(trained / "model")!r}, {str(CALIB)!r}, {str(tmp_path / "a")!r}, **common)
time.sleep(1)  # OpenCV's threads go from spinning to waiting
capture({str(trained / "model")!r}, {str(CALIB)!r}, {str(tmp_path / "b")!r}, refine=True, refine_passes=1,
        workers=2, **common)
"""
    try:
        done = subprocess.run(
            [sys.executable, "-c", script], cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)},
            capture_output=True, text=True, timeout=600,
        )  # fmt: skip
    except subprocess.TimeoutExpired:
        pytest.fail("the refined capture's workers did not finish in 10 minutes")
    assert done.returncode == 0, done.stderr[-2000:]
    assert (tmp_path / "b" / "capture.amc").is_file()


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
