"""The unrefined capture from colour footage: frames per second after loading, and where
the time goes by stage, in the default and the real-time mode.

    .venv/bin/python bench/bench_unrefined.py --model MODEL --cameras CALIB \\
        --frames FOOTAGE_DIR --background PLATES_DIR [--fps 60] [--limit 60] \\
        [--truth TEST_DATASET] [--modes default realtime] [--segmentation person] [--no-profile]

For each mode (``default``: ``capture`` without ``--refine``; ``realtime``: with
``--realtime``) the capture runs once in this process without a profiler, and its
quality.json ``timing`` gives the wall seconds after loading (the model, the calibration,
opening the footage and reading the plates are left out): the frames per second of the
stages of a live capture (decoding, segmentation, features, estimate, root, smoothing
and writing the take), and of everything after loading (judging included). With
``--truth`` (the rendered test take, its poses.amc and actor.asf) the mean bone-axis angle
of the smoothed and the raw capture against the true poses
(:func:`pipeline.motion.metrics.evaluate_motions`) and the median distance of the smoothed
root from the true one (the captured actor is not the one rendered: part of it is their
build, the same in both modes); the real-time mode's masks are compared with the default
mode's (mean IoU per view, at the default's size).

``--before TREE`` also times the default capture of another source tree (the code before
a change), in a process of its own and loading included (such a tree may record no
timing).

Then, unless ``--no-profile``, each mode runs again under cProfile, and the share of each
stage (cumulative seconds of the functions that do it) is printed. cProfile sees only the
calling thread: in the real-time mode decoding and segmentation run in threads of their
own and show as the caller's wait for them; an instrumented real-time run gives each
stage's CPU in the thread it runs in instead. cProfile slows Python-heavy code more than
array code: read the shares with that in mind. The machine's load is printed at the start
and the end; quote it.

``--segmentation person`` (the learned person segmenter, no plates; ``--background`` is
then not needed) measures that segmenter instead of the background subtraction.
"""

from __future__ import annotations

import argparse
import contextlib
import cProfile
import importlib
import json
import os
import pstats
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_refine_profile import stage_seconds_of  # noqa: E402

from pipeline.capture import capture  # noqa: E402
from pipeline.capture.segmentation import iou  # noqa: E402
from pipeline.core import asf_to_world  # noqa: E402
from pipeline.motion import read_amc, read_asf  # noqa: E402
from pipeline.motion.metrics import evaluate_motions  # noqa: E402
from pipeline.render import open_dataset  # noqa: E402

STAGES = [
    ("the whole capture", [("take.py", "capture")], "cum"),
    ("reading the footage", [("footage.py", "frames")], "cum"),
    ("segmentation", [("segmentation.py", "segment_views")], "cum"),
    ("  of which GrabCut edges", [("segmentation.py", "refine_edges")], "cum"),
    ("waiting for the reading and segmenting threads", [("segmentation.py", "_segmented_ahead")], "cum"),
    ("features and estimate", [("pose_estimator.py", "predict_with_quality")], "cum"),
    ("the posed body's points for the root", [("apply_model.py", "__call__")], "cum"),
    ("root tracking", [("root_tracking.py", "locate")], "cum"),
    ("smoothing", [("temporal_smoothing.py", "smooth_rotations")], "cum"),
    ("judging (silhouette IoU)", [("take.py", "_judge")], "cum"),
]


# what the threads of the real-time mode spend their CPU on: (label, module, owner, function)
THREAD_STAGES = [
    ("decoding (reader thread)", "pipeline.capture.footage", None, "_read_image_file"),
    ("segmentation (segmenting threads)", "pipeline.capture.segmentation", "BackgroundSegmenter", "segment"),
    ("person segmentation (segmenting threads)", "pipeline.capture.person_segmentation", "PersonSegmenter", "segment"),
    ("estimate", "pipeline.learn.pose_estimator", "PoseEstimatorBase", "predict_with_quality"),
    ("the posed body's points", "pipeline.capture.apply_model", "BodyPoints", "__call__"),
    ("root tracking", "pipeline.capture.root_tracking", "RootTracker", "locate"),
]


@contextlib.contextmanager
def _thread_cpu(seconds: dict):
    """Each of THREAD_STAGES wrapped to add the CPU seconds of the thread it runs in to
    ``seconds`` (time.thread_time: a thread waiting for the GIL or a lock costs nothing)."""
    lock, undo = threading.Lock(), []
    for label, module, owner, name in THREAD_STAGES:
        holder = importlib.import_module(module)
        holder = getattr(holder, owner) if owner else holder
        original = getattr(holder, name)

        def timed(*a, _original=original, _label=label, **k):
            start = time.thread_time()
            try:
                return _original(*a, **k)
            finally:
                with lock:
                    seconds[_label] = seconds.get(_label, 0.0) + time.thread_time() - start

        setattr(holder, name, timed)
        undo.append((holder, name, original))
    try:
        yield seconds
    finally:
        for holder, name, original in undo:
            setattr(holder, name, original)


def _load() -> str:
    return "load {:.2f} {:.2f} {:.2f}".format(*os.getloadavg())


def _run(args, frames, out, realtime, profile=None):
    options = dict(frames_dir=frames, fps=args.fps, refine=False, realtime=realtime)
    if args.segmentation == "person":
        options["segmentation"] = "person"
    else:
        options["background"] = args.background
    t0, c0 = time.perf_counter(), time.process_time()
    if profile is not None:
        profile.enable()
    try:
        capture(args.model, args.cameras, out, **options)
    finally:
        if profile is not None:
            profile.disable()
    return time.perf_counter() - t0, time.process_time() - c0


def _root(motion, skeleton):
    """The root translation per frame, metres, ASF axes."""
    order = [c.lower() for c in skeleton.root.order]
    return motion.channels["root"][:, [order.index(k) for k in ("tx", "ty", "tz")]] * skeleton.scale


_BEFORE = """
import json, sys, time
from pipeline.capture import capture
model, cameras, out, options = json.loads(sys.argv[1])
t0, c0 = time.perf_counter(), time.process_time()
capture(model, cameras, out, **options)
print(json.dumps([time.perf_counter() - t0, time.process_time() - c0]))
"""


def _run_before(args, tree, frames, out):
    """The default capture of another source tree, in a process of its own: (wall, CPU)
    seconds of the whole call, loading included (older trees record no timing)."""
    options = dict(frames_dir=str(frames), fps=args.fps, refine=False)
    if args.segmentation == "person":
        options["segmentation"] = "person"
    else:
        options["background"] = args.background
    env = dict(os.environ, PYTHONPATH=str(Path(tree).resolve()))
    proc = subprocess.run(
        [sys.executable, "-c", _BEFORE, json.dumps([args.model, args.cameras, str(out), options])],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _accuracy(truth_dir, take):
    """{smoothed, raw: (mean bone-axis angle °, frames)} and the smoothed root's median
    distance from the true world root (cm; the actors differ, so part of it is their build)."""
    dataset = open_dataset(truth_dir)
    skeleton = read_asf(take / "actor.asf")
    out = {}
    for label, name in (("smoothed", "capture.amc"), ("raw", "capture_raw.amc")):
        motion = read_amc(take / name, skeleton)
        ev = evaluate_motions(dataset.skeleton, dataset.poses, motion, align="intersect", estimate_skeleton=skeleton)
        out[label] = (ev["bone_axis_deg"], ev["frames"])
        if label == "smoothed":
            truth = dataset.poses
            _, ti, ei = np.intersect1d(truth.frame_ids, motion.frame_ids, return_indices=True)
            gap = dataset.world_roots[ti] - asf_to_world(_root(motion.select(ei), skeleton))
            out["root_cm"] = float(np.median(np.linalg.norm(gap, axis=1)) * 100)
    return out


def _angles(accuracy) -> str:
    """The accuracy columns of a row of the table."""
    if not accuracy:
        return "– | – | –"
    return f"{accuracy['smoothed'][0]:.2f} | {accuracy['raw'][0]:.2f} | {accuracy['root_cm']:.1f}"


def _mask_agreement(take_a, take_b):
    """Mean IoU of the masks the two takes share (``take_b``'s at ``take_a``'s size), and
    how many there are."""
    values = []
    for folder in sorted(p for p in (take_a / "masks").iterdir() if p.is_dir()):
        for path in sorted(folder.iterdir()):
            other = take_b / "masks" / folder.name / path.name
            if other.is_file():
                a, b = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE), cv2.imread(str(other), cv2.IMREAD_GRAYSCALE)
                if b.shape != a.shape:  # the real-time masks are segmented at half the resolution
                    b = cv2.resize(b, a.shape[::-1], interpolation=cv2.INTER_LINEAR) > 127
                values.append(iou(a, b))
    return (float(np.mean(values)) if values else float("nan")), len(values)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True)
    ap.add_argument("--cameras", required=True)
    ap.add_argument("--frames", required=True, help="footage: a folder of one image folder per camera")
    ap.add_argument("--background", help="clean plates: one image per camera (not with --segmentation person)")
    ap.add_argument("--segmentation", choices=("background", "person"), default="background")
    ap.add_argument("--fps", type=float, default=60.0)
    ap.add_argument("--limit", type=int, default=0, help="the first N images of each camera (0: all)")
    ap.add_argument("--truth", help="the test dataset the footage was rendered from (true poses)")
    ap.add_argument("--modes", nargs="+", choices=("default", "realtime"), default=["default", "realtime"])
    ap.add_argument("--no-profile", action="store_true", help="skip the profiled runs")
    ap.add_argument("--before", metavar="TREE", help="also time the default capture of this source tree (e.g. main)")
    args = ap.parse_args(argv)
    if args.segmentation == "background" and not args.background:
        ap.error("--background is needed unless --segmentation person")
    print(f"start: {os.cpu_count()} cores, {_load()}")
    with tempfile.TemporaryDirectory() as tmp:
        frames = Path(args.frames)
        if args.limit:
            frames = Path(tmp) / "frames"
            for cam in sorted(p for p in Path(args.frames).iterdir() if p.is_dir()):
                (frames / cam.name).mkdir(parents=True)
                for image in sorted(cam.iterdir())[: args.limit]:
                    shutil.copy(image, frames / cam.name / image.name)
        n = len(list(next(p for p in sorted(frames.iterdir()) if p.is_dir()).iterdir()))
        print(f"{n} frames, segmentation {args.segmentation}")
        print(
            "| mode | frames/s, decode to smoothing | frames/s after loading (all) | loading s | "
            "CPU ms/frame | bone-axis ° smoothed | raw | root to truth, median cm |\n|---|---|---|---|---|---|---|---|"
        )
        takes = {}
        if args.before:
            take = Path(tmp) / "take_before"
            wall, cpu = _run_before(args, args.before, frames, take)
            accuracy = _accuracy(args.truth, take) if args.truth else None
            angles = _angles(accuracy)
            print(f"| before ({args.before}), loading included | {n / wall:.1f} | {n / wall:.1f} | – | "
                  f"{cpu / n * 1000:.0f} | {angles} |", flush=True)  # fmt: skip
        for mode in args.modes:
            take = takes[mode] = Path(tmp) / f"take_{mode}"
            wall, cpu = _run(args, frames, take, mode == "realtime")
            timing = json.loads((take / "quality.json").read_text())["timing"]
            live = timing["frames_s"] + timing["smoothing_and_writing_s"]
            after = wall - timing["loading_s"]
            accuracy = _accuracy(args.truth, take) if args.truth else None
            angles = _angles(accuracy)
            print(
                f"| {mode} | {n / live:.1f} | {n / after:.1f} | {timing['loading_s']:.2f} | "
                f"{cpu / n * 1000:.0f} | {angles} |",
                flush=True,
            )
        if len(takes) == 2:
            mean, count = _mask_agreement(takes["default"], takes["realtime"])
            print(f"real-time masks against the default's: mean IoU {mean:.4f} over {count} views")
        print(f"after the timed runs: {_load()}", flush=True)
        if "realtime" in args.modes:
            with _thread_cpu({}) as seconds:
                wall, cpu = _run(args, frames, Path(tmp) / "instrumented", True)
            print(
                f"\nrealtime, each stage's CPU in the thread it runs in (an instrumented run: "
                f"{cpu / n * 1000:.0f} ms CPU and {wall / n * 1000:.0f} ms wall per frame, loading included)"
            )
            print("| stage | CPU ms/frame |\n|---|---|")
            for label, value in seconds.items():
                print(f"| {label} | {value / n * 1000:.1f} |")
        if not args.no_profile:
            for mode in args.modes:
                profile = cProfile.Profile()
                wall, cpu = _run(args, frames, Path(tmp) / f"profiled_{mode}", mode == "realtime", profile)
                seconds = stage_seconds_of(pstats.Stats(profile), STAGES)
                whole = seconds["the whole capture"] or 1.0
                print(
                    f"\n{mode}, under cProfile: {cpu / n * 1000:.0f} ms CPU and {wall / n * 1000:.0f} ms wall per "
                    f"frame ({n / wall:.1f} frames/s wall, loading included)"
                )
                print("| stage | ms/frame (profiled) | share |\n|---|---|---|")
                for stage, value in seconds.items():
                    print(f"| {stage} | {value / n * 1000:.0f} | {100 * value / whole:.0f} % |")
    print(f"\nend: {_load()}")


if __name__ == "__main__":
    main()
