"""The unrefined capture from colour footage: frames per second after loading, and where
the time goes by stage.

    .venv/bin/python bench/bench_unrefined.py --model MODEL --cameras CALIB \\
        --frames FOOTAGE_DIR --background PLATES_DIR [--fps 60] [--limit 60]

Runs ``capture`` (no refinement) in this process under cProfile, once, and prints its
process CPU and wall seconds per frame and frames per second, then the share of each stage
(cumulative seconds of the functions that do it): reading the footage, segmentation (of
which the GrabCut edge refinement), silhouette features and the estimate, the root
tracker, smoothing, and judging the take (the posed actor's silhouettes rendered against
the masks). The capture loads the model itself, which is in its figures: a fraction of a
second against the take's time.
cProfile slows Python-heavy code more than array code: read the shares with that in mind,
and quote the machine and its load.
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_refine_profile import stage_seconds_of  # noqa: E402

from pipeline.capture import capture  # noqa: E402

STAGES = [
    ("the whole capture", [("take.py", "capture")], "cum"),
    ("reading the footage", [("footage.py", "frames")], "cum"),
    ("segmentation", [("segmentation.py", "segment_views")], "cum"),
    ("  of which GrabCut edges", [("segmentation.py", "refine_edges")], "cum"),
    ("features and estimate", [("apply_model.py", "__call__")], "cum"),
    ("root tracking", [("root_tracking.py", "locate")], "cum"),
    ("smoothing", [("temporal_smoothing.py", "smooth_rotations")], "cum"),
    ("judging (silhouette IoU)", [("take.py", "_judge")], "cum"),
]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True)
    ap.add_argument("--cameras", required=True)
    ap.add_argument("--frames", required=True, help="footage: a folder of one image folder per camera")
    ap.add_argument("--background", required=True, help="clean plates: one image per camera")
    ap.add_argument("--fps", type=float, default=60.0)
    ap.add_argument("--limit", type=int, default=0, help="the first N images of each camera (0: all)")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        frames = Path(args.frames)
        if args.limit:
            frames = Path(tmp) / "frames"
            for cam in sorted(p for p in Path(args.frames).iterdir() if p.is_dir()):
                (frames / cam.name).mkdir(parents=True)
                for image in sorted(cam.iterdir())[: args.limit]:
                    shutil.copy(image, frames / cam.name / image.name)
        profile = cProfile.Profile()
        t0, c0 = time.perf_counter(), time.process_time()
        profile.enable()
        capture(
            args.model, args.cameras, Path(tmp) / "take", frames_dir=frames, background=args.background,
            fps=args.fps, refine=False,
        )  # fmt: skip
        profile.disable()
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        n = len(list(next(p for p in sorted(frames.iterdir()) if p.is_dir()).iterdir()))
    seconds = stage_seconds_of(pstats.Stats(profile), STAGES)
    whole = seconds["the whole capture"] or 1.0
    print(f"{n} frames; {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}")
    print(
        f"capture, under cProfile: {cpu / n * 1000:.0f} ms CPU and {wall / n * 1000:.0f} ms wall per frame "
        f"({n / wall:.1f} frames/s wall)"
    )
    print("| stage | ms/frame (profiled) | share |\n|---|---|---|")
    for stage, value in seconds.items():
        print(f"| {stage} | {value / n * 1000:.0f} | {100 * value / whole:.0f} % |")


if __name__ == "__main__":
    main()
