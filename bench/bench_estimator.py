"""Speed (and, on the synthetic arm, accuracy) of silhouette features and pose estimators.

Data: the synthetic torso + 2-link arm of tests/test_pose_estimator.py, rendered in 4
orthographic views and cut to 4 × 60 × 60 features, N = 5000 training frames (the size
of the targets); the pose is padded to 31 bones (the extra bones are functions of the
arm's angles) so the pose side has a body-sized feature. Prints measured figures only;
nothing is asserted.

    .venv/bin/python bench/bench_estimator.py            # full size
    .venv/bin/python bench/bench_estimator.py --n 1500   # quicker
    .venv/bin/python bench/bench_estimator.py --whole-body --skip-baselines
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

# the synthetic arm and its renderer are the estimator tests' own
_TESTS = Path(__file__).resolve().parents[1] / "tests"
sys.path[:0] = [str(_TESTS / "learn"), str(_TESTS)]

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from test_pose_estimator import ARM_PARENTS, arm_error_deg, random_arm_poses, render_arm  # noqa: E402

from pipeline.core.rotations import euler_to_matrix, matrix_to_euler  # noqa: E402
from pipeline.learn import pose_estimator as pe  # noqa: E402
from pipeline.learn.model_io import load_model, save_model  # noqa: E402
from pipeline.learn.silhouette_features import extract_features  # noqa: E402

N_BONES = 31


def body_poses(arm):
    """(N, 31, 3, 3): the arm's two bones, then 29 bones whose rotations follow the arm."""
    angles = matrix_to_euler(arm[:, 0], "XYZ")
    rest = [euler_to_matrix(angles * (0.1 + 0.03 * b) * np.array([1, -1, 0.5]), "XYZ") for b in range(N_BONES - 2)]
    return np.concatenate([arm, np.stack(rest, axis=1)], axis=1)


def parents():
    return tuple([-1, 0] + [-1] * (N_BONES - 2))


def timed(fn, *args, **kwargs):
    t = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - t


def bench_features(n_frames=200):
    print("== silhouette features (4 views, size 60, per-frame throughput)")
    rng = np.random.default_rng(0)
    for h, w in ((240, 136), (480, 272), (1920, 1088)):
        n = n_frames if h < 1000 else n_frames // 5
        masks = np.zeros((n, 4, h, w), bool)
        for f in range(n):
            for v in range(4):
                img = np.zeros((h, w), np.uint8)
                cx = int(w // 2 + rng.integers(-w // 8, w // 8))
                cv2.ellipse(img, (cx, h // 2), (w // 8, h // 3), 0, 0, 360, 1, -1)
                cv2.line(img, (cx, h // 3), (cx + w // 3, h // 4), 1, max(1, w // 30))
                masks[f, v] = img > 0
        for aspect in ("pad", "stretch"):
            _, dt = timed(extract_features, masks, 60, 0.05, aspect)
            print(f"   {h}x{w} {aspect:7s}: {n / dt:7.0f} frames/s")


def make_data(n_train, n_test, rng):
    arm = random_arm_poses(n_train + n_test, rng)
    t = time.perf_counter()
    masks = render_arm(arm, n_views=4, px=120)
    features = extract_features(masks, size=60).features
    other = extract_features(render_arm(arm[n_train:], n_views=4, px=120, thickness=1.3), size=60).features
    print(
        f"   rendered + cut {n_train + n_test} frames: {time.perf_counter() - t:.1f}s, "
        f"features {features.shape[1]} per frame"
    )
    return features[:n_train], arm[:n_train], features[n_train:], arm[n_train:], other


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=5000, help="training frames")
    ap.add_argument("--test", type=int, default=2000, help="test frames for predict throughput")
    ap.add_argument("--skip-baselines", action="store_true")
    ap.add_argument(
        "--whole-body",
        action="store_true",
        help="the aligned method in the whole-body setting train picks for a moving body "
        "(d 96, mu 1e4, k_lle 40, the mean of k_gen 40) instead of the single-joint one",
    )
    args = ap.parse_args()
    # The machine is shared: a load above the 2 cores stretches every figure below.
    print("load average at start: {:.1f} {:.1f} {:.1f}".format(*os.getloadavg()))
    bench_features()

    rng = np.random.default_rng(1)
    print(f"== data: N = {args.n} training frames x 4 views x 60x60")
    x, arm, x_test, arm_test, x_other = make_data(args.n, args.test, rng)
    poses, poses_test = body_poses(arm), body_poses(arm_test)
    extra = body_poses(random_arm_poses(args.n, rng))
    chance = arm_error_deg(arm[rng.integers(0, args.n, args.test)], arm_test).mean()
    oracle, _ = pe.oracle_poses(poses_test[:, :2], poses[:, :2], parents=ARM_PARENTS)
    print(
        f"   arm error: chance {chance:.1f} deg, nearest training pose (oracle) "
        f"{arm_error_deg(oracle, arm_test).mean():.2f} deg"
    )

    def report(est, label, n_pred=args.test):
        err = arm_error_deg(est.predict(x_test[:n_pred])[:, :2], arm_test[:n_pred]).mean()
        err_o = arm_error_deg(est.predict(x_other[:n_pred])[:, :2], arm_test[:n_pred]).mean()
        return f"arm error {err:5.2f} deg same body, {err_o:5.2f} deg thicker body ({label})"

    setting = dict(k_lle=20, k_gen=5, n_components=12, mu=100)
    if args.whole_body:
        from pipeline.learn.training import WHOLE_BODY_PARAMS

        setting = dict(WHOLE_BODY_PARAMS)
    print(f"== aligned ({', '.join(f'{k} {v}' for k, v in setting.items())}, PCA <= 200)")
    est = pe.AlignedManifoldEstimator(**setting, parents=parents())
    _, dt = timed(est.fit, x, poses)
    print(
        f"   fit N={args.n}: {dt:.1f}s (PCA D = {est.pca_.n_components_}, "
        f"variance kept {est.summary()['pca_variance_kept']:.3f})"
    )
    with tempfile.TemporaryDirectory() as tmp:
        _, dt_save = timed(save_model, est, Path(tmp) / "model")
        size_mb = sum(f.stat().st_size for f in (Path(tmp) / "model").iterdir()) / 1e6
        loaded, dt_load = timed(load_model, Path(tmp) / "model")
    print(f"   save {dt_save:.2f}s, load {dt_load:.2f}s, {size_mb:.0f} MB on disk")
    loaded.predict(x_test[:50])  # warm up
    _, dt = timed(loaded.predict, x_test, mode="fast")
    print(f"   predict fast after load: {args.test / dt:.0f} frames/s ({args.test} frames)")
    n_exact = min(200, args.test)
    _, dt = timed(loaded.predict, x_test[:n_exact], mode="exact")
    print(
        f"   predict exact, batches of {loaded.exact_batch_size}: {n_exact / dt:.1f} frames/s "
        f"({dt / n_exact * 1e3:.0f} ms/frame)"
    )
    loaded.set_params(exact_batch_size=1)
    _, dt = timed(loaded.predict, x_test[:3], mode="exact")
    print(f"   predict exact, one frame per solve (the report's N+1): {dt / 3:.2f} s/frame")
    loaded.set_params(exact_batch_size=50)
    print("   " + report(loaded, "fast"))
    print("   " + report(loaded.set_params(mode="exact"), "exact, batches of 50", n_pred=200))
    _, q = loaded.predict_with_quality(x_other[:500])
    _, q_in = loaded.predict_with_quality(x_test[:500])
    print(
        f"   off-manifold flagged: {q_in['off_manifold'].mean():.1%} same body, "
        f"{q['off_manifold'].mean():.1%} thicker body (median distance ratio "
        f"{np.median(q_in['distance_ratio']):.2f} / {np.median(q['distance_ratio']):.2f})"
    )

    est_r = pe.AlignedManifoldEstimator(k_lle=20, k_gen=5, n_components=12, mu=100, ratio=0.5, parents=parents())
    _, dt = timed(est_r.fit, x, poses, extra_poses=extra)
    print(f"   fit N={args.n} + {args.n} extra poses (R = 0.5): {dt:.1f}s; " + report(est_r, "fast, R=0.5"))

    print("load average now: {:.1f} {:.1f} {:.1f}".format(*os.getloadavg()))
    if args.skip_baselines:
        return
    print("== baselines")
    for name, params in (
        ("pca-knn", {"k_gen": 3, "weights": "uniform"}),
        ("pca-knn", {"k_gen": 5}),
        ("lle-knn", {"k_lle": 20}),
        ("ridge", {}),
        ("ridge", {"kernel": "rbf"}),
        ("kpca", {}),
    ):
        b = pe.make_estimator(name, parents=parents(), **params)
        _, dt_fit = timed(b.fit, x, poses)
        _, dt = timed(b.predict, x_test)
        print(
            f"   {name:8s} {str(params):32s} fit {dt_fit:5.1f}s, predict {args.test / dt:6.0f} frames/s, "
            + report(b, name)
        )


if __name__ == "__main__":
    main()
