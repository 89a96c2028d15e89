"""The aligned method's parameters on the whole body (d, μ, k_gen, k_lle, weights).

The shoulder experiment chose d = 12, μ = 100; the whole body has ~60 rotation DOFs, so
its pose manifold may need more dimensions. The grid is scored on ONE leave-one-take-out
fold (``--tune-fold``, default charleston1: trained on the other three takes + their mix
poses, tested on that take, product's case); the chosen setting is then applied to the
other folds, which the choice never saw. Uses the datasets and features that
``experiments/experiment_fullbody.py`` caches (run it first, or this script renders them).

    .venv/bin/python experiments/experiment_aligned_params.py
    .venv/bin/python experiments/experiment_aligned_params.py --d 96 --mu 10000 --k-lle 40 \
        --k-gen 5 10 20 40 80 --weights lle uniform --against n_components=96 mu=10000 k_lle=40

``--against`` names the setting the chosen one is compared with on the other folds
(default: the estimator's single-joint defaults).
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time

import numpy as np
from experiment_common import (
    CMU_TAKES,
    Timings,
    estimator_defaults,
    features_cached,
    log,
    machine_line,
    markdown_table,
    parse_setting,
    rotations_of,
    write_results,
)
from experiment_fullbody import FullBodyScorer, build_data, config, take_label

from pipeline.learn.pose_estimator import make_estimator


def fold_arrays(data, test_take):
    skel = data["actor"].skeleton
    sets = [data["takes"][t] for t in CMU_TAKES if t != test_take] + [data["mix"][test_take]]
    x = np.concatenate([features_cached(d) for d in sets]).astype(np.float32)
    rot = np.concatenate([rotations_of(d, skel) for d in sets])
    test = data["tests"]["product", test_take]
    return x, rot, features_cached(test).astype(np.float32), FullBodyScorer(test, skel)


def score(params, arrays, defaults):
    x, rot, test_x, scorer = arrays
    est = make_estimator("aligned", **defaults, **params)
    t0 = time.monotonic()
    est.fit(x, rot)
    fit_s = time.monotonic() - t0
    return scorer(est.predict(test_x))["bone_axis_deg"], fit_s


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tune-fold", default="charleston1.amc")
    parser.add_argument("--d", nargs="+", type=int, default=[12, 24, 48])
    parser.add_argument("--mu", nargs="+", type=float, default=[10.0, 100.0, 1000.0])
    parser.add_argument("--k-gen", nargs="+", type=int, default=[5, 10])
    parser.add_argument("--k-lle", nargs="+", type=int, default=[20])
    parser.add_argument("--weights", nargs="+", choices=("lle", "uniform"), default=["lle"])
    parser.add_argument(
        "--against",
        nargs="+",
        metavar="NAME=VALUE",
        default=["n_components=12", "mu=100", "k_gen=5", "k_lle=20", "weights=lle"],
        help="the setting the chosen one is compared with on the other folds",
    )
    args = parser.parse_args(argv)
    log(machine_line())
    timings = Timings()
    cfg = config(False, ["aligned"])
    data = build_data(cfg, timings)
    defaults = estimator_defaults(data["actor"].skeleton)
    tune = fold_arrays(data, args.tune_fold)
    rows, results = [], []
    for d, mu, k_gen, k_lle, weights in itertools.product(args.d, args.mu, args.k_gen, args.k_lle, args.weights):
        params = {"n_components": d, "mu": mu, "k_gen": k_gen, "k_lle": k_lle, "weights": weights}
        err, fit_s = score(params, tune, defaults)
        results.append({**params, "bone_axis_deg": err, "fit_s": fit_s})
        rows.append([d, f"{mu:g}", k_gen, k_lle, weights, f"{err:.1f}", f"{fit_s:.0f}"])
        log(f"  {params}: {err:.1f}° (fit {fit_s:.0f} s)")
    print(f"\n### grid on fold {take_label(args.tune_fold)} (product's case, aligned fast)\n")
    print(markdown_table(["d", "μ", "k_gen", "k_lle", "weights", "bone-axis °", "fit s"], rows))
    best = min(results, key=lambda r: r["bone_axis_deg"])
    chosen = {k: best[k] for k in ("n_components", "mu", "k_gen", "k_lle", "weights")}
    default = dict(parse_setting(item) for item in args.against)
    rows = []
    held = {}
    for take in CMU_TAKES:
        if take == args.tune_fold:
            continue
        arrays = fold_arrays(data, take)
        e_def, _ = score(default, arrays, defaults)
        e_best, _ = score(chosen, arrays, defaults)
        held[take] = {"default": e_def, "chosen": e_best}
        rows.append([take_label(take), f"{e_def:.1f}", f"{e_best:.1f}"])
        log(f"  held-out fold {take_label(take)}: default {e_def:.1f}°, chosen {e_best:.1f}°")
    rows.append(
        [
            "mean",
            f"{np.mean([v['default'] for v in held.values()]):.1f}",
            f"{np.mean([v['chosen'] for v in held.values()]):.1f}",
        ]
    )
    print(f"\n### chosen {chosen} vs the default {default} on the other folds\n")
    print(markdown_table(["fold", "compared with °", "chosen °"], rows))
    write_results(
        "experiment_aligned_params", {"machine": machine_line(), "grid": results, "chosen": chosen, "held_out": held}
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
