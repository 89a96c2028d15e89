"""The unrefined estimate decoded over time — the best path through each frame's
candidate poses.

Every frame is estimated on its own by every method. Footage is a sequence, though: a
frame whose silhouettes are ambiguous (front/back, which leg leads) can be read off the
frames around it. This experiment keeps, for each test frame, K candidate training poses
and chooses one per frame by dynamic programming (Viterbi), minimising

    sum_t  d_t(c_t)^2 / median_t d_t(1)^2  +  lam * sum_t |f(c_t) - f(c_{t-1})|^2 / s^2

where d_t is the candidate's distance in the method's search space, f a feature of the
candidate (its pose feature, or for the aligned method its common-manifold coordinate) and
s^2 the median step of the nearest candidate's feature between consecutive frames. Rows:

- ``own``: the method's own candidates (``candidates()``'s space: PCA for pca-knn, the
  KPCA features for kpca, the common manifold for aligned), then the chosen pose and the
  rotation mean of the 10 candidates nearest it in pose feature;
- ``aligned / images``: the aligned method's K nearest training *images* in PCA space,
  transitions measured in pose feature or on the common manifold, then the chosen pose and
  the method's own mean of the k_gen nodes around the chosen node.

Same folds, features and scoring as ``experiment_fullbody.py`` (product's case, mix poses,
tests ``::4``, no refinement). The choice of (row, lam) is made on one fold
(``--choose-on``) and read on the others.

    .venv/bin/python experiments/experiment_tracking.py --methods aligned pca-knn lle-knn kpca
    # 464 s, renders cached, 3 other jobs
    .venv/bin/python experiments/experiment_tracking.py --lambdas 3 30 --k 20
"""

from __future__ import annotations

import argparse
import sys

import experiment_fullbody as fb
import numpy as np
from experiment_common import (
    CMU_TAKES,
    Timings,
    estimator_defaults,
    features_cached,
    log,
    machine_line,
    markdown_table,
    rotations_of,
    write_results,
)

from pipeline.learn import manifold as mf
from pipeline.learn.pose_estimator import combine_poses, make_estimator, pose_features
from pipeline.learn.training import WHOLE_BODY_PARAMS

OWN_MEAN_K = 10
PER_FRAME = "per frame (the method's own answer)"


def best_path(unary, feats, lam):
    """Viterbi: one candidate per frame minimising unary + lam × squared feature steps.

    ``unary`` (N, K), ``feats`` (N, K, F); returns (N,) candidate indices."""
    n, k = unary.shape
    cost = unary[0].copy()
    back = np.zeros((n, k), int)
    for t in range(1, n):
        step = ((feats[t][:, None, :] - feats[t - 1][None, :, :]) ** 2).sum(-1)  # (now, before)
        total = cost[None, :] + lam * step
        back[t] = total.argmin(1)
        cost = unary[t] + total.min(1)
    path = np.zeros(n, int)
    path[-1] = cost.argmin()
    for t in range(n - 1, 0, -1):
        path[t - 1] = back[t, path[t]]
    return path


def unit_steps(feats):
    """Features scaled so the nearest candidate's median frame-to-frame step is 1."""
    step = ((feats[1:, 0] - feats[:-1, 0]) ** 2).sum(-1)
    step = step[step > 1e-12]
    return feats / np.sqrt(np.median(step)) if step.size else feats


def unit_unary(dist):
    return dist**2 / max(float(np.median(dist[:, 0] ** 2)), 1e-12)


def own_rows(est, x_test, k, lambdas, score):
    """The method's own candidates: chosen pose, and the mean of the 10 nearest it."""
    space, queries, rotations = est._candidate_space(x_test)
    rotations = np.asarray(rotations)
    idx, dist = mf.nearest_neighbors(space, queries, min(k, len(space)))
    feats = pose_features(rotations, est.pose_feature, est.parents, est.bone_weights)[idx]
    scaled = unit_steps(feats)
    unary = unit_unary(dist)
    rows = {}
    for lam in lambdas:
        path = best_path(unary, scaled, lam) if lam > 0 else np.zeros(len(idx), int)
        frames = np.arange(len(idx))
        chosen = idx[frames, path]
        d2 = ((feats - feats[frames, path][:, None]) ** 2).sum(-1)
        near = np.take_along_axis(idx, np.argsort(d2, axis=1)[:, :OWN_MEAN_K], 1)
        mean = combine_poses(rotations, near, np.full(near.shape, 1.0 / near.shape[1]))
        rows[f"own, chosen, lam {lam:g}"] = score(rotations[chosen])
        rows[f"own, mean of {OWN_MEAN_K}, lam {lam:g}"] = score(mean)
    return rows


def aligned_image_rows(est, x_test, k, lambdas, score):
    """The aligned method's nearest training images as candidates (see the docstring)."""
    idx, dist = mf.nearest_neighbors(est.x_img_, x_test, k)
    nodes = est.image_nodes_[idx]
    unary = unit_unary(dist)
    pose_f = pose_features(est.node_rotations_, est.pose_feature, est.parents, est.bone_weights)
    rows = {}
    for name, feats in (("pose", pose_f[nodes]), ("manifold", est.embedding_[nodes])):
        scaled = unit_steps(feats)
        for lam in lambdas:
            path = best_path(unary, scaled, lam) if lam > 0 else np.zeros(len(idx), int)
            chosen = nodes[np.arange(len(nodes)), path]
            rows[f"images, {name} steps, chosen, lam {lam:g}"] = score(est.node_rotations_[chosen])
            rows[f"images, {name} steps, mean of k_gen, lam {lam:g}"] = score(
                est._poses_at(est.embedding_[chosen], est.embedding_)
            )
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--methods", nargs="+", default=["aligned", "pca-knn", "kpca"])
    parser.add_argument("--folds", nargs="+", default=list(CMU_TAKES))
    parser.add_argument("--k", type=int, default=40, help="candidates per frame")
    parser.add_argument("--lambdas", type=float, nargs="+", default=[0, 1, 3, 10, 30, 100])
    parser.add_argument("--choose-on", default="charleston1.amc", help="the fold that chooses the row")
    args = parser.parse_args(argv)
    if args.k < 1 or any(lam < 0 for lam in args.lambdas):
        parser.error("--k must be 1 or more and every --lambdas value 0 or more")
    cfg = fb.config(False, args.methods)
    timings = Timings()
    log(machine_line())
    data = fb.build_data(cfg, timings)
    skel = data["actor"].skeleton
    defaults = estimator_defaults(skel)
    results = {}  # (method, row) -> {fold: bone-axis °}
    for take in args.folds:
        sets = [data["takes"][t] for t in CMU_TAKES if t != take] + [data["mix"][take]]
        x = np.concatenate([features_cached(d) for d in sets]).astype(np.float32)
        rot = np.concatenate([rotations_of(d, skel) for d in sets])
        test = data["tests"]["product", take]
        features = features_cached(test).astype(np.float32)
        scorer = fb.FullBodyScorer(test, skel)

        def score(rotations):
            return scorer(rotations)["bone_axis_deg"]

        for method in args.methods:
            params = dict(defaults)
            if method == "aligned":
                params.update(WHOLE_BODY_PARAMS)
            with timings(f"fit {method}"):
                est = make_estimator(method, **params).fit(x, rot)
            x_test = est.pca_.transform(features)
            rows = {PER_FRAME: score(est.predict(features))}
            with timings("decode"):
                rows.update(own_rows(est, x_test, args.k, args.lambdas, score))
                if method == "aligned":
                    rows.update(aligned_image_rows(est, x_test, args.k, args.lambdas, score))
            for row, value in rows.items():
                results.setdefault((method, row), {})[take] = value
            log(
                f"  {fb.take_label(take)} / {method}: per frame {rows[PER_FRAME]:.1f}°, "
                f"best decoded {min(rows.values()):.1f}°"
            )
    folds = args.folds
    held_out = [t for t in folds if t != args.choose_on]
    header = [
        "method",
        "row",
        *[fb.take_label(t) + " °" for t in folds],
        "mean °",
        f"mean without {fb.take_label(args.choose_on)} °",
    ]
    table = []
    for (method, row), by_fold in results.items():
        table.append(
            [
                method,
                row,
                *[f"{by_fold[t]:.1f}" for t in folds],
                f"{np.mean([by_fold[t] for t in folds]):.1f}",
                f"{np.mean([by_fold[t] for t in held_out]):.1f}" if held_out else "–",
            ]
        )
    print(markdown_table(header, table))
    if args.choose_on in folds and held_out:
        picks = []
        for method in args.methods:
            rows = {row: v for (m, row), v in results.items() if m == method}
            best = min(rows, key=lambda r: rows[r][args.choose_on])
            picks.append(
                [
                    method,
                    best,
                    f"{rows[best][args.choose_on]:.1f}",
                    f"{np.mean([rows[best][t] for t in held_out]):.1f}",
                    f"{np.mean([rows[PER_FRAME][t] for t in held_out]):.1f}",
                ]
            )
        print(f"\nEach method's row chosen on {fb.take_label(args.choose_on)}, read on the other folds:\n")
        print(
            markdown_table(
                [
                    "method",
                    "chosen row",
                    f"{fb.take_label(args.choose_on)} °",
                    "held-out mean °",
                    "held-out mean per frame °",
                ],
                picks,
            )
        )
    print(timings.table())
    path = write_results(
        "experiment_tracking",
        {
            "machine": machine_line(),
            "k": args.k,
            "lambdas": args.lambdas,
            "folds": folds,
            "results": {f"{m} | {r}": v for (m, r), v in results.items()},
            "timings": timings.seconds,
        },
    )
    log(f"results -> {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
