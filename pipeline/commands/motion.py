"""Verbs on motion files: ``convert`` (ASF/AMC → BVH) and ``evaluate`` (error metrics)."""

from __future__ import annotations

import json
import sys

from .flags import add_overwrite, positive_float


def register(subparsers):
    convert = subparsers.add_parser(
        "convert",
        help="convert an Acclaim ASF/AMC motion to BVH",
        description="Write an Acclaim motion as BVH: joints named after the ASF bones, each "
        "joint's origin at its bone's start, an End Site at each leaf bone's end, Y up.",
    )
    convert.add_argument("asf", help="skeleton file (SUBJECT.asf)")
    convert.add_argument("amc", help="motion file (MOTION.amc)")
    convert.add_argument("out", help="BVH file to write")
    convert.add_argument("--fps", type=positive_float, default=120.0, help="frame rate (default 120, CMU's)")
    convert.add_argument(
        "--scale",
        choices=("metres", "inches", "asf"),
        default="metres",
        help="length unit of the BVH (default metres; asf keeps ASF units)",
    )
    add_overwrite(convert, "an existing BVH file")
    convert.set_defaults(func=_convert)

    evaluate = subparsers.add_parser(
        "evaluate",
        help="score an estimated motion against the truth",
        description="Print one JSON object: bone_axis_deg (mean angle between true and "
        "estimated world bone directions, the report's eq. 33), mpjpe_mm (root-relative mean "
        "bone end-point distance), frames and a per_bone table. Frames are matched by number.",
    )
    evaluate.add_argument("--asf", required=True, help="skeleton of both motions")
    evaluate.add_argument("truth", help="true motion (AMC)")
    evaluate.add_argument("estimate", help="estimated motion (AMC)")
    evaluate.add_argument("--estimate-asf", help="skeleton of the estimate, if not --asf")
    evaluate.add_argument(
        "--bones", nargs="+", metavar="BONE", help="bones to score (default: the major bones of docs/conventions.md)"
    )
    evaluate.add_argument(
        "--align",
        choices=("none", "intersect", "index"),
        default="none",
        help="how to pair frames when the two files' frame numbers differ: "
        "'intersect' scores the shared frame numbers, 'index' pairs by "
        "position; default: a mismatch is an error",
    )
    evaluate.set_defaults(func=_evaluate)


def _convert(args) -> int:
    # deferred: a verb loads its stage only when it runs, so `--help` and the other verbs start fast
    from ..core import check_output_file
    from ..motion import read_amc, read_asf, write_bvh

    check_output_file(args.out, args.overwrite, "OUT")
    skeleton = read_asf(args.asf)
    motion = read_amc(args.amc, skeleton)
    write_bvh(skeleton, motion, args.out, fps=args.fps, scale=args.scale)
    print(
        f"wrote {args.out}: {motion.n_frames} frames, {len(skeleton.bones) + 1} joints, {args.scale}", file=sys.stderr
    )
    return 0


def _evaluate(args) -> int:
    # deferred: a verb loads its stage only when it runs, so `--help` and the other verbs start fast
    from ..motion import evaluate_motions, read_amc, read_asf

    skeleton = read_asf(args.asf)
    est_skeleton = read_asf(args.estimate_asf) if args.estimate_asf else skeleton
    truth = read_amc(args.truth, skeleton)
    estimate = read_amc(args.estimate, est_skeleton)
    report = evaluate_motions(
        skeleton, truth, estimate, bones=args.bones, align=args.align, estimate_skeleton=est_skeleton
    )
    json.dump(report, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0
