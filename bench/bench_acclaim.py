"""Parse and FK timings of the Acclaim core on a 2,000-frame CMU-sized take.

.venv/bin/python bench/bench_acclaim.py
"""

import tempfile
import time
from pathlib import Path

import numpy as np

from pipeline.motion.acclaim import read_amc, read_asf, write_amc
from pipeline.motion.bvh import write_bvh
from pipeline.motion.kinematics import forward_kinematics

REPO = Path(__file__).resolve().parents[1]


def best_of(fn, repeat=3):
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t)
    return min(times), result


def main():
    skel = read_asf(REPO / "assets" / "cmu" / "pirouette.asf")
    take = read_amc(REPO / "assets" / "cmu" / "pirouette.amc", skel)
    # Loop the take to 2,000 frames, as long as a long CMU capture.
    index = np.arange(2000) % take.n_frames
    long_take = take.select(index)
    long_take.frame_ids = np.arange(1, 2001)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "long.amc"
        write_amc(long_take, skel, path)
        t_asf, _ = best_of(lambda: read_asf(REPO / "assets" / "cmu" / "pirouette.asf"))
        t_amc, motion = best_of(lambda: read_amc(path, skel))
        t_fk, pose = best_of(lambda: forward_kinematics(skel, motion))
        t_bvh, _ = best_of(lambda: write_bvh(skel, motion, Path(tmp) / "o.bvh"), repeat=1)
    print(f"frames: {motion.n_frames}, bones: {len(skel.bones)}")
    print(f"read ASF:      {t_asf * 1000:8.1f} ms")
    print(f"read AMC:      {t_amc * 1000:8.1f} ms  ({motion.n_frames / t_amc:,.0f} frames/s)")
    print(f"forward kin.:  {t_fk * 1000:8.1f} ms  ({motion.n_frames / t_fk:,.0f} frames/s)")
    print(f"write BVH:     {t_bvh * 1000:8.1f} ms")


if __name__ == "__main__":
    main()
