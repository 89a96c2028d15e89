"""``capture``: multi-camera footage → the actor's motion (AMC, BVH, a Blender Action)."""

from __future__ import annotations

import json

from .flags import add_overwrite, non_negative_float, non_negative_int, positive_float, positive_int
from .learn import add_refine_arguments


def register(subparsers):
    p = subparsers.add_parser(
        "capture",
        help="capture a take from calibrated footage with a trained model",
        description="Segment the person in every camera, estimate the pose of every frame "
        "with MODEL, recover the root from the calibrated silhouettes, smooth, and write "
        "TAKE_DIR/capture.amc, capture_raw.amc, actor.asf, capture.bvh, quality.json and masks/.",
    )
    p.add_argument("model", metavar="MODEL")
    p.add_argument("--cameras", required=True, metavar="CALIB", help="calibration of the footage")
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--videos", nargs="+", metavar="CAM=FILE", help="one video per camera")
    source.add_argument("--frames", metavar="DIR", help="images DIR/<camera>/<frame>.png|jpg")
    source.add_argument("--masks", metavar="DIR", help="silhouettes DIR/<camera>/<frame>.png, white = person")
    background = p.add_mutually_exclusive_group()
    background.add_argument("--background", metavar="DIR", help="clean plates DIR/<camera>.png")
    background.add_argument(
        "--background-frames", type=positive_int, metavar="N", help="learn the background from the first N frames"
    )
    background.add_argument(
        "--background-take",
        action="store_true",
        help="learn the background from frames spread over the whole take (the performer must move)",
    )
    p.add_argument(
        "--segmentation",
        choices=("background", "person"),
        default="background",
        help="background: subtract a background (plates or learnt); person: a learned person "
        "segmenter, no plate needed (mediapipe; for real footage)",
    )
    p.add_argument(
        "--carve",
        action="store_true",
        help="cut every view's silhouette to what the cameras agree on (visual hull): drops a "
        "bystander seen by one camera, flags a view that disagrees",
    )
    p.add_argument("--out", required=True, metavar="TAKE_DIR", help="take folder to write (new or empty)")
    add_overwrite(p, "a take folder that 'capture' made before (never a folder of anything else)")
    p.add_argument(
        "--blend",
        metavar="SCENE.blend",
        help="also put the take as an Action on the actor in this .blend (created, or updated keeping "
        "everything in it)",
    )
    p.add_argument(
        "--smooth",
        type=non_negative_float,
        default=1.0,
        metavar="STRENGTH",
        help="temporal smoothing: 1 removes wiggles faster than 1/12 s; 0 turns it off",
    )
    p.add_argument(
        "--fps",
        type=positive_float,
        default=None,
        help="frame rate of the footage; default: the videos' own rate (image folders: 120)",
    )
    p.add_argument("--mode", choices=("fast", "exact"), default="fast", help="placement of new frames")
    p.add_argument(
        "--realtime",
        action="store_true",
        help="trade some accuracy for speed (not with --refine or --workers): segmentation at half "
        "the resolution (so are the masks written) without the GrabCut edge refinement, decoding "
        "and segmentation in threads beside the estimate, a looser root solve, and no judging of "
        "the take (no IoU, no overlays; quality.json says so)",
    )
    add_refine_arguments(p)
    p.add_argument("--first-frame", type=non_negative_int, default=0, help="frame number of a video's first frame")
    p.add_argument(
        "--offset",
        nargs="+",
        metavar="CAM=K",
        help="CAM's frame n+K is simultaneous with the other cameras' frame n (K may be negative)",
    )
    p.add_argument(
        "--reference",
        nargs="+",
        metavar="CAM=FILE",
        help="a video or image of CAM at the calibrated size in the same room (e.g. another take), "
        "to place footage or plates of another size by registration",
    )
    p.add_argument(
        "--force",
        action="store_true",
        # the limits of pipeline.cameras.compare, written out: importing it would load OpenCV for --help
        help="capture even if a camera centre moved more than 5 cm, its optical axis turned more than 1° or its "
        "focal length changed more than 2%% since the model was trained (a warning goes into quality.json); "
        "without it such a calibration is refused",
    )
    p.add_argument(
        "--trim", action="store_true", help="capture only the frames every camera has (videos of different lengths)"
    )
    p.set_defaults(func=_capture)


def _capture(args) -> int:
    # deferred: a verb loads its stage only when it runs, so `--help` and the other verbs start fast
    from ..capture import capture

    summary = capture(
        args.model,
        args.cameras,
        args.out,
        videos=args.videos,
        frames_dir=args.frames,
        masks_dir=args.masks,
        background=args.background,
        background_frames=args.background_frames,
        background_take=args.background_take,
        segmentation=args.segmentation,
        carve=args.carve,
        blend=args.blend,
        smooth=args.smooth,
        fps=args.fps,
        mode=args.mode,
        first_frame=args.first_frame,
        offsets=args.offset,
        references=args.reference,
        trim=args.trim,
        overwrite=args.overwrite,
        force=args.force,
        refine=args.refine,
        refine_starts=args.refine_starts,
        refine_passes=args.refine_passes,
        refine_search=args.refine_search,
        refine_impl=args.refine_impl,
        workers=args.workers,
        realtime=args.realtime,
    )
    print(json.dumps(summary, indent=2))
    return 0
