"""The whole body, leave-one-take-out over the bundled CMU takes.

For each of the 4 bundled takes (02_01 walk, charleston1, pirouette, backflip) the model
is trained on the *other three* (frames ::2, on the scanned male actor, 4 cameras of the
bundled rig at 1/8 scale) plus synthetic poses, and tested on the left-out take rendered
on the male body's true mesh (the product's case) and on the female body (the generic
case). Synthetic poses, two kinds compared:

- ``uniform``: poses sampled uniformly within the ASF limits (what the demo used);
- ``mix``: mix-and-match poses (pipeline/motion/pose_mixing.py): trunk, each arm and each leg
  from different random frames of the three training takes, random yaw;
- ``mix+pose``: the same rendered mix poses plus pose-only mix points (no images) for
  the aligned pose manifold (the report's E_syn).

Printed per fold and averaged: bone-axis error (eq. 33, the major bones of docs/conventions.md) and
MPJPE for aligned (fast, exact), pca-knn, lle-knn, ridge, kpca, parts (the part-aware
estimator, pipeline/learn/part_estimator.py), the oracle (nearest training pose) and the
part-wise oracle (each body part its own nearest training pose).

    .venv/bin/python experiments/experiment_fullbody.py            # default (~15 min cold, cached renders)
    .venv/bin/python experiments/experiment_fullbody.py --quick    # small sets, a few minutes
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
from experiment_common import (
    ASSETS,
    CMU_TAKES,
    OUT,
    REPO,
    Timings,
    estimator_defaults,
    features_cached,
    log,
    machine_line,
    markdown_table,
    mesh_actor,
    parse_setting,
    pyplot,
    render_cached,
    rotations_of,
    save_figure,
    scanned_actor,
    write_results,
)

from pipeline.actor.build import load_actor
from pipeline.learn.part_estimator import partwise_nearest
from pipeline.learn.pose_estimator import make_estimator, oracle_poses
from pipeline.learn.training import dataset_rotations
from pipeline.motion.kinematics import local_rotations
from pipeline.motion.pose_mixing import body_parts, mix_pose_set, part_of_bones
from pipeline.motion.training_poses import concatenate, poses_from_motions, sample_synthetic_poses

BODY = "male"
OTHER = "female"
CASES = {"product": f"{BODY}_mesh", "generic": f"{OTHER}_mesh"}
BASELINES = ("pca-knn", "lle-knn", "ridge", "kpca")


def _fold_error(result: dict, method: str) -> float:
    """One fold's bone-axis error of ``method`` (the aligned method's fast mode)."""
    return result.get("aligned fast" if method == "aligned" else method, {}).get("bone_axis_deg", float("nan"))


def take_label(take: str) -> str:
    return take.replace(".amc", "")


# --------------------------------------------------------------------------- data


def build_data(cfg, timings):
    """Actors and every dataset the folds need (rendered once, cached under out/bench)."""
    with timings("actors"):
        train_actor = scanned_actor(BODY)
        tests = {case: mesh_actor(name.split("_")[0]) for case, name in CASES.items()}
    actor = load_actor(train_actor)
    skel = actor.skeleton
    data = {"actor": actor, "actor_dir": train_actor, "takes": {}, "tests": {}, "uniform": None, "mix": {}}
    with timings("render"):
        for take in CMU_TAKES:
            poses = poses_from_motions(skel, [ASSETS / "cmu" / take], frames=cfg["train_frames"])
            data["takes"][take] = render_cached(f"fb_train_{take_label(take)}", train_actor, poses, cfg["scale"])
        for case, test_dir in tests.items():
            test_skel = load_actor(test_dir).skeleton
            for take in CMU_TAKES:
                poses = poses_from_motions(test_skel, [ASSETS / "cmu" / take], frames=cfg["test_frames"])
                data["tests"][case, take] = render_cached(
                    f"fb_test_{case}_{take_label(take)}_{test_set_tag(cfg)}", test_dir, poses, cfg["scale"]
                )
        uniform = sample_synthetic_poses(skel, cfg["uniform"], bind=actor.bind, seed=1)
        data["uniform"] = render_cached(f"fb_uniform{cfg['uniform']}", train_actor, uniform, cfg["scale"])
        for take in CMU_TAKES:
            source = mix_source(skel, take)
            mix = mix_pose_set(source, cfg["mix"], seed=1)
            data["mix"][take] = render_cached(
                f"fb_mix{cfg['mix']}_no_{take_label(take)}", train_actor, mix, cfg["scale"]
            )
    return data


def test_set_tag(cfg) -> str:
    """The cached test sets' name: the run size's tag, plus the frames when they are not
    that size's default (so a custom slice does not overwrite the default sets)."""
    default = config(cfg["tag"] == "q", [])["test_frames"]
    if cfg["test_frames"] == default:
        return cfg["tag"]
    return cfg["tag"] + "_" + "".join(c if c.isalnum() else "-" for c in cfg["test_frames"])


def mix_source(skeleton, test_take):
    """Every frame of the takes other than ``test_take``: the material of the mixed poses."""
    return concatenate([poses_from_motions(skeleton, [ASSETS / "cmu" / t]) for t in CMU_TAKES if t != test_take])


def pose_only_mix(skeleton, test_take, n, seed=2):
    """Mixed poses without images (extra pose points for the aligned pose manifold)."""
    mix = mix_pose_set(mix_source(skeleton, test_take), n, seed=seed)
    return local_rotations(skeleton, mix.motion)[1]


# --------------------------------------------------------------------------- scoring


class FullBodyScorer:
    """Bone-axis error and MPJPE (``evaluate_motions``) of local rotations on the training
    skeleton against a test dataset's truth on its own skeleton."""

    def __init__(self, test_data, train_skeleton):
        from experiment_common import Scorer

        from pipeline.motion.metrics import MAJOR_BONES

        self.scorer = Scorer(test_data, train_skeleton, bones=MAJOR_BONES)

    def __call__(self, rotations) -> dict:
        ev = self.scorer.report(rotations)
        per_frame = self.scorer.per_frame(rotations)
        return {
            "bone_axis_deg": ev["bone_axis_deg"],
            "mpjpe_mm": ev["mpjpe_mm"],
            "p90_deg": float(np.percentile(per_frame, 90)),
            "per_bone": ev["per_bone"],
        }


def run_fold(cfg, data, test_take, synth, timings):
    """All methods of one fold and one kind of synthetic poses, both cases."""
    skel = data["actor"].skeleton
    names = ["root", *skel.topological_order()]
    defaults = estimator_defaults(skel)
    sets = [data["takes"][t] for t in CMU_TAKES if t != test_take]
    sets.append(data["uniform"] if synth == "uniform" else data["mix"][test_take])
    with timings("features"):
        x = np.concatenate([features_cached(d) for d in sets]).astype(np.float32)
        rot = np.concatenate([rotations_of(d, skel) for d in sets])
    extra = None
    if synth == "mix+pose":
        extra = pose_only_mix(skel, test_take, cfg["pose_only"])
    tests = {case: data["tests"][case, test_take] for case in CASES}
    test_x = {case: features_cached(d).astype(np.float32) for case, d in tests.items()}
    scorers = {case: FullBodyScorer(d, skel) for case, d in tests.items()}
    test_rot = {case: dataset_rotations(d, skel)[1] for case, d in tests.items()}
    results = {case: {} for case in CASES}
    pool = rot if extra is None else np.concatenate([rot, extra])
    parts = body_parts(skel)
    for case in CASES:
        near, _ = oracle_poses(test_rot[case], pool, parents=defaults["parents"], bone_weights=defaults["bone_weights"])
        results[case]["oracle"] = scorers[case](near)
        pw, _ = partwise_nearest(test_rot[case], pool, names, defaults["parents"], parts, defaults["bone_weights"])
        results[case]["part-wise oracle"] = scorers[case](pw)
    preds, starts = {}, {}
    methods = cfg["methods"] if synth != "mix+pose" else [m for m in cfg["methods"] if m in ("aligned", "parts")]
    for method in methods:
        params = dict(defaults)
        params.update(cfg["params"].get(method, {}))
        with timings(f"fit {method}"):
            t0 = time.monotonic()
            if method == "parts":
                from pipeline.learn.part_estimator import PartAlignedEstimator

                params.setdefault("part_labels", part_of_bones(names, parts).tolist())
                est = PartAlignedEstimator(**params)
            else:
                est = make_estimator(method, **params)
            est.fit(x, rot, extra_poses=extra)
            fit_s = time.monotonic() - t0
        modes = ("fast", "exact") if method == "aligned" and cfg["exact"] else (None,)
        for mode in modes:
            label = f"aligned {mode}" if method == "aligned" else method
            if mode is None and method == "aligned":
                label = "aligned fast"
            for case in CASES:
                with timings(f"predict {label}"):
                    t0 = time.monotonic()
                    pred = est.predict(test_x[case], mode=mode) if mode else est.predict(test_x[case])
                    ms = 1000 * (time.monotonic() - t0) / len(test_x[case])
                r = scorers[case](pred)
                r.update({"fit_s": fit_s, "predict_ms_per_frame": ms})
                results[case][label] = r
                preds[case, label] = pred
                if cfg.get("refine_starts") and label in cfg["refine"] and case in cfg["refine_cases"]:
                    starts[case, label] = est.candidates(test_x[case], cfg["refine_starts"])
        log(
            f"  {take_label(test_take)} / {synth} / {method}: "
            + ", ".join(f"{case} {_fold_error(results[case], method):.1f}°" for case in CASES)
        )
    for case in cfg["refine_cases"]:
        for label in cfg["refine"]:
            if (case, label) not in preds:
                continue
            with timings(f"refine {label}"):
                t0 = time.monotonic()
                refined = refine_estimates(
                    data,
                    tests[case],
                    preds[case, label],
                    cfg["refine_passes"],
                    pool,
                    cfg["search_passes"],
                    cfg["extrapolate"],
                    starts.get((case, label)),
                    **cfg["refiner"],
                )
                ms = 1000 * (time.monotonic() - t0) / len(preds[case, label])
            r = scorers[case](refined)
            r["refine_ms_per_frame"] = ms
            results[case][f"{label} + refine"] = r
            log(
                f"  {take_label(test_take)} / {synth} / {label} + refine: {case} {r['bone_axis_deg']:.1f}° "
                f"({ms / 1000:.2f} s per frame)"
            )
    return {
        "n_train_images": int(x.shape[0]),
        "n_pose_only": 0 if extra is None else int(len(extra)),
        "results": results,
    }


def refine_estimates(
    data, test_data, rotations, passes, pool, search_passes, extrapolate=True, start_rotations=None, **refiner_params
):
    """The product's refinement of a take's estimates, as ``predict --refine`` runs it: roots
    placed from the silhouettes, then each frame fitted to the test masks starting from the
    estimate (its limbs searched over configurations of the fold's training poses ``pool``)
    and from its neighbour's answer, ``passes`` times (forwards, backwards, …), the first
    pass also from ``start_rotations`` (N, K, B, 3, 3; the method's own candidates).
    ``refiner_params``: :class:`SilhouetteRefiner` settings other than the defaults."""
    from pipeline.capture.apply_model import dataset_views, fit_refiner, locate_roots
    from pipeline.capture.refine_take import refine_sequence

    model = stub_model(data)
    refiner = fit_refiner(model, data["actor"], pool, **refiner_params)
    cams, rows = dataset_views(model, test_data)
    world = locate_roots(model, cams, rows, rotations)
    refined, _, _ = refine_sequence(
        refiner,
        model,
        rotations,
        world,
        cams,
        rows,
        passes,
        start_rotations=start_rotations,
        search_passes=search_passes,
        extrapolate=extrapolate,
    )
    return refined


def stub_model(data):
    """A TrainedModel view of the experiment's training actor (what refinement and root
    placement read of a model: skeleton, bone and camera order, the actor)."""
    from pipeline.learn.training import TrainedModel

    if "model" not in data:
        path = OUT / "fb_model_stub"
        path.mkdir(parents=True, exist_ok=True)
        link = path / "actor"
        if not link.exists():
            link.symlink_to(data["actor_dir"].resolve(), target_is_directory=True)
        skel = data["actor"].skeleton
        some = next(iter(data["takes"].values()))
        data["model"] = TrainedModel(
            path, None, skel, {"cameras": some.camera_names, "bones": ["root", *skel.topological_order()]}
        )
    return data["model"]


# --------------------------------------------------------------------------- report


def tables(all_results, synths):
    lines = []
    for case in CASES:
        for synth in synths:
            folds = all_results[synth]
            labels = list(next(iter(folds.values()))["results"][case])
            rows = []
            for label in labels:
                errs = [folds[t]["results"][case][label]["bone_axis_deg"] for t in folds]
                mm = [folds[t]["results"][case][label]["mpjpe_mm"] for t in folds]
                rows.append([label, *[f"{e:.1f}" for e in errs], f"**{np.mean(errs):.1f}**", f"{np.mean(mm):.0f}"])
            heads = ["method", *[f"{take_label(t)} °" for t in folds], "mean °", "mean MPJPE mm"]
            n_img = {folds[t]["n_train_images"] for t in folds}
            lines.append(
                f"\n### {case} case, synthetic = {synth} (training images per fold: "
                f"{', '.join(map(str, sorted(n_img)))})\n"
            )
            lines.append(markdown_table(heads, rows))
    return "\n".join(lines)


def figure(all_results, synths, methods_order):
    plt = pyplot()
    fig, axes = plt.subplots(1, len(CASES), figsize=(11, 4), sharey=True)
    width = 0.8 / len(synths)
    for ax, case in zip(axes, CASES):
        labels = [
            m
            for m in methods_order
            if any(m in all_results[s][t]["results"][case] for s in synths for t in all_results[s])
        ]
        for i, synth in enumerate(synths):
            folds = all_results[synth]
            means = [
                np.mean([folds[t]["results"][case][m]["bone_axis_deg"] for t in folds])
                if m in next(iter(folds.values()))["results"][case]
                else np.nan
                for m in labels
            ]
            ax.bar(np.arange(len(labels)) + (i - (len(synths) - 1) / 2) * width, means, width, label=synth)
        ax.set_xticks(np.arange(len(labels)))
        ax.set_xticklabels(labels, rotation=45, ha="right", fontsize=8)
        ax.set_title(f"{case} case (mean of 4 left-out takes)")
        ax.axhline(10, color="k", lw=0.8, ls="--")
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylabel("bone-axis error (°)")
    axes[0].legend(fontsize=8, title="synthetic poses")
    return save_figure(fig, "fullbody_methods")


def per_bone_figure(all_results, synth, labels):
    """Per-bone error of the product's case for each label (e.g. before and after refinement)."""
    from pipeline.motion.metrics import MAJOR_BONES

    plt = pyplot()
    folds = all_results[synth]
    fig, ax = plt.subplots(figsize=(10, 3.5))
    width = 0.8 / len(labels)
    for i, label in enumerate(labels):
        vals = [
            np.mean([folds[t]["results"]["product"][label]["per_bone"][b]["bone_axis_deg"] for t in folds])
            for b in MAJOR_BONES
        ]
        ax.bar(np.arange(len(MAJOR_BONES)) + (i - (len(labels) - 1) / 2) * width, vals, width, label=label)
    ax.set_xticks(np.arange(len(MAJOR_BONES)))
    ax.set_xticklabels(MAJOR_BONES, rotation=45, ha="right", fontsize=8)
    ax.set_ylabel("bone-axis error (°)")
    ax.set_title(f"product's case, synthetic = {synth}: per bone (mean of {len(folds)} folds)")
    ax.axhline(10, color="k", lw=0.8, ls="--")
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    return save_figure(fig, "fullbody_per_bone")


# --------------------------------------------------------------------------- main


def config(quick: bool, methods, refine=(), refine_cases=("product",)):
    cfg = {
        "scale": 0.125,
        "train_frames": "::2",
        "exact": True,
        "methods": list(methods),
        "refine": list(refine),
        "refine_cases": list(refine_cases),
        "params": {"aligned": {}, "parts": {}, "lle-knn": {}, "kpca": {}},
    }
    if quick:
        cfg.update(tag="q", test_frames="::12", uniform=300, mix=300, pose_only=600)
    else:
        cfg.update(tag="d", test_frames="::4", uniform=1500, mix=1500, pose_only=3000)
    return cfg


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small training and test sets")
    parser.add_argument("--methods", nargs="+", default=["aligned", "parts", *BASELINES], help="methods to run")
    parser.add_argument(
        "--synthetic", nargs="+", default=["uniform", "mix", "mix+pose"], choices=["uniform", "mix", "mix+pose"]
    )
    parser.add_argument("--folds", nargs="+", default=list(CMU_TAKES), help="left-out takes")
    parser.add_argument("--no-exact", action="store_true", help="skip the aligned exact mode")
    parser.add_argument(
        "--refine",
        nargs="*",
        default=["aligned fast", "ridge"],
        metavar="LABEL",
        help="results refined against the test silhouettes (analysis-by-synthesis "
        "with tracking, as predict/capture --refine), e.g. 'aligned fast' ridge",
    )
    parser.add_argument("--refine-cases", nargs="+", default=["product"], choices=list(CASES))
    parser.add_argument("--refine-passes", type=int, default=3)
    parser.add_argument(
        "--refine-starts",
        type=int,
        default=0,
        metavar="K",
        help="the first pass also starts from each method's K own candidate poses "
        "(as predict/capture --refine-starts; methods that regress have none)",
    )
    parser.add_argument(
        "--limb-candidates",
        type=int,
        default=200,
        help="limb configurations searched per limb before each local solve (0: none)",
    )
    parser.add_argument("--search-passes", type=int, default=1, help="passes that search the limbs")
    parser.add_argument(
        "--orientation-search",
        action="store_true",
        help="also try the estimate's body turned about its root (off in the product)",
    )
    parser.add_argument(
        "--heading-window",
        type=int,
        default=5,
        help="frames the reversed-heading track must fit better to take over (0: off)",
    )
    parser.add_argument(
        "--hold-spread",
        type=float,
        default=0.5,
        metavar="DEG",
        help="channels the training poses hold within this spread are not refined (0: off)",
    )
    parser.add_argument(
        "--spine-twist-margin",
        type=float,
        default=0.0,
        metavar="DEG",
        help="widen the spine's twist limits by this much (the other channels: 20°)",
    )
    parser.add_argument(
        "--no-ball-joints",
        dest="ball_joints",
        action="store_false",
        help="solve the root, hips and shoulders as bounded Euler channels, as the rest",
    )
    parser.add_argument(
        "--tumble-ratio",
        type=float,
        default=2.0,
        help="a tracked frame costing this many times the frame before's is solved again "
        "from the last answer turned about the body's axes (0: off)",
    )
    parser.add_argument(
        "--tumble-deg",
        type=float,
        nargs="+",
        default=[20.0, 40.0],
        metavar="DEG",
        help="the tumble's turns: ± each of these angles about each of the body's axes",
    )
    parser.add_argument(
        "--tumble-typical",
        type=float,
        default=2.0,
        help="a tracked frame costing this many times the median of the pass's frames "
        "before it is tumbled too (0: off)",
    )
    parser.add_argument(
        "--tumble-cost",
        type=float,
        default=None,
        help="a tracked frame costing more than this is tumbled too (default: never)",
    )
    parser.add_argument(
        "--no-extrapolate",
        dest="extrapolate",
        action="store_false",
        help="no start from the root turned on at the last two answers' rate",
    )
    parser.add_argument(
        "--test-frames",
        help="test frames of each take, e.g. ::4 (default) or 0:160:4; "
        "a slice other than the default renders its own test sets",
    )
    parser.add_argument(
        "--aligned",
        nargs="+",
        default=[],
        metavar="NAME=VALUE",
        help="aligned estimator parameters, e.g. n_components=96 mu=10000 k_lle=40 k_gen=40 weights=uniform "
        "(experiments/experiment_aligned_params.py's whole-body choice)",
    )
    parser.add_argument("--tag", default="", help="suffix of the results JSON (a part of the folds)")
    parser.add_argument(
        "--merge", nargs="+", metavar="TAG", help="only report: put together the results of runs made with these --tag"
    )
    args = parser.parse_args(argv)
    cfg = config(args.quick, args.methods, args.refine, args.refine_cases)
    cfg["refine_passes"] = args.refine_passes
    cfg["refine_starts"] = args.refine_starts
    cfg["search_passes"] = args.search_passes
    cfg["extrapolate"] = args.extrapolate
    cfg["refiner"] = {
        "part_candidates": args.limb_candidates,
        "search_orientation": args.orientation_search,
        "heading_window": args.heading_window,
        "hold_spread_deg": args.hold_spread,
        "ball_joints": args.ball_joints,
        "spine_twist_margin_deg": args.spine_twist_margin,
        "tumble_ratio": args.tumble_ratio,
        "tumble_deg": args.tumble_deg,
        "tumble_typical": args.tumble_typical,
    }
    if args.tumble_cost is not None:
        cfg["refiner"]["tumble_cost"] = args.tumble_cost
    if args.test_frames:
        cfg["test_frames"] = args.test_frames
    cfg["params"]["aligned"].update(parse_setting(item) for item in args.aligned)
    cfg["exact"] = not args.no_exact
    name = "experiment_fullbody" + ("_quick" if args.quick else "") + (f"_{args.tag}" if args.tag else "")
    if args.merge:
        # folds run as separate processes (one per core), put together into one report
        import json

        all_results, timings_s, refined = {}, {}, []
        for other in args.merge:
            prefix = "experiment_fullbody" + ("_quick" if args.quick else "")
            saved = json.loads((OUT / f"{prefix}_{other}.json").read_text())
            for synth, folds in saved["results"].items():
                for take, fold in folds.items():
                    # runs of other methods on the same fold add their rows to it
                    into = all_results.setdefault(synth, {}).setdefault(take, {"results": {}})
                    into.update({k: v for k, v in fold.items() if k != "results"})
                    for case, rows in fold["results"].items():
                        into["results"].setdefault(case, {}).update(rows)
            for k, v in saved["timings"].items():
                timings_s[k] = timings_s.get(k, 0.0) + v
            refined += [r for r in saved["config"]["refine"] if r not in refined]
        report(all_results, list(all_results), refined)
        print(
            markdown_table(["stage", "wall s (summed over the runs)"], [[k, f"{v:.1f}"] for k, v in timings_s.items()])
        )
        return 0
    timings = Timings()
    log(machine_line())
    data = build_data(cfg, timings)
    all_results = {}
    for synth in args.synthetic:
        all_results[synth] = {}
        for take in args.folds:
            log(f"fold: test {take_label(take)}, synthetic {synth}")
            all_results[synth][take] = run_fold(cfg, data, take, synth, timings)
    report(all_results, args.synthetic, cfg["refine"])
    print(timings.table())
    path = write_results(
        name, {"config": cfg, "machine": machine_line(), "results": all_results, "timings": timings.seconds}
    )
    log(f"results -> {path.relative_to(REPO)}")
    return 0


def report(all_results, synths, refined):
    print(tables(all_results, synths))
    order = [
        "aligned fast",
        "aligned exact",
        "parts",
        *BASELINES,
        *[f"{label} + refine" for label in refined],
        "oracle",
        "part-wise oracle",
    ]
    figure(all_results, synths, order)
    best = "mix" if "mix" in all_results else synths[0]
    product = next(iter(all_results[best].values()))["results"]["product"]
    labels = [m for m in ("aligned fast", "aligned fast + refine") if m in product]
    if labels:
        per_bone_figure(all_results, best, labels)


if __name__ == "__main__":
    sys.exit(main())
