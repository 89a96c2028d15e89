"""``train`` a pose model on rendered datasets and ``predict`` the poses of a dataset."""

from __future__ import annotations

import json
import sys

import numpy as np

from .flags import add_overwrite, non_negative_float, non_negative_int, positive_int, share

METHOD_NAMES = ("aligned", "pca-knn", "lle-knn", "ridge", "kpca")


def register(subparsers):
    p = subparsers.add_parser(
        "train",
        help="learn a pose model from rendered datasets",
        description="Fit a silhouette → pose model on one or more datasets of the same actor and "
        "cameras (made by 'render'). 'aligned' is the report's common manifold of images and "
        "poses; the others are baselines.",
    )
    p.add_argument("datasets", nargs="+", metavar="DATASET")
    p.add_argument("--out", required=True, metavar="MODEL", help="model directory to write")
    p.add_argument("--method", choices=METHOD_NAMES, default="aligned")
    extra = p.add_mutually_exclusive_group()
    extra.add_argument(
        "--extra-poses",
        nargs="+",
        metavar="AMC",
        default=(),
        help="poses without images for the pose manifold (E_syn), from motion files",
    )
    extra.add_argument(
        "--synthetic",
        type=non_negative_int,
        default=0,
        metavar="N",
        help="N poses sampled within the ASF limits as extra pose points",
    )
    p.add_argument("--k-lle", type=positive_int, help="neighbours of the LLE graphs")
    p.add_argument("--k-gen", type=positive_int, help="neighbours whose poses make an estimate")
    p.add_argument(
        "--weights",
        choices=("lle", "uniform"),
        help="how the neighbours' poses are combined: LLE reconstruction weights or a plain mean",
    )
    p.add_argument("--ratio", type=share, help="R: fraction of the pose points that have images")
    p.add_argument("--size", type=positive_int, help="side of the square crop each view is resized to (default 60)")
    p.add_argument("--n-components", type=positive_int, help="dimension d of the embedding")
    p.add_argument("--mu", type=non_negative_float, help="weight of the pose graph against the image graph")
    p.add_argument("--mode", choices=("fast", "exact"), help="default placement of new frames")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--cameras",
        nargs="+",
        metavar="NAME",
        help="train on these of the dataset's cameras only (default all); a capture can then "
        "judge itself in a camera the model does not use",
    )
    add_overwrite(p, "a model folder that 'train' made before (never a folder of anything else)")
    p.set_defaults(func=_train)

    q = subparsers.add_parser(
        "predict",
        help="estimate the poses of a dataset's silhouettes",
        description="Estimate every frame of DATASET with MODEL and write the poses as AMC "
        "frames of the model's actor, numbered with the dataset's frame ids.",
    )
    q.add_argument("model", metavar="MODEL")
    q.add_argument("dataset", metavar="DATASET")
    q.add_argument("--out", required=True, metavar="ESTIMATE.amc")
    q.add_argument(
        "--mode",
        choices=("fast", "exact"),
        default="fast",
        help="fast: out-of-sample placement; exact: the report's enlarged eigenproblem",
    )
    q.add_argument("--quality", metavar="JSON", help="also write per-frame quality measures")
    add_refine_arguments(q)
    add_overwrite(q, "existing ESTIMATE.amc and JSON files")
    q.set_defaults(func=_predict)


def add_refine_arguments(parser) -> None:
    """--refine, --no-refine-search, --refine-starts, --refine-passes and --workers, shared by
    ``predict`` and ``capture``."""
    parser.add_argument(
        "--refine",
        action="store_true",
        help="fit each estimated pose to the silhouettes by posing the model's actor "
        "(analysis by synthesis; about 2.5–3 CPU seconds per frame for 3 passes)",
    )
    parser.add_argument(
        "--no-refine-search",
        dest="refine_search",
        action="store_false",
        help="with --refine, skip the first pass's searches (each limb tried in the "
        "configurations of the training poses; a second track facing the other way): "
        "faster, but a limb on the wrong side or a body facing the wrong way stays so",
    )
    parser.add_argument(
        "--refine-starts",
        type=non_negative_int,
        default=0,
        metavar="K",
        help="with --refine, the first pass also starts from the method's K candidate "
        "poses (the training poses nearest where it searches: the common manifold "
        "for 'aligned'; not for 'ridge') and keeps the best fit (costs more)",
    )
    parser.add_argument(
        "--refine-impl",
        choices=("fast", "legacy"),
        default="fast",
        help="with --refine: fast (exact derivatives, a small Levenberg-Marquardt solver, the "
        "limb search in one batch; default) or legacy (numerical derivatives and scipy's "
        "least_squares, as in version 0.1.0)",
    )
    parser.add_argument(
        "--refine-passes",
        type=positive_int,
        default=3,
        metavar="N",
        help="with --refine, passes over the take, alternately forwards and backwards, "
        "each frame also starting from its neighbour's answer (default 3; N times the cost)",
    )
    parser.add_argument(
        "--workers",
        type=positive_int,
        default=None,
        metavar="N",
        help="with --refine, processes refining the take's segments in parallel (default: "
        "the machine's cores; 1: in this one process); the take is the same for any N",
    )


_PARAMS = {
    "k_lle": "k_lle",
    "k_gen": "k_gen",
    "weights": "weights",
    "ratio": "ratio",
    "size": "size",
    "n_components": "n_components",
    "mu": "mu",
    "mode": "mode",
}


def _train(args) -> int:
    # deferred: a verb loads its stage only when it runs, so `--help` and the other verbs start fast
    from ..core import PipelineError
    from ..learn import METHODS, train_model

    params = {}
    valid = METHODS[args.method].parameter_names()
    for attr, name in _PARAMS.items():
        value = getattr(args, attr)
        if value is None:
            continue
        if name not in valid:
            raise PipelineError(f"--{attr.replace('_', '-')} does not apply to method {args.method!r}")
        params[name] = value
    model = train_model(
        args.datasets,
        args.out,
        method=args.method,
        extra_motions=args.extra_poses,
        synthetic=args.synthetic,
        seed=args.seed,
        cameras=args.cameras,
        overwrite=args.overwrite,
        **params,
    )
    print(
        f"model {model.path}: {args.method} on {model.info['n_frames']} frames, cameras {', '.join(model.camera_names)}"
    )
    return 0


def _predict(args) -> int:
    # deferred: a verb loads its stage only when it runs, so `--help` and the other verbs start fast
    from ..capture import predict_dataset
    from ..core import check_output_file, write_text_atomic
    from ..learn import open_model
    from ..motion import write_amc

    check_output_file(args.out, args.overwrite)
    if args.quality:
        check_output_file(args.quality, args.overwrite, "--quality")
    model = open_model(args.model)
    motion, quality = predict_dataset(
        model,
        args.dataset,
        mode=args.mode,
        refine=args.refine,
        refine_starts=args.refine_starts,
        refine_passes=args.refine_passes,
        refine_search=args.refine_search,
        refine_impl=args.refine_impl,
        workers=args.workers,
    )
    write_amc(motion, model.skeleton, args.out)
    if args.quality:
        table = {k: np.asarray(v).tolist() for k, v in quality.items()}
        table["frame_ids"] = motion.frame_ids.tolist()
        write_text_atomic(args.quality, json.dumps(table) + "\n")
    off = int(np.sum(quality.get("off_manifold", [])))
    print(f"wrote {args.out}: {motion.n_frames} frames ({off} off the training manifold)", file=sys.stderr)
    return 0
