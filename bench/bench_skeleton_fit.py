"""Joint accuracy of the skeleton fitter, and actor build / skinning timings.

Per-joint distance between fitted and MakeHuman ground-truth joint centres (hip, knee,
ankle, shoulder, elbow, wrist, neck, head) for: the bundled actors; "unseen" actors made
from them (arms raised into a T-pose by a skinning of the test fixture's own, longer legs,
non-uniform scale, Z-up, turned about the vertical); and the product's case, a simulated
laser scan of each bundled actor reconstructed by the RBF surface and then fitted.

    .venv/bin/python bench/bench_skeleton_fit.py [--no-scan]
"""

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from pipeline.actor.build import build_actor, load_actor
from pipeline.actor.skeleton_fit import SkeletonFitter
from pipeline.motion.acclaim import load_motion
from pipeline.scan.body_variants import joint_errors, load_actor_mesh, unseen_actor

REPO = Path(__file__).resolve().parents[1]


def cases():
    for name in ("male", "female"):
        v, f, j = load_actor_mesh(name)
        yield f"{name} (bundled, A-pose, Y-up)", v, f, j
    yield ("female unseen (T-pose, legs x1.12, scale 1.08/0.97/0.92, Z-up, yaw 35)", *unseen_actor("female"))
    yield (
        "male unseen (T-pose, legs x1.15, scale 0.95/1.04/1.10, Z-up, yaw -120)",
        *unseen_actor("male", leg_factor=1.15, scale=(0.95, 1.04, 1.1), yaw_deg=-120.0),
    )
    yield (
        "male unseen (arms half raised, legs x1.05, Y-up, yaw 90)",
        *unseen_actor("male", lift_deg=20.0, leg_factor=1.05, scale=(1.0, 1.0, 1.0), yaw_deg=90.0, z_up=False),
    )


def print_errors(label, errors, seconds):
    mm = {k: 1000 * v for k, v in errors.items()}
    print(
        f"\n{label}: mean {np.mean(list(mm.values())):.1f} mm, max {max(mm.values()):.1f} mm "
        f"({max(mm, key=mm.get)}), fit {seconds:.2f} s"
    )
    pairs = [
        ("hip", "hip"),
        ("knee", "knee"),
        ("ankle", "ankle"),
        ("shoulder", "shoulder"),
        ("elbow", "elbow"),
        ("wrist", "wrist"),
    ]
    for title, key in pairs:
        print(f"  {title:9s} L {mm['l' + key]:5.1f}  R {mm['r' + key]:5.1f} mm")
    print(f"  neck      {mm['neck']:5.1f} mm   head {mm['head']:5.1f} mm")
    return np.mean(list(mm.values()))


def scan_case(name, tmp):
    from pipeline.scan import scan_simulator
    from pipeline.scan.rbf_surface import RBFSurface

    v, f, truth = load_actor_mesh(name)
    scan = scan_simulator.simulate_scan(v, f, n_points=60000, noise_mm=2.0, seed=1)
    t = time.perf_counter()
    surface = RBFSurface().fit(scan.points)
    rv, rf = surface.mesh()
    t_rbf = time.perf_counter() - t
    t = time.perf_counter()
    fitter = SkeletonFitter().fit(rv, rf)
    t_fit = time.perf_counter() - t
    label = (
        f"{name} from a simulated scan ({len(scan.points)} points, 2 mm noise) -> RBF mesh "
        f"({len(rv)} vertices, {t_rbf:.1f} s)"
    )
    return print_errors(label, joint_errors(fitter, truth), t_fit)


def main():
    means = []
    for label, v, f, truth in cases():
        t = time.perf_counter()
        fitter = SkeletonFitter().fit(v, f)
        means.append(print_errors(label, joint_errors(fitter, truth), time.perf_counter() - t))
    if "--no-scan" not in sys.argv:
        with tempfile.TemporaryDirectory() as tmp:
            for name in ("male", "female"):
                means.append(scan_case(name, tmp))
    print(f"\nmean over all cases: {np.mean(means):.1f} mm (target <= 30 mm)")

    # Build and skinning timings.
    template = REPO / "assets" / "cmu" / "02.asf"
    skeleton, take = load_motion(REPO / "assets" / "cmu" / "02_01.amc")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "actor"
        t = time.perf_counter()
        build_actor(out, template, mesh=REPO / "assets" / "actors" / "male.obj", blend=False, progress=lambda m: None)
        t_build = time.perf_counter() - t
        actor = load_actor(out)
        actor.pose_vertices(take.select([0]), skeleton)  # warm the skin
        t = time.perf_counter()
        verts = actor.pose_vertices(take, skeleton)
        t_skin = time.perf_counter() - t
    print(f"\nactor build (male.obj, envelope weights, no .blend): {t_build:.2f} s")
    print(
        f"pose_vertices: {take.n_frames} frames x {verts.shape[1]} vertices in {t_skin:.2f} s "
        f"({take.n_frames / t_skin:.0f} frames/s, retargeted from 02.asf)"
    )


if __name__ == "__main__":
    main()
