"""``render``: training silhouettes of an actor in every calibrated camera."""

from __future__ import annotations

import os

from .flags import non_negative_int, positive_float, positive_int


def register(subparsers):
    p = subparsers.add_parser(
        "render",
        help="render a training dataset of silhouettes (every pose x every camera)",
        description="Pose the actor for every training pose and render its silhouette as each "
        "calibrated camera sees it (lens distortion included). Poses come from motion files "
        "(--motion) and/or are sampled within the ASF limits (--synthetic). Killed at any "
        "moment, the same command continues where it stopped.",
    )
    p.add_argument("--actor", required=True, help="ACTOR_DIR made by 'actor build'")
    p.add_argument("--cameras", required=True, help="calibration (Calib.toml, EasyMocap folder or JSON)")
    p.add_argument("--out", required=True, help="DATASET directory to write")
    p.add_argument("--motion", nargs="+", default=[], metavar="AMC", help="motion files to take poses from")
    p.add_argument(
        "--motion-asf",
        nargs="+",
        metavar="ASF",
        help="skeleton of the motions (one for all, or one per motion; default: found "
        "beside each AMC by name, as CMU names them)",
    )
    p.add_argument(
        "--frames", metavar="START:STOP:STEP", help="frames of each motion (AMC frame numbers, STOP included)"
    )
    p.add_argument(
        "--synthetic", type=non_negative_int, default=0, metavar="N", help="also sample N poses within the ASF limits"
    )
    p.add_argument(
        "--mix",
        type=non_negative_int,
        default=0,
        metavar="N",
        help="also make N mix-and-match poses: each body part (trunk, each arm, each leg) "
        "taken from a different random frame of the --motion files, turned about the vertical",
    )
    p.add_argument(
        "--joints", nargs="+", metavar="BONE", help="sample only these bones; the others stay at the bind pose"
    )
    p.add_argument("--no-yaw", action="store_true", help="do not turn synthetic poses about the vertical")
    p.add_argument("--seed", type=int, default=0, help="random seed of the synthetic poses")
    p.add_argument(
        "--placement",
        choices=("centre", "motion"),
        default="centre",
        help="centre: root moved horizontally to the world origin (default); "
        "motion: the AMC root translation through the fixed ASF to world mapping",
    )
    p.add_argument(
        "--scale",
        type=positive_float,
        default=0.125,
        help="image size as a fraction of the calibration's (default 1/8)",
    )
    p.add_argument(
        "--backend",
        choices=("raster", "bpy"),
        default="raster",
        help="raster: OpenCV rasteriser (fast); bpy: Blender Workbench",
    )
    p.add_argument(
        "--workers",
        type=positive_int,
        default=None,
        metavar="N",
        help="parallel render processes (default: the machine's cores)",
    )
    p.add_argument("--chunk-size", type=positive_int, default=64, help="frames per stored chunk")
    p.add_argument(
        "--rgb",
        action="store_true",
        help="also store shaded colour frames of the actor over a background (a "
        "stand-in for real footage; same lens distortion as the masks)",
    )
    p.add_argument(
        "--background",
        metavar="IMAGE|DIR|COLOUR",
        help="background of the colour frames: one image, a folder with <camera>.png, "
        "or a colour like #808080 (default; needs --rgb)",
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace a dataset that 'render' made with other settings (never a folder of anything else)",
    )
    p.set_defaults(func=_render)


def _render(args) -> int:
    # deferred: a verb loads its stage only when it runs, so `--help` and the other verbs start fast
    from ..actor import load_actor
    from ..cameras import load_calibration
    from ..core import PipelineError
    from ..motion import concatenate, poses_from_motions, sample_synthetic_poses
    from ..render import render_dataset

    if not args.motion and args.synthetic <= 0:
        raise PipelineError("no poses: give --motion AMC files and/or --synthetic N")
    if args.mix and not args.motion:
        raise PipelineError("--mix N needs --motion files to take the body parts from")
    actor = load_actor(args.actor)
    cameras = load_calibration(args.cameras)
    sets = []
    if args.motion:
        sets.append(
            poses_from_motions(
                actor.skeleton, args.motion, args.motion_asf, frames=args.frames, placement=args.placement
            )
        )
    if args.synthetic > 0:
        first = 1 + sum(s.n_frames for s in sets)
        sets.append(
            sample_synthetic_poses(
                actor.skeleton,
                args.synthetic,
                bind=actor.bind,
                joints=args.joints,
                yaw=not args.no_yaw,
                seed=args.seed,
                first_id=first,
            )
        )
    if args.mix > 0:
        # deferred: a verb loads its stage only when it runs, so `--help` and the other verbs start fast
        from ..motion import mix_pose_set

        first = 1 + sum(s.n_frames for s in sets)
        sets.append(mix_pose_set(sets[0], args.mix, seed=args.seed, yaw=not args.no_yaw, first_id=first))
    pose_set = concatenate(sets) if len(sets) > 1 else sets[0]
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    workers = min(args.workers or cores, cores)
    out = render_dataset(
        args.actor,
        cameras,
        pose_set,
        args.out,
        scale=args.scale,
        backend=args.backend,
        workers=workers,
        chunk_size=args.chunk_size,
        rgb=args.rgb,
        background=args.background,
        overwrite=args.overwrite,
    )
    print(f"dataset {out}: {pose_set.n_frames} frames x {len(cameras)} cameras")
    _report_flags(out)
    return 0


def _report_flags(out) -> None:
    """One line per kind of flagged view, so that a badly placed rig is noticed."""
    # deferred: a verb loads its stage only when it runs, so `--help` and the other verbs start fast
    from ..render import dataset as ds

    flags = ds.open_dataset(out).flags()
    for bit, text in (
        (ds.FLAG_OUT_OF_VIEW, "a joint outside the image"),
        (ds.FLAG_TOUCHES_BORDER, "the silhouette touching the border"),
        (ds.FLAG_EMPTY, "nothing of the actor visible"),
    ):
        count = int(((flags & bit) != 0).sum())
        if count:
            print(f"flagged: {count} of {flags.size} views with {text}")
