"""Time per image of plate segmentation: the default against the same without its later parts, same frames.

    .venv/bin/python bench/bench_segmentation.py [--takes A B C] [--frames N] [--repeats R]

Takes from experiments/segmentation_scenes.py (272x480, rendered and cached on first use).
The settings run interleaved frame by frame, so a change of machine load hits them all;
CPU time (of this process) and wall time per image, the median over the repeats.
"""

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from experiments.experiment_common import machine_line  # noqa: E402
from experiments.segmentation_scenes import make_take  # noqa: E402
from pipeline.capture.segmentation import BackgroundSegmenter  # noqa: E402

SETTINGS = {
    "default": {},
    "without the growth from the plate": {"grow_threshold": None},
    "GrabCut's result alone (no matted cleaned mask, no growth)": {"matte": False, "grow_threshold": None},
}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--takes", nargs="+", default=["A", "B"])
    parser.add_argument("--frames", type=int, default=10, help="frames per camera")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    print(machine_line())
    cpu = {name: [] for name in SETTINGS}
    wall = {name: [] for name in SETTINGS}
    for take_name in args.takes:
        take = make_take(take_name)
        plates = dict(enumerate(take["plates"]))
        segmenters = {name: BackgroundSegmenter(**kw).fit_plates(plates) for name, kw in SETTINGS.items()}
        for _ in range(args.repeats):
            spent = {name: [0.0, 0.0] for name in SETTINGS}
            count = 0
            for cam, frames in enumerate(take["frames"]):
                for frame in frames[: args.frames]:
                    count += 1
                    for name, seg in segmenters.items():
                        c0, w0 = time.process_time(), time.perf_counter()
                        seg.segment(cam, frame)
                        spent[name][0] += time.process_time() - c0
                        spent[name][1] += time.perf_counter() - w0
            for name in SETTINGS:
                cpu[name].append(1000 * spent[name][0] / count)
                wall[name].append(1000 * spent[name][1] / count)
    for name in SETTINGS:
        print(f"{name}: {np.median(cpu[name]):.0f} ms CPU, {np.median(wall[name]):.0f} ms wall per image")


if __name__ == "__main__":
    main()
