"""The report's §7 single-shoulder experiment, in the product's case and the generic case.

Only the left shoulder (lhumerus) moves. Training: synthetic lhumerus poses within the ASF
limits (what ``render --joints lhumerus --synthetic N --no-yaw`` renders) on the actor built
from a simulated scan of a bundled body. Tests: the lhumerus channels of evenly spaced
frames of the bundled CMU takes (every other bone at the bind pose), rendered on

- the body's true mesh (the product's case: scan → actor vs the real person),
- the other body's true mesh (the generic case: another person),
- the training actor itself (no model gap; a diagnostic).

Score: mean lhumerus bone-axis error (eq. 33) by ``evaluate_motions(..., bones=["lhumerus"])``.

Every parameter is chosen on held-out validation renders of *training-time* data only:
synthetic poses (other seed) rendered on a second actor made by scanning the training
actor's own mesh again (``rescanned``), so that validation sees a scan → mesh gap like the
test's; renders of the training actor itself are reported beside it.

Figures (out/bench/figures/): Fig. 17 error surface k_gen × R, Fig. 15 kernel spectra
before/after alignment, Fig. 14 embeddings, Fig. 18 neighbours on the sphere.

    .venv/bin/python experiments/experiment_shoulder.py            # default (~10 min fresh, less cached)
    .venv/bin/python experiments/experiment_shoulder.py --quick    # smoke run
    .venv/bin/python experiments/experiment_shoulder.py --n-train 6000 --margin 15   # denser, wider
"""

from __future__ import annotations

import argparse

import numpy as np
from experiment_common import (
    BODIES,
    FIGURE_TAG,
    Scorer,
    Timings,
    angle_deg,
    bone_directions,
    cmu_shoulder_poses,
    estimator_defaults,
    features_cached,
    finish,
    log,
    machine_line,
    markdown_table,
    mesh_actor,
    other_body,
    pyplot,
    render_cached,
    rescanned_actor,
    rotations_of,
    save_figure,
    scanned_actor,
    shoulder_training_poses,
    summary,
)

from pipeline.actor.build import load_actor
from pipeline.learn import manifold as mf
from pipeline.learn import pose_estimator as pe
from pipeline.motion.kinematics import forward_kinematics

BONE = "lhumerus"
PROTOTYPE = {"k_lle": 20, "k_gen": 5, "mu": 100.0, "n_components": 12}  # docs/conventions.md's prototype
CASES = ("product", "generic", "same actor")


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--body", choices=BODIES, default="male", help="the scanned person (default male)")
    ap.add_argument("--n-train", type=int, default=3000, help="synthetic training poses (default 3000)")
    ap.add_argument("--n-val", type=int, default=400, help="validation poses per validation actor (default 400)")
    ap.add_argument("--per-take", type=int, default=150, help="test frames per CMU take (default 150)")
    ap.add_argument("--scale", type=float, default=0.125, help="render scale of the calibration (default 1/8)")
    ap.add_argument(
        "--sizes", type=int, nargs="+", default=[40, 60], help="crop sizes the validation chooses from (default 40 60)"
    )
    ap.add_argument(
        "--margin",
        type=float,
        default=0.0,
        help="widen the sampled ASF limits by this many degrees (default 0: within limits)",
    )
    ap.add_argument("--workers", type=int, default=2, help="render processes (default 2)")
    ap.add_argument("--quick", action="store_true", help="small smoke run (~1-2 min)")
    args = ap.parse_args(argv)
    if args.quick:
        args.n_train, args.n_val, args.per_take, args.sizes = 400, 80, 15, [40]
    return args


def settings_tag(args) -> str:
    """Names this run's results and figures: runs with other settings do not overwrite them."""
    if args.quick:
        return "quick"
    return (
        f"{args.body}_n{args.n_train}_m{args.margin:g}_s{args.scale:g}_"
        f"sz{'-'.join(map(str, args.sizes))}_t{args.per_take}"
    )


# --------------------------------------------------------------------------- data


def build_data(args, timings):
    body, other = args.body, other_body(args.body)
    tag = f"s{args.scale:g}_m{args.margin:g}"
    with timings("actors"):
        train_dir = scanned_actor(body)
        rescan_dir = rescanned_actor(body)
        test_dirs = {"product": mesh_actor(body), "generic": mesh_actor(other), "same actor": train_dir}
        train_actor, rescan_actor = load_actor(train_dir), load_actor(rescan_dir)
    with timings("render"):
        train = render_cached(
            f"sh_train_{body}_{tag}_n{args.n_train}",
            train_dir,
            shoulder_training_poses(train_actor, args.n_train, 0, margin_deg=args.margin),
            args.scale,
            args.workers,
        )
        val = {
            "rescanned": render_cached(
                f"sh_val_{body}_rescanned_{tag}_n{args.n_val}",
                rescan_dir,
                shoulder_training_poses(rescan_actor, args.n_val, 1, margin_deg=args.margin),
                args.scale,
                args.workers,
            ),
            "training actor": render_cached(
                f"sh_val_{body}_scanned_{tag}_n{args.n_val}",
                train_dir,
                shoulder_training_poses(train_actor, args.n_val, 1, margin_deg=args.margin),
                args.scale,
                args.workers,
            ),
        }
        tests = {}
        for case, actor_dir in test_dirs.items():
            name = actor_dir.name if case != "same actor" else f"{body}_training"
            tests[case] = render_cached(
                f"sh_test_{name}_s{args.scale:g}_t{args.per_take}",
                actor_dir,
                cmu_shoulder_poses(load_actor(actor_dir), args.per_take),
                args.scale,
                args.workers,
            )
    actors = {
        "train": train_actor,
        "product": load_actor(test_dirs["product"]),
        "generic": load_actor(test_dirs["generic"]),
        "same actor": train_actor,
    }
    return train, val, tests, actors


class Data:
    """Features (per crop size, cached) and rotations of every dataset of the experiment."""

    def __init__(self, train, val, tests):
        self.train, self.val, self.tests = train, val, tests
        self.skeleton = train.skeleton
        self.rot = rotations_of(train)
        self.defaults = estimator_defaults(self.skeleton)
        self.val_scorers = {k: Scorer(d, self.skeleton, [BONE]) for k, d in val.items()}
        self.test_scorers = {k: Scorer(d, self.skeleton, [BONE]) for k, d in tests.items()}
        self._features = {}

    def x(self, which, size):
        key = (which, size)
        if key not in self._features:
            data = {
                "train": self.train,
                **{f"val:{k}": v for k, v in self.val.items()},
                **{f"test:{k}": v for k, v in self.tests.items()},
            }[which]
            self._features[key] = features_cached(data, size)
        return self._features[key]

    def val_error(self, est, size, which="rescanned"):
        return float(self.val_scorers[which].per_frame(est.predict(self.x(f"val:{which}", size))).mean())


# --------------------------------------------------------------------------- tuning


def tune_aligned(data, args, timings):
    """Coordinate search on the rescanned validation set, starting from the prototype."""
    grid = {"size": list(args.sizes), "k_lle": [10, 20, 30], "mu": [10.0, 100.0, 1000.0], "n_components": [6, 12, 20]}
    if args.quick:
        grid = {"size": list(args.sizes), "k_lle": [20], "mu": [100.0], "n_components": [12]}
    k_gens = [3, 5, 8, 12]
    best = {**PROTOTYPE, "size": 60 if 60 in args.sizes else args.sizes[0]}
    tried = {}
    log_rows = []

    def score(params):
        key = tuple(sorted((k, v) for k, v in params.items() if k != "k_gen"))
        if key not in tried:
            p = dict(key)
            est = pe.AlignedManifoldEstimator(**{k: v for k, v in p.items()}, **data.defaults)
            with timings("tuning fits"):
                est.fit(data.x("train", p["size"]), data.rot)
            errs = {}
            for kg in k_gens:
                est.set_params(k_gen=kg)
                errs[kg] = data.val_error(est, p["size"])
            tried[key] = errs
            kg = min(errs, key=errs.get)
            log_rows.append([p["size"], p["k_lle"], p["mu"], p["n_components"], kg, f"{errs[kg]:.2f}"])
            log(f"tune aligned {p}: best k_gen {kg} -> {errs[kg]:.2f} deg (validation, rescanned actor)")
        errs = tried[key]
        kg = min(errs, key=errs.get)
        return errs[kg], kg

    for name, values in grid.items():
        results = {}
        for v in values:
            results[v] = score({**best, name: v})
        v = min(results, key=lambda key: results[key][0])
        best[name] = v
        best["k_gen"] = results[v][1]
    err, best["k_gen"] = score(best)
    return best, err, log_rows


BASELINES = {
    "pca-knn": ([{"weights": "lle"}, {"weights": "uniform"}], [1, 3, 5, 8, 12]),
    "lle-knn": ([{"k_lle": 20, "n_components": 12}], [3, 5, 8, 12]),
    "ridge": (
        [{"kernel": "rbf", "alpha": a} for a in (1e-3, 1e-2, 1e-1)] + [{"kernel": "linear", "alpha": 1e-2}],
        None,
    ),
    "kpca": (
        [{"n_components": c, "gamma_scale": g} for c in (12, 50) for g in (0.5, 2.0)]
        + [{"n_components": 50, "preimage": "ridge"}],
        [3, 5, 8],
    ),
}


def tune_baseline(method, data, size, timings, quick=False):
    configs, k_gens = BASELINES[method]
    if quick:
        configs, k_gens = configs[:1], (k_gens[:2] if k_gens else None)
    best = (np.inf, None)
    for cfg in configs:
        est = pe.make_estimator(method, size=size, **cfg, **data.defaults)
        with timings("tuning fits"):
            est.fit(data.x("train", size), data.rot)
        for kg in k_gens or [None]:
            if kg is not None:
                est.set_params(k_gen=kg)
            err = data.val_error(est, size)
            if err < best[0]:
                best = (err, {**cfg, **({"k_gen": kg} if kg else {})})
    log(f"tune {method}: {best[1]} -> {best[0]:.2f} deg (validation)")
    return best[1], best[0]


# --------------------------------------------------------------------------- scoring


def bind_offset_deg(train_actor, test_actor) -> float:
    """Angle between the two actors' fitted lhumerus directions at their bind poses: the
    error of an estimator that reproduced the visible arm exactly (the meshes are the same
    person in the same A-pose, so any difference is the skeleton fit's)."""
    a = forward_kinematics(train_actor.skeleton, train_actor.bind)
    b = forward_kinematics(test_actor.skeleton, test_actor.bind)
    return float(angle_deg(a.directions()[0, a.index(BONE)], b.directions()[0, b.index(BONE)]))


def evaluate(data, est, size, mode="fast"):
    """Per case: evaluate_motions' mean, and the per-frame errors."""
    out, frames, extra = {}, {}, {}
    for case, scorer in data.test_scorers.items():
        rot, quality = est.predict_with_quality(data.x(f"test:{case}", size), mode=mode)
        report = scorer.report(rot)
        frames[case] = scorer.per_frame(rot)
        out[case] = report["bone_axis_deg"]
        if "placed_exact" in quality:
            extra[case] = float(np.mean(quality["placed_exact"]))
    return out, frames, extra


def oracles(data):
    """Coverage limits: nearest training pose (pose feature) and nearest training arm axis."""
    axes_train = bone_directions(data.skeleton, data.rot, BONE)
    pose, axis = {}, {}
    for case, scorer in data.test_scorers.items():
        truth_rot = rotations_of(data.tests[case], data.skeleton)
        nearest, _ = pe.oracle_poses(truth_rot, data.rot, **data.defaults)
        pose[case] = float(scorer.per_frame(nearest).mean())
        cos = scorer.directions() @ axes_train.T
        axis[case] = float(np.degrees(np.arccos(np.clip(cos.max(axis=1), -1, 1))).mean())
    return pose, axis


# --------------------------------------------------------------------------- figures


def error_surface(data, params, args, timings):
    """Fig. 17: product-case error over k_gen × R for the aligned method and pca-knn (the
    same images at each R; the aligned method also gets the other poses, without images)."""
    ratios = [0.2, 0.3, 0.5, 0.7, 1.0] if not args.quick else [0.5, 1.0]
    k_gens = [1, 2, 3, 4, 5, 6, 8, 10, 12] if not args.quick else [3, 5]
    size = params["size"]
    x = data.x("train", size)
    n = x.shape[0]
    rng = np.random.default_rng(0)
    order = rng.permutation(n)
    surfaces = {
        m: {c: np.zeros((len(ratios), len(k_gens))) for c in ("product", "generic")} for m in ("aligned", "pca-knn")
    }
    for i, r in enumerate(ratios):
        keep = np.sort(order[: max(int(round(r * n)), params["k_lle"] + 2)])
        rest = np.setdiff1d(np.arange(n), keep)
        aligned = pe.AlignedManifoldEstimator(
            **{k: v for k, v in params.items() if k != "size"}, size=size, **data.defaults
        )
        knn = pe.PcaKnnEstimator(size=size, **data.defaults)
        with timings("surface fits"):
            aligned.fit(x[keep], data.rot[keep], extra_poses=data.rot[rest] if rest.size else None)
            knn.fit(x[keep], data.rot[keep])
        for j, kg in enumerate(k_gens):
            for method, est in (("aligned", aligned), ("pca-knn", knn)):
                est.set_params(k_gen=kg)
                for case in ("product", "generic"):
                    rot = est.predict(data.x(f"test:{case}", size))
                    surfaces[method][case][i, j] = data.test_scorers[case].per_frame(rot).mean()
        log(
            f"surface R = {r}: aligned {surfaces['aligned']['product'][i].min():.2f}, "
            f"pca-knn {surfaces['pca-knn']['product'][i].min():.2f} deg (best k_gen, product)"
        )
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    a, b = surfaces["aligned"]["product"], surfaces["pca-knn"]["product"]
    vmin, vmax = min(a.min(), b.min()), np.percentile(np.concatenate([a.ravel(), b.ravel()]), 90)
    for ax, grid, title, cmap, lim in (
        (axes[0], a, "aligned manifold (fast)", "viridis", (vmin, vmax)),
        (axes[1], b, "PCA + k neighbours", "viridis", (vmin, vmax)),
        (axes[2], a - b, "aligned − PCA", "RdBu_r", None),
    ):
        if lim is None:
            m = np.abs(grid).max()
            lim = (-m, m)
        im = ax.imshow(grid, origin="lower", aspect="auto", cmap=cmap, vmin=lim[0], vmax=lim[1])
        for (ii, jj), v in np.ndenumerate(grid):
            ax.text(
                jj,
                ii,
                f"{v:.1f}",
                ha="center",
                va="center",
                fontsize=7,
                color="w" if cmap == "viridis" and v < (lim[0] + lim[1]) / 2 else "k",
            )
        ax.set_xticks(range(len(k_gens)), k_gens)
        ax.set_yticks(range(len(ratios)), ratios)
        ax.set_xlabel("k_gen")
        ax.set_ylabel("R (pose points with images / all)")
        ax.set_title(title, fontsize=10)
        fig.colorbar(im, ax=ax, shrink=0.8, label="deg")
    fig.suptitle(
        f"Fig. 17: mean lhumerus bone-axis error, product's case (N = {n}, k_lle {params['k_lle']}, "
        f"mu {params['mu']:g}, d {params['n_components']})",
        fontsize=10,
    )
    save_figure(fig, "shoulder_fig17_surface")
    return {
        "ratios": ratios,
        "k_gen": k_gens,
        "surfaces": {m: {c: s.tolist() for c, s in v.items()} for m, v in surfaces.items()},
    }


def spectra_and_embeddings(data, est, params):
    """Fig. 15 (kernel eigenvalues before/after alignment) and Fig. 14 (embeddings)."""
    x = est.pca_.transform(data.x("train", params["size"]))
    n_show = 20
    m_x, _, _ = mf.lle_matrix(x, params["k_lle"], est.reg)
    vals_x, vecs_x = mf.bottom_eigenvectors(m_x, n_show)
    feat = pe.pose_features(data.rot, "auto", data.defaults["parents"], data.defaults["bone_weights"])
    m_e, _, _ = mf.lle_matrix(feat, params["k_lle"], est.reg)
    idx = np.arange(x.shape[0])
    m_y = mf.align_graphs(m_x, idx, m_e, idx, x.shape[0], params["mu"])
    vals_y, _ = mf.bottom_eigenvectors(m_y, n_show)
    spectra = {}
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.2), sharey=True)
    for ax, vals, title in (
        (axes[0], vals_x, "LLE of the images (before alignment)"),
        (axes[1], vals_y, f"common manifold (after, mu = {params['mu']:g})"),
    ):
        lam = 1.0 / np.maximum(vals[1:], 1e-300)  # λ_K = 1/λ_M, constant vector dropped
        share = lam / lam.sum()
        spectra[title] = share.tolist()
        ax.bar(np.arange(1, n_show + 1), share, color="tab:blue")
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("kernel principal component n")
        ax.set_xticks(range(1, n_show + 1, 2))
    axes[0].set_ylabel("λ_n / Σλ (of the first 20)")
    fig.suptitle("Fig. 15: eigenvalues of the LLE kernel K = M† before and after alignment", fontsize=10, y=1.04)
    save_figure(fig, "shoulder_fig15_spectra")

    axis = bone_directions(data.skeleton, data.rot, BONE)
    colours = np.clip((axis + 1) / 2, 0, 1)
    before = vecs_x[:, 1:4] / np.sqrt(np.maximum(vals_x[1:4], 1e-300))
    after = est.embedding_[:, :3]
    fig = plt.figure(figsize=(10, 4.5))
    for i, (coords, title) in enumerate(((before, "LLE of the images"), (after, "aligned common manifold"))):
        ax = fig.add_subplot(1, 2, i + 1, projection="3d")
        ax.scatter(coords[:, 0], coords[:, 1], coords[:, 2], c=colours, s=3, depthshade=False)
        ax.set_title(title, fontsize=10)
        ax.set_xticks([]), ax.set_yticks([]), ax.set_zticks([])
    fig.suptitle("Fig. 14: first three coordinates, coloured by the arm axis (RGB = (axis + 1) / 2)", fontsize=10)
    save_figure(fig, "shoulder_fig14_embedding")
    top3 = {k: float(np.sum(v[:3])) for k, v in spectra.items()}
    return {"spectra": spectra, "top3_share": top3}


def neighbour_sphere(data, est, params, frame_errors):
    """Fig. 18: arm axes of a test frame's k nearest training points in PCA space and on
    the aligned manifold; the mean angle of the neighbours' axes to the true axis."""
    case = "product"
    size = params["size"]
    x_train = est.pca_.transform(data.x("train", size))
    x_test = est.pca_.transform(data.x(f"test:{case}", size))
    y_test = est.place_fast(x_test)
    truth = data.test_scorers[case].directions()
    axes_train = bone_directions(data.skeleton, data.rot, BONE)
    ks = [5, 20, 50, 150]
    kmax = max(ks)
    idx_pca, _ = mf.nearest_neighbors(x_train, x_test, kmax)
    idx_man, _ = mf.nearest_neighbors(est.embedding_, y_test, kmax)
    idx_pose, _ = mf.nearest_neighbors(axes_train, truth, kmax)
    spread = {}
    for name, idx in (("PCA space", idx_pca), ("aligned manifold", idx_man), ("arm-axis space (ideal)", idx_pose)):
        ang = angle_deg(axes_train[idx], truth[:, None, :])
        spread[name] = {k: float(ang[:, :k].mean()) for k in ks}
    f = int(np.argmin(np.abs(frame_errors - np.median(frame_errors))))
    centre = truth[f]
    flat_train = _azimuthal(axes_train, centre)
    reach = 1.2 * max(angle_deg(axes_train[idx[f]], centre).max() for idx in (idx_pca, idx_man))
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 5), sharex=True, sharey=True)
    for ax, (idx, title) in zip(axes, ((idx_pca, "PCA space"), (idx_man, "aligned manifold"))):
        near = flat_train[np.linalg.norm(flat_train, axis=1) < reach]
        ax.scatter(*near.T, s=2, c="0.75", label="training arm axes")
        ax.scatter(*flat_train[idx[f]].T, s=12, c="tab:red", label=f"its {kmax} nearest")
        ax.scatter([0], [0], s=220, c="gold", marker="*", edgecolors="k", zorder=3, label="true arm axis")
        ax.set_title(f"{title}: mean angle {angle_deg(axes_train[idx[f]], centre).mean():.1f} deg", fontsize=10)
        ax.set_aspect("equal")
        ax.set_xlim(-reach, reach)
        ax.set_ylim(-reach, reach)
        ax.set_xlabel("deg from the true axis")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="lower left", fontsize=8)
    fig.suptitle(
        f"Fig. 18: arm axes of the {kmax} nearest training points of a test frame (product's case, the "
        "frame with the median error;\nazimuthal equidistant projection of the sphere about the true axis)",
        fontsize=10,
    )
    save_figure(fig, "shoulder_fig18_sphere")
    return spread


def _azimuthal(points, centre):
    """Unit vectors → 2-D azimuthal equidistant coordinates (degrees) about ``centre``."""
    helper = np.array([1.0, 0, 0]) if abs(centre[0]) < 0.9 else np.array([0, 1.0, 0])
    e1 = np.cross(centre, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(centre, e1)
    theta = np.radians(angle_deg(points, centre[None, :]))
    phi = np.arctan2(points @ e2, points @ e1)
    return np.degrees(theta)[:, None] * np.stack([np.cos(phi), np.sin(phi)], axis=1)


# --------------------------------------------------------------------------- main


def main(argv=None):
    args = parse_args(argv)
    tag = settings_tag(args)
    FIGURE_TAG["prefix"] = "" if tag == settings_tag(parse_args([])) else f"{tag}_"
    timings = Timings()
    log(f"shoulder experiment: {machine_line()}")
    log(
        f"settings: body {args.body}, N = {args.n_train}, validation {args.n_val}, {args.per_take} frames per "
        f"take, scale {args.scale:g}, sizes {args.sizes}, limits margin {args.margin:g} deg"
    )
    train, val, tests, actors = build_data(args, timings)
    data = Data(train, val, tests)
    with timings("features"):
        for size in args.sizes:
            for which in ["train", *[f"val:{k}" for k in val], *[f"test:{k}" for k in tests]]:
                data.x(which, size)

    params, val_err, tune_rows = tune_aligned(data, args, timings)
    size = params["size"]
    log(f"chosen on validation: {params} ({val_err:.2f} deg)")
    results = {"settings": vars(args), "machine": machine_line(), "aligned_params": params, "tuning": tune_rows}

    methods = {}
    val_errors = {"aligned, fast (tuned)": val_err}
    est = pe.AlignedManifoldEstimator(**{k: v for k, v in params.items() if k != "size"}, size=size, **data.defaults)
    with timings("final fits"):
        est.fit(data.x("train", size), data.rot)
    with timings("predict (fast)"):
        methods["aligned, fast (tuned)"] = (params, *evaluate(data, est, size, "fast"))
    with timings("predict (exact)"):
        methods["aligned, exact (tuned)"] = (params, *evaluate(data, est, size, "exact"))
    proto = pe.AlignedManifoldEstimator(**PROTOTYPE, size=60, **data.defaults)
    with timings("final fits"):
        proto.fit(data.x("train", 60) if 60 in args.sizes else data.x("train", size), data.rot)
    proto_size = 60 if 60 in args.sizes else size
    methods["aligned, fast (prototype params)"] = (PROTOTYPE, *evaluate(data, proto, proto_size))
    val_errors["aligned, fast (prototype params)"] = data.val_error(proto, proto_size)
    knn3 = pe.PcaKnnEstimator(k_gen=3, weights="uniform", size=size, **data.defaults)
    knn3.fit(data.x("train", size), data.rot)
    methods["pca-knn, 3 uniform (the report's PCA)"] = ({"k_gen": 3, "weights": "uniform"}, *evaluate(data, knn3, size))
    val_errors["pca-knn, 3 uniform (the report's PCA)"] = data.val_error(knn3, size)
    for method in BASELINES:
        cfg, val_errors[f"{method} (tuned)"] = tune_baseline(method, data, size, timings, args.quick)
        b = pe.make_estimator(method, size=size, **cfg, **data.defaults)
        with timings("final fits"):
            b.fit(data.x("train", size), data.rot)
        methods[f"{method} (tuned)"] = (cfg, *evaluate(data, b, size))

    pose_oracle, axis_oracle = oracles(data)
    offsets = {case: bind_offset_deg(actors["train"], actors[case]) for case in CASES}

    rows = []
    for label, (cfg, means, frames, extra) in methods.items():
        rows.append(
            [label, f"{val_errors[label]:.2f}" if label in val_errors else "-"]
            + [f"{means[c]:.2f}" for c in CASES]
            + [f"{np.median(frames['product']):.2f} / {np.percentile(frames['product'], 90):.1f}"]
            + [", ".join(f"{c} {v:.0%}" for c, v in extra.items()) or "-"]
        )
    rows.append(["oracle: nearest training pose", "-"] + [f"{pose_oracle[c]:.2f}" for c in CASES] + ["-", "-"])
    rows.append(["oracle: nearest training arm axis", "-"] + [f"{axis_oracle[c]:.2f}" for c in CASES] + ["-", "-"])
    rows.append(
        ["skeleton-fit offset at bind (a perfect estimator's error)", "-"]
        + [f"{offsets[c]:.2f}" for c in CASES]
        + ["-", "-"]
    )
    table = markdown_table(
        ["method", "validation", "product", "generic", "same actor", "product median / p90", "placed exact"], rows
    )
    print("\n== mean lhumerus bone-axis error, degrees (evaluate_motions, bones=['lhumerus'])")
    print(table)

    lim = np.array(data.skeleton.bones[BONE].limits)
    inside = {}
    for case, d in tests.items():
        v = d.poses.channels[BONE]
        inside[case] = ~((v < lim[:, 0]) | (v > lim[:, 1])).any(axis=1)
    f = methods["aligned, fast (tuned)"][2]
    split_rows = [
        [
            case,
            f"{inside[case].mean():.0%}",
            f"{f[case][inside[case]].mean():.2f}",
            f"{f[case][~inside[case]].mean():.2f}" if (~inside[case]).any() else "-",
        ]
        for case in CASES
    ]
    print("\n== aligned fast (tuned): test frames within / outside the ASF limits of lhumerus")
    print(markdown_table(["case", "frames within limits", "error within", "error outside"], split_rows))

    results.update(
        {
            "table": {
                label: {"params": cfg, "mean": means, "product": summary(frames["product"]), "placed_exact": extra}
                for label, (cfg, means, frames, extra) in methods.items()
            },
            "validation": val_errors,
            "oracle_pose": pose_oracle,
            "oracle_axis": axis_oracle,
            "bind_offset": offsets,
            "within_limits": {c: [float(inside[c].mean()), float(f[c][inside[c]].mean())] for c in CASES},
            "markdown": table,
        }
    )

    with timings("figures"):
        results["surface"] = error_surface(data, params, args, timings)
        results["spectra"] = spectra_and_embeddings(data, est, params)
        spread = neighbour_sphere(data, est, params, methods["aligned, fast (tuned)"][2]["product"])
    results["neighbour_spread"] = spread
    sr = results["surface"]
    print("\n== Fig. 17 surface (product's case), rows R, columns k_gen " + str(sr["k_gen"]))
    for m in ("aligned", "pca-knn"):
        print(
            markdown_table(
                ["R", *sr["k_gen"]],
                [[r, *[f"{v:.2f}" for v in row]] for r, row in zip(sr["ratios"], sr["surfaces"][m]["product"])],
            )
        )
        print(f"({m})")
    print("\n== Fig. 15: share of the first 20 kernel eigenvalues in the top 3")
    for k, v in results["spectra"]["top3_share"].items():
        print(f"   {k}: {v:.2f}")
    print("\n== Fig. 18: mean angle (deg) between the true arm axis and its k neighbours' axes (product's case)")
    ks = list(next(iter(spread.values())))
    print(
        markdown_table(
            ["neighbours found in", *[f"k = {k}" for k in ks]],
            [[name, *[f"{v[k]:.2f}" for k in ks]] for name, v in spread.items()],
        )
    )
    finish(timings, results, f"shoulder_{settings_tag(args)}")


if __name__ == "__main__":
    main()
