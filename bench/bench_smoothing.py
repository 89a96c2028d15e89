"""Temporal smoothing on a noisy copy of a bundled CMU take: jitter and error before/after.

    .venv/bin/python bench/bench_smoothing.py [take.amc] [--noise DEG] [--outliers FRACTION]

Every bone's local rotation of the take gets a random rotation of ``--noise`` degrees per
axis on every frame (frame-by-frame estimates are noisy like this), a fraction of the
frames get a large error on a few bones (ambiguous views; those frames are given a low
confidence, as flagged frames would be) and the root translation gets 2 cm of noise. The
take is then smoothed at several strengths (cut-off periods in frames) and compared with
the clean take by the project's own metrics.
"""

import argparse
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from pipeline.capture.temporal_smoothing import MODELS, jitter, smooth_motion
from pipeline.motion.acclaim import load_motion
from pipeline.motion.kinematics import local_rotations, motion_from_local_rotations, root_translation
from pipeline.motion.metrics import evaluate_motions

REPO = Path(__file__).resolve().parents[1]


def noisy_copy(skel, motion, noise_deg, outlier_fraction, seed=0):
    rng = np.random.default_rng(seed)
    names, local = local_rotations(skel, motion)
    f, j = local.shape[:2]
    rv = rng.normal(0, np.radians(noise_deg), (f, j, 3))
    bad_frames = rng.random(f) < outlier_fraction
    for t in np.nonzero(bad_frames)[0]:
        bones = rng.choice(np.arange(1, j), size=3, replace=False)
        axis = rng.normal(size=(3, 3))
        rv[t, bones] += np.radians(35.0) * axis / np.linalg.norm(axis, axis=1, keepdims=True)
    noise = Rotation.from_rotvec(rv.reshape(-1, 3)).as_matrix().reshape(f, j, 3, 3)
    root = root_translation(skel, motion) + rng.normal(0, 0.02 / skel.scale, (f, 3))
    weights = np.where(bad_frames, 0.1, 1.0)
    return motion_from_local_rotations(skel, names, noise @ local, root, motion.frame_ids), weights


def describe(skel, truth, motion):
    _, local = local_rotations(skel, motion)
    report = evaluate_motions(skel, truth, motion)
    root_err = (
        np.linalg.norm(root_translation(skel, motion) - root_translation(skel, truth), axis=1).mean()
        * skel.scale
        * 1000
    )
    return jitter(local), report["bone_axis_deg"], report["mpjpe_mm"], root_err


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("amc", nargs="?", default=str(REPO / "assets" / "cmu" / "02_01.amc"))
    parser.add_argument("--noise", type=float, default=4.0, help="degrees per axis")
    parser.add_argument("--outliers", type=float, default=0.05, help="fraction of frames")
    args = parser.parse_args()
    skel, truth = load_motion(args.amc)
    noisy, weights = noisy_copy(skel, truth, args.noise, args.outliers)
    print(
        f"take {Path(args.amc).name}: {truth.n_frames} frames; noise {args.noise}° per axis, "
        f"{int((weights < 1).sum())} outlier frames (35° on 3 bones, confidence 0.1)"
    )
    jt, _, _, _ = describe(skel, truth, truth)
    print(f"clean take jitter: {jt:.3f} deg/frame²")
    header = f"{'variant':34s} {'jitter°/f²':>10s} {'bone-axis°':>10s} {'MPJPE mm':>9s} {'root mm':>8s} {'time s':>7s}"
    print(header)
    print("-" * len(header))
    j, b, m, r = describe(skel, truth, noisy)
    print(f"{'noisy input':34s} {j:10.3f} {b:10.2f} {m:9.1f} {r:8.1f} {'':>7s}")
    for model in MODELS:
        for strength in (4, 8, 16, 32):
            for use_weights in (False, True):
                t0 = time.perf_counter()
                out = smooth_motion(skel, noisy, strength, weights if use_weights else None, model=model)
                dt = time.perf_counter() - t0
                j, b, m, r = describe(skel, truth, out)
                label = f"{model} s={strength}" + (" +confidence" if use_weights else "")
                print(f"{label:34s} {j:10.3f} {b:10.2f} {m:9.1f} {r:8.1f} {dt:7.2f}")


if __name__ == "__main__":
    main()
