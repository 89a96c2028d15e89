"""Timings of the Acclaim importer/exporter in Blender on a 2,000-frame CMU-sized take.

    .venv/bin/python bench/bench_blender_import.py [--frames 2000]

The take is a bundled CMU motion looped to the requested length in a temp directory.
Prints parse, FK and Blender import/export timings (each the best of a few runs; the
Blender ones on a fresh scene each time).
"""

import argparse
import tempfile
import time
from pathlib import Path

import bpy
import numpy as np

from blender_addon import acclaim_blender as ab
from pipeline.motion import acclaim, kinematics

REPO = Path(__file__).resolve().parents[1]


def best_of(fn, repeat=3, setup=None):
    times, result = [], None
    for _ in range(repeat):
        if setup:
            setup()
        t = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t)
    return min(times), result


def fresh_scene():
    bpy.ops.wm.read_factory_settings(use_empty=True)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=2000)
    parser.add_argument("--take", default="02_01.amc", help="bundled CMU take to loop")
    args = parser.parse_args()

    skeleton, take = acclaim.load_motion(REPO / "assets" / "cmu" / args.take)
    long_take = take.select(np.arange(args.frames) % take.n_frames)
    long_take.frame_ids = np.arange(1, args.frames + 1)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        asf, amc = tmp / "long.asf", tmp / "long.amc"
        acclaim.write_asf(skeleton, asf)
        acclaim.write_amc(long_take, skeleton, amc)

        t_parse, (skel, motion) = best_of(lambda: acclaim.load_motion(amc))
        t_fk, _ = best_of(lambda: kinematics.forward_kinematics(skel, motion))
        t_import, _ = best_of(lambda: ab.import_acclaim(amc), setup=fresh_scene)

        fresh_scene()
        t_build, obj = best_of(lambda: ab.build_armature(skel, "bench"), repeat=1)
        t_apply, _ = best_of(lambda: ab.apply_motion(obj, skel, motion), repeat=3)
        t_read, _ = best_of(lambda: ab.read_motion(obj), repeat=3)
        t_export, _ = best_of(lambda: ab.export_acclaim(obj, tmp / "out.amc"), repeat=3)
        t_limits, _ = best_of(lambda: ab.import_acclaim(amc, use_limits=True), setup=fresh_scene)

    keys = motion.n_frames * (4 * (len(skel.bones) + 1) + 3)
    print(f"take: {args.take} looped to {motion.n_frames} frames, {len(skel.bones)} bones, {keys:,} keyframes")
    print(f"parse ASF+AMC:            {t_parse * 1000:8.1f} ms")
    print(f"forward kinematics:       {t_fk * 1000:8.1f} ms")
    print(f"Blender import (total):   {t_import * 1000:8.1f} ms   (parse + armature + action)")
    print(f"  build armature:         {t_build * 1000:8.1f} ms")
    print(f"  apply motion (fcurves): {t_apply * 1000:8.1f} ms")
    print(f"  import with limits:     {t_limits * 1000:8.1f} ms")
    print(f"read motion from fcurves: {t_read * 1000:8.1f} ms")
    print(f"export AMC+ASF (total):   {t_export * 1000:8.1f} ms")


if __name__ == "__main__":
    main()
