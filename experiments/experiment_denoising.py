"""De-noising: the shoulder test (product's case) with spoilt silhouettes.

The models of experiments/experiment_shoulder.py (same cached actors and renders; its tuned
parameters when out/bench/shoulder.json is there, else the defaults) are applied to the
product's-case test renders after corrupting every view's mask the way segmentation fails
(experiment_common.corrupt_masks): erosion, dilation, holes, blobs, a floor shadow, and all
of them at once, each at increasing strength. Nothing is retrained on corrupted data.

Methods: the aligned manifold placed out of sample (fast) and in the enlarged eigenproblem
(exact, with its off-manifold fallback, and forced without it), PCA + neighbours, LLE +
neighbours, ridge regression and kernel PCA.

    .venv/bin/python experiments/experiment_denoising.py           # default (~5-10 min)
    .venv/bin/python experiments/experiment_denoising.py --quick   # smoke run
"""

from __future__ import annotations

import argparse
import json

import numpy as np
from experiment_common import (
    CORRUPTIONS,
    FIGURE_TAG,
    OUT,
    Timings,
    corrupt_masks,
    finish,
    load_masks,
    log,
    machine_line,
    markdown_table,
    pyplot,
    save_figure,
)
from experiment_shoulder import BASELINES, PROTOTYPE, Data, build_data, settings_tag
from experiment_shoulder import parse_args as shoulder_args

from pipeline.learn import pose_estimator as pe
from pipeline.learn.silhouette_features import extract_features

KINDS = (*CORRUPTIONS, "all")
DEFAULT_BASELINES = {"pca-knn": {"k_gen": 5}, "lle-knn": {"k_lle": 20}, "ridge": {"kernel": "rbf"}, "kpca": {}}


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--strengths",
        type=float,
        nargs="+",
        default=[0.5, 1.0, 2.0],
        help="corruption strengths besides 0 (default 0.5 1 2)",
    )
    ap.add_argument("--every", type=int, default=3, help="use every n-th test frame (default 3: 200 frames)")
    ap.add_argument("--quick", action="store_true", help="small smoke run")
    ap.add_argument(
        "--shoulder-args",
        default="",
        help="arguments of experiment_shoulder.py whose data "
        "and tuned parameters to use, e.g. '--n-train 6000' (default: its defaults)",
    )
    args = ap.parse_args(argv)
    shoulder = shoulder_args(args.shoulder_args.split() + (["--quick"] if args.quick else []))
    if args.quick:
        args.strengths, args.every = [1.0], 1
    return args, shoulder


def tuned_parameters(shoulder):
    """The shoulder experiment's choices for the same settings, or the defaults."""
    path = OUT / f"shoulder_{settings_tag(shoulder)}.json"
    try:
        saved = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        saved = None
    if saved and {k: saved["settings"].get(k) for k in vars(shoulder)} == vars(shoulder):
        aligned = dict(saved["aligned_params"])
        baselines = {m: saved["table"][f"{m} (tuned)"]["params"] for m in BASELINES}
        log(f"parameters: tuned by the shoulder experiment ({path.name})")
        return aligned, baselines
    log("parameters: defaults (run experiments/experiment_shoulder.py with the same settings to tune them)")
    return {**PROTOTYPE, "size": 60 if 60 in shoulder.sizes else shoulder.sizes[0]}, dict(DEFAULT_BASELINES)


def corrupt(masks, kind, strength, seed):
    if kind != "all":
        return corrupt_masks(masks, kind, strength, seed)
    for i, k in enumerate(CORRUPTIONS):
        masks = corrupt_masks(masks, k, strength, seed + 31 * i)
    return masks


def example_figure(masks, strength):
    """One view of one frame under every corruption."""
    plt = pyplot()
    view, frame = 1, 0
    fig, axes = plt.subplots(1, len(KINDS) + 1, figsize=(2.0 * (len(KINDS) + 1), 3.2))
    clean = masks[view][frame]
    ys, xs = np.nonzero(clean)
    box = (slice(max(ys.min() - 15, 0), ys.max() + 15), slice(max(xs.min() - 30, 0), xs.max() + 30))
    images = [("clean", clean)] + [
        (k, corrupt([m[frame : frame + 1] for m in masks], k, strength, 7)[view][0]) for k in KINDS
    ]
    for ax, (title, image) in zip(axes, images):
        ax.imshow(image[box], cmap="gray", interpolation="nearest")
        ax.set_title(title, fontsize=9)
        ax.set_axis_off()
    fig.suptitle(f"corruptions at strength {strength:g} (camera {view + 1}, rendered resolution)", fontsize=10)
    return save_figure(fig, "denoising_examples")


def main(argv=None):
    args, shoulder = parse_args(argv)
    tag = settings_tag(shoulder)
    FIGURE_TAG["prefix"] = "" if tag == settings_tag(shoulder_args([])) else f"{tag}_"
    timings = Timings()
    log(f"de-noising experiment: {machine_line()}")
    train, val, tests, actors = build_data(shoulder, timings)
    data = Data(train, val, tests)
    aligned_params, baseline_params = tuned_parameters(shoulder)
    size = aligned_params["size"]
    x_train = data.x("train", size)

    models = {}
    with timings("fits"):
        est = pe.AlignedManifoldEstimator(
            **{k: v for k, v in aligned_params.items() if k != "size"}, size=size, **data.defaults
        ).fit(x_train, data.rot)
        models["aligned fast"] = (est, "fast", {})
        models["aligned exact"] = (est, "exact", {})
        models["aligned exact, no fallback"] = (
            est,
            "exact",
            {"exact_max_median_ratio": np.inf, "off_manifold_threshold": np.inf, "exact_max_new_neighbors": 1.0},
        )
        for method, cfg in baseline_params.items():
            models[method] = (
                pe.make_estimator(method, size=size, **cfg, **data.defaults).fit(x_train, data.rot),
                "fast",
                {},
            )
    log(f"fitted {len(models)} models on {x_train.shape[0]} frames (size {size})")

    test = data.tests["product"]
    scorer = data.test_scorers["product"]
    rows = np.arange(0, test.n_frames, args.every)
    masks = [m[rows] for m in load_masks(test)]
    truth_rows = rows

    def score(features):
        out = {}
        for name, (model, mode, overrides) in models.items():
            saved = {k: getattr(model, k) for k in overrides}
            model.set_params(**overrides)
            with timings(f"predict {name}"):
                rot, quality = model.predict_with_quality(features, mode=mode)
            model.set_params(**saved)
            full = np.repeat(rot[:1], test.n_frames, axis=0)
            full[truth_rows] = rot
            err = scorer.per_frame(full)[truth_rows]
            out[name] = {
                "mean": float(err.mean()),
                "median": float(np.median(err)),
                "placed_exact": float(np.mean(quality.get("placed_exact", [0.0]))),
                "off_manifold": float(np.mean(quality["off_manifold"])),
            }
        return out

    results = {
        "settings": {**vars(args), "shoulder": vars(shoulder)},
        "machine": machine_line(),
        "params": {"aligned": aligned_params, **baseline_params},
        "frames": int(rows.size),
        "runs": {},
    }
    with timings("features"):
        clean = extract_features(masks, size).features
    results["runs"]["clean"] = score(clean)
    log("clean: " + ", ".join(f"{m} {r['mean']:.2f}" for m, r in results["runs"]["clean"].items()))
    for kind in KINDS:
        for s in args.strengths:
            with timings("corrupt + features"):
                feats = extract_features(corrupt(masks, kind, s, seed=11), size).features
            results["runs"][f"{kind}@{s:g}"] = score(feats)
            log(
                f"{kind} @ {s:g}: "
                + ", ".join(f"{m} {r['mean']:.2f}" for m, r in results["runs"][f"{kind}@{s:g}"].items())
            )

    names = list(models)
    runs = results["runs"]
    print(f"\n== mean lhumerus bone-axis error (deg), product's case, {rows.size} test frames")
    for kind in KINDS:
        header = ["method", "clean", *[f"{kind} {s:g}" for s in args.strengths]]
        table = [
            [n, f"{runs['clean'][n]['mean']:.2f}", *[f"{runs[f'{kind}@{s:g}'][n]['mean']:.2f}" for s in args.strengths]]
            for n in names
        ]
        print(markdown_table(header, table) + "\n")
    summary_rows = [
        [n, f"{runs['clean'][n]['mean']:.2f}", *[f"{runs[f'{k}@1'][n]['mean']:.2f}" for k in KINDS if f"{k}@1" in runs]]
        for n in names
    ]
    summary_table = markdown_table(["method", "clean", *[f"{k} 1" for k in KINDS if f"{k}@1" in runs]], summary_rows)
    print("== summary at strength 1\n" + summary_table)
    exact_rows = [
        [
            k,
            *[f"{runs[k][n]['placed_exact']:.0%}" for n in ("aligned exact", "aligned exact, no fallback")],
            f"{runs[k]['aligned fast']['off_manifold']:.0%}",
        ]
        for k in runs
    ]
    print("\n== share of frames the exact mode placed exactly, and flagged off the manifold")
    print(markdown_table(["condition", "exact", "exact, no fallback", "off-manifold"], exact_rows))
    results["summary_markdown"] = summary_table

    with timings("figures"):
        plt = pyplot()
        fig, axes = plt.subplots(2, 3, figsize=(13, 7), sharey=True, constrained_layout=True)
        strengths = [0.0, *args.strengths]
        for ax, kind in zip(axes.ravel(), KINDS):
            for n in names:
                ys = [runs["clean"][n]["mean"]] + [runs[f"{kind}@{s:g}"][n]["mean"] for s in args.strengths]
                ax.plot(strengths, ys, marker="o", label=n, linestyle="--" if "exact" in n else "-")
            ax.set_title(kind, fontsize=10)
            if ax in axes[1]:
                ax.set_xlabel("strength")
            ax.set_yscale("log")
            ax.grid(alpha=0.3, which="both")
        axes[0, 0].set_ylabel("mean lhumerus error (deg)")
        axes[1, 0].set_ylabel("mean lhumerus error (deg)")
        axes[0, 0].legend(fontsize=7)
        fig.suptitle(
            f"De-noising: product's case ({rows.size} CMU test frames), silhouettes spoilt at increasing strength",
            fontsize=11,
        )
        save_figure(fig, "denoising_curves")
        example_figure(masks, 1.0)
    finish(timings, results, f"denoising_{settings_tag(shoulder)}")


if __name__ == "__main__":
    main()
