"""Time to learn a background from a take's frames: the consensus (the default) against the
per-pixel median, the same frames.

    .venv/bin/python bench/bench_background_learning.py [--take A] [--scales 1 2] [--repeats 3]

Frames from experiments/segmentation_scenes.py (272x480, rendered and cached on first use);
``--scales`` 2 resizes them to 544x960 to show how the time grows with the image. The
segmenter samples up to 30 frames per camera; this learns all four cameras. CPU time (of
this process) and wall time, the median over the repeats, the two methods interleaved.
"""

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from experiments.experiment_common import machine_line  # noqa: E402
from experiments.segmentation_scenes import make_take  # noqa: E402
from pipeline.capture.segmentation import BackgroundSegmenter  # noqa: E402

METHODS = ("consensus", "median")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--take", default="A")
    parser.add_argument("--scales", nargs="+", type=float, default=[1.0, 2.0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    print(machine_line())
    take = make_take(args.take)
    for scale in args.scales:
        per_camera = []
        for frames in take["frames"]:
            sized = [cv2.resize(f, None, fx=scale, fy=scale, interpolation=cv2.INTER_LINEAR) for f in frames]
            per_camera.append(sized)
        n = len(per_camera[0])
        samples = [(i, {c: per_camera[c][i] for c in range(len(per_camera))}) for i in range(n)]
        height, width = per_camera[0][0].shape[:2]
        cpu = {m: [] for m in METHODS}
        wall = {m: [] for m in METHODS}
        for _ in range(args.repeats):
            for method in METHODS:
                c0, w0 = time.process_time(), time.perf_counter()
                BackgroundSegmenter(method=method).fit_frames(iter(samples), n)
                cpu[method].append(time.process_time() - c0)
                wall[method].append(time.perf_counter() - w0)
        for method in METHODS:
            print(
                f"{width}x{height}, {n} frames x {len(per_camera)} cameras, {method:9s}: "
                f"{np.median(cpu[method]):6.2f} s CPU, {np.median(wall[method]):6.2f} s wall"
            )


if __name__ == "__main__":
    main()
