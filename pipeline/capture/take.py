"""Capture end to end: footage → silhouettes → poses → root → smoothing → AMC, BVH, .blend.

The take is streamed in batches (bounded memory); masks are written for inspection as
they are made; everything else is written into a temporary folder that becomes TAKE_DIR
only when the take is complete, so an interrupted capture never leaves half a result.
"""

from __future__ import annotations

import contextlib
import json
import math
import time
from pathlib import Path

import cv2
import numpy as np

from ..actor import load_actor
from ..cameras import check_unmoved, load_calibration
from ..core import (
    VERB_CAPTURE,
    PipelineError,
    Progress,
    asf_to_world,
    check_blend_target,
    check_output_dir,
    one_blas_thread,
    one_opencv_thread,
    output_directory,
    run_blender_job,
)
from ..learn import TrainedModel, open_model, rotations_to_motion
from ..motion import forward_kinematics, write_amc, write_asf, write_bvh
from .apply_model import BodyPoints, fill_position_gaps, refiner_for_model
from .footage import open_image_folders, open_videos, parse_camera_files, parse_camera_offsets, read_background_plates
from .parallel_refinement import ParallelRefinement, check_workers
from .person_segmentation import PersonSegmenter
from .root_tracking import RootTracker, world_to_asf_root
from .segmentation import BackgroundSegmenter, silhouette_stream
from .silhouette_check import SilhouetteAgreement, judge_capture, overlay_view, pick_frames
from .take_footage import mask_path
from .temporal_smoothing import confidence_from_quality, smooth_rotations, smooth_translations

OVERLAY_FRAMES = 4  # frames of the take drawn with the posed model over every camera (TAKE_DIR/overlays)
SEGMENTATIONS = ("background", "person")
SEGMENT_SCALE_MIN = 0.25  # segment at no less than 1/4 of the calibrated size (see segmentation)
# the real-time root: each Gauss-Newton solve in all cameras at once, stopping at a step of
# 0.1 mm or 8 iterations
REALTIME_ROOT = dict(max_iterations=8, tolerance=1e-4, stacked=True)
# the real-time stream: frames estimated and placed 16 at a time (0.5 s at 30 frames/s),
# while the threads decode and segment up to 16 frames ahead (at the calibrated size, 16
# frames of 4 full-HD cameras are 400 MB of images)
REALTIME_BATCH, REALTIME_AHEAD = 16, 16
# the real-time segmentation works at half the resolution (a quarter of the pixels; the
# segmenter's sizes are fractions of the image height, so it behaves the same), not below
# 1/10 of the calibrated size; the estimator's crops are smaller still
REALTIME_SCALE, REALTIME_SCALE_MIN = 0.5, 0.1


def _model_cameras(model: TrainedModel, calibration):
    by_name = {c.name: c for c in calibration}
    missing = [n for n in model.camera_names if n not in by_name]
    if missing:
        raise PipelineError(
            f"the calibration has no camera {missing[0]!r}; the model was trained "
            f"on {', '.join(model.camera_names)} (calibration: {', '.join(by_name)})"
        )
    cams = [by_name[n] for n in model.camera_names]
    scales = []
    for cam, (w, h) in zip(cams, model.info["image_sizes"]):
        scales.append(w / cam.width)
        if abs(h / cam.height - w / cam.width) > 0.02:
            raise PipelineError(
                f"camera {cam.name!r}: the model's images ({w}x{h}) do not have the "
                f"calibration's aspect ratio ({cam.width}x{cam.height})"
            )
    return cams, float(np.median(scales))


def _resize_mask(mask, size):
    if mask is None:
        return None
    if mask.shape[1] == size[0] and mask.shape[0] == size[1]:
        return mask
    small = cv2.resize(mask, size, interpolation=cv2.INTER_AREA)
    return np.where(small >= 128, 255, 0).astype(np.uint8)


def _fill_rotations(rotations, valid):
    """Hold the nearest valid frame where a frame could not be estimated."""
    if valid.all():
        return rotations
    if not valid.any():
        raise PipelineError("no frame of the take had a usable silhouette in any camera")
    idx = np.arange(len(valid))
    good = idx[valid]
    nearest = good[np.clip(np.searchsorted(good, idx), 0, len(good) - 1)]
    prev = good[np.clip(np.searchsorted(good, idx) - 1, 0, len(good) - 1)]
    pick = np.where(np.abs(prev - idx) <= np.abs(nearest - idx), prev, nearest)
    out = rotations.copy()
    out[~valid] = rotations[pick[~valid]]
    return out


def capture(
    model_path,
    cameras_path,
    out,
    videos=None,
    frames_dir=None,
    masks_dir=None,
    background=None,
    background_frames=None,
    background_take: bool = False,
    segmentation: str = "background",
    carve: bool = False,
    blend=None,
    smooth: float = 1.0,
    fps: float | None = None,
    mode: str = "fast",
    batch: int = 128,
    first_frame: int = 0,
    refine: bool = False,
    refine_starts: int = 0,
    refine_passes: int = 3,
    refine_search: bool = True,
    refine_impl: str = "fast",
    workers: int | None = None,
    offsets=None,
    references=None,
    trim: bool = False,
    overwrite: bool = False,
    force: bool = False,
    realtime: bool = False,
) -> dict:
    """Run a whole capture; returns a summary dict. ``smooth`` is in seconds-free units:
    the smoother's cut-off period in frames is ``smooth × fps / 12`` (0 turns it off).

    ``segmentation``: "background" (subtraction against ``background`` plates, the first
    ``background_frames`` frames or, ``background_take``, frames spread over the take) or
    "person" (a learned person segmenter, no background needed); ``carve`` cuts the model's
    views to their visual hull (what one camera alone sees, a bystander, is dropped).

    ``fps`` None takes the videos' rate (image folders: the footage module's default);
    ``offsets`` ({camera: K} or ``--offset`` items), ``references`` ({camera: file} or
    ``--reference`` items) and ``trim`` are passed on to the footage (see
    :mod:`pipeline.capture.footage`).

    ``out`` follows :mod:`pipeline.core.outputs` (an earlier take there is replaced only
    with ``overwrite``) and ``blend`` must be a .blend to create or update; both are checked
    before anything is read. So is the calibration: a camera that moved since the model was
    trained (:func:`pipeline.cameras.check_unmoved`) is an error, or with ``force`` a
    warning in quality.json (``camera_check`` and ``notes``).

    ``workers``: processes refining the take's segments in parallel (None: the machine's
    cores); 1 refines them in this process. The take is the same either way (see
    :mod:`pipeline.capture.parallel_refinement`).

    ``realtime`` trades some accuracy for speed, for a take that is not refined: the
    footage is segmented at half the working resolution (:data:`REALTIME_SCALE`; the masks
    in TAKE_DIR/masks are that size), the background subtraction keeps its shadow test but
    skips the GrabCut edge refinement, the footage is decoded and segmented in threads of
    their own beside the estimate, the root is solved in all cameras at once and each
    solve stops at :data:`REALTIME_ROOT`, and the take is not judged (no IoU, no overlays;
    quality.json says so; the cameras the model does not use are not read).
    quality.json's ``timing`` gives the seconds of each part, in either mode."""
    started = time.perf_counter()
    check_output_dir(out, VERB_CAPTURE, overwrite)
    if realtime and refine:
        raise PipelineError("--realtime captures without refinement: leave out --refine (or --realtime)")
    if realtime and workers is not None:
        raise PipelineError("--workers sets the refinement's processes, and --realtime does not refine: leave it out")
    workers = check_workers(workers)
    if blend:
        check_blend_target(blend)
    sources = [s is not None for s in (videos, frames_dir, masks_dir)]
    if sum(sources) != 1:
        raise PipelineError("give exactly one of --videos, --frames or --masks")
    if smooth < 0 or not math.isfinite(smooth):
        raise PipelineError(f"--smooth must be 0 or more, got {smooth}")
    if fps is not None and not fps > 0:
        raise PipelineError(f"--fps must be positive, got {fps}")
    if refine and refine_passes < 1:
        raise PipelineError(f"--refine-passes must be 1 or more, got {refine_passes}")
    if segmentation not in SEGMENTATIONS:
        raise PipelineError(f"--segmentation must be one of {', '.join(SEGMENTATIONS)}, not {segmentation!r}")
    model = open_model(model_path)
    calibration = load_calibration(cameras_path)
    cams, model_scale = _model_cameras(model, calibration)
    camera_check = check_unmoved(model.recorded_cameras, cams, force=force)
    work_scale = min(1.0, max(model_scale, SEGMENT_SCALE_MIN))
    if realtime:
        work_scale = max(work_scale * REALTIME_SCALE, REALTIME_SCALE_MIN)
    if videos is not None and not isinstance(videos, dict):
        videos = parse_camera_files(videos)
    if offsets is not None and not isinstance(offsets, dict):
        offsets = parse_camera_offsets(offsets)
    if references is not None and not isinstance(references, dict):
        references = parse_camera_files(references, "--reference")
    judges = _judging_cameras(calibration, model.camera_names, videos, frames_dir or masks_dir)
    notes, judge_plates, judge_plate_record = [], {}, {}
    if realtime and judges:
        notes.append(
            f"camera(s) {', '.join(c.name for c in judges)} not read: the model does not use them and "
            "--realtime does not judge"
        )
        judges = []
    if background is not None and judges:
        judges, judge_plates, notes = _with_plates(judges, background, work_scale, references, judge_plate_record)
    options = dict(scale=work_scale, fps=fps, offsets=offsets, references=references, trim=trim)
    if videos is not None:
        footage = open_videos(cams + judges, videos, first_frame=first_frame, **options)
    elif frames_dir is not None:
        footage = open_image_folders(cams + judges, frames_dir, "images", **options)
    else:
        footage = open_image_folders(cams + judges, masks_dir, "masks", **options)
    fps = footage.fps
    footage_record = footage.describe()
    is_colour = not footage.is_mask
    plates = None
    segmenter = None
    if is_colour and segmentation == "person":
        if background is not None or background_frames or background_take:
            raise PipelineError("--segmentation person needs no background: leave out --background and its kin")
        segmenter = PersonSegmenter()
    elif is_colour:
        if realtime:
            segmenter = BackgroundSegmenter(refine=None)
        if background is not None:
            footage_record["background_plates"] = {}
            plates = read_background_plates(
                cams, background, scale=work_scale, references=references, record=footage_record["background_plates"]
            )
            plates.update(judge_plates)
            footage_record["background_plates"].update(judge_plate_record)
        elif not background_frames and not background_take:
            raise PipelineError(
                "colour footage needs a background: --background DIR with <camera>.png clean plates, "
                "--background-frames N, --background-take, or --segmentation person (a learned segmenter)"
            )
    model_sizes = [tuple(s) for s in model.info["image_sizes"]]
    names = model.camera_names
    estimator = model.estimator
    tracker = RootTracker(**REALTIME_ROOT) if realtime else RootTracker()
    if realtime:
        batch = min(batch, REALTIME_BATCH)
    body = BodyPoints(model, skin_kept=realtime)
    refiner = None
    if refine:
        refiner = refiner_for_model(model, search=refine_search, impl=refine_impl)
    # what each camera really sees: footage placed into its calibrated frame has a strip
    # without pixels, which is unknown, not background; root tracking, refinement and
    # judging work on the window of real pixels, as a camera of that size would
    regions = {n: footage.valid_region(n) for n in footage.names}
    seen = {c.name: c.cropped(regions[c.name]) if regions[c.name] != (0, 0, *c.size) else c for c in footage.cameras}
    total = footage.frame_numbers()
    progress = Progress(len(total) if total else 0, label="capture", unit="frames")
    out = Path(out)
    results = {"frames": [], "rotations": [], "world": [], "quality": [], "views": []}
    timing = {"loading_s": time.perf_counter() - started}
    with output_directory(out, VERB_CAPTURE, overwrite) as tmp, contextlib.ExitStack() as stack:
        if realtime:
            # the stream's threads fill the cores: BLAS's and OpenCV's own threads would
            # only spin against them (a small matrix product then takes 50 times as long)
            stack.enter_context(one_blas_thread())
            stack.enter_context(one_opencv_thread())
        parallel = None
        if refiner is not None:
            # with workers, the refinement runs beside the streaming and estimating; it
            # advances the progress
            parallel = stack.enter_context(
                ParallelRefinement(
                    refiner,
                    model,
                    [seen[n] for n in names],
                    refine_passes,
                    workers,
                    len(total or ()),
                    batch,
                    progress=progress,
                )
            )
        mask_dir = tmp / "masks"
        for name in footage.names:
            (mask_dir / name).mkdir(parents=True)
        stream = silhouette_stream(
            footage,
            plates=plates,
            background_frames=None if plates is not None else background_frames,
            segmenter=segmenter,
            whole_take=background_take and plates is None,
            multi_view=carve,
            hull_cameras=names,
            ahead=REALTIME_AHEAD if realtime else 0,
        )

        def flush(frames, masks_work):
            small = [[_resize_mask(m[c], model_sizes[c]) for m in masks_work] for c in range(len(names))]
            present = np.array([[s is not None and s.any() for s in small[c]] for c in range(len(names))]).T
            views = [
                np.stack([s if s is not None else np.zeros(model_sizes[c][::-1], np.uint8) for s in small[c]])
                for c in range(len(names))
            ]
            rotations, quality = estimator.predict_with_quality(views, mode=mode)
            points = body(rotations)
            world = []
            # a view the multi-view check failed holds the hull's projection: good enough for
            # the estimator's crop, too fat to fit a pose or place the root against
            windows = [
                [
                    None if footage.quality.has(f, n, "segmentation_failed") else _window(m, regions[n])
                    for m, n in zip(row, names)
                ]
                for f, row in zip(frames, masks_work)
            ]
            for i, frame in enumerate(frames):
                pos = tracker.locate(
                    [seen[n] for n in names], dict(zip(names, windows[i])), points[i], frame, footage.quality
                )[0]
                world.append(np.full(3, np.nan) if pos is None else np.asarray(pos))
            starts = estimator.candidates(views, refine_starts) if refiner is not None and refine_starts > 0 else None
            if parallel is not None:
                parallel.add(rotations, np.array(world), windows, starts)
            results["world"].extend(list(world))
            results["frames"].extend(frames)
            results["rotations"].append(rotations)
            results["views"].append(present)
            results["quality"].append({k: np.asarray(v) for k, v in quality.items()})
            if parallel is None:
                progress.update(len(frames))

        loop_started = time.perf_counter()
        frames, masks_work = [], []
        for frame, masks in stream:
            masks = {n: _outside_cleared(m, regions[n]) for n, m in masks.items()}
            row = [masks.get(n) for n in names]
            for n, m in masks.items():
                if m is not None:
                    cv2.imwrite(str(mask_path(mask_dir, n, frame)), m)
            frames.append(int(frame))
            masks_work.append(row)
            if len(frames) >= batch:
                flush(frames, masks_work)
                frames, masks_work = [], []
        if frames:
            flush(frames, masks_work)
        if parallel is not None:
            refined, refined_world = parallel.finish()
            results["rotations"], results["world"] = [refined], list(refined_world)
            seams = parallel.seams
            parallel.close()
        progress.close()
        timing["frames_s"] = time.perf_counter() - loop_started
        if not results["frames"]:
            raise PipelineError("the footage has no frames")
        frame_ids = np.array(results["frames"], dtype=int)
        rotations = np.concatenate(results["rotations"])
        present = np.concatenate(results["views"])
        qual = {k: np.concatenate([q[k] for q in results["quality"]]) for k in results["quality"][0]}
        valid = present.any(axis=1)
        rotations = _fill_rotations(rotations, valid)
        world = np.array(results["world"]).reshape(-1, 3)
        lost = ~np.all(np.isfinite(world), axis=1)
        world = fill_position_gaps(world)
        raw_root = world_to_asf_root(world, model.skeleton.scale)
        raw = rotations_to_motion(model, rotations, raw_root, frame_ids)
        strength = smooth * fps / 12.0
        weights = confidence_from_quality(footage.quality, frame_ids, names)
        weights = np.where(valid, np.maximum(weights, 1e-3), 0.0)
        off = qual.get("off_manifold", np.zeros(len(frame_ids), bool))
        weights = np.where(off, weights * 0.25, weights)
        if strength > 0 and len(frame_ids) > 2:
            smoothed_rot = smooth_rotations(np.where(valid[:, None, None, None], rotations, np.nan), strength, weights)
            smoothed_world = smooth_translations(np.where(lost[:, None], np.nan, world), strength, weights)
            smoothed_world = fill_position_gaps(smoothed_world)
            final = rotations_to_motion(
                model,
                _fill_rotations(smoothed_rot, np.all(np.isfinite(smoothed_rot), axis=(1, 2, 3))),
                world_to_asf_root(smoothed_world, model.skeleton.scale),
                frame_ids,
            )
        else:
            final = raw
        write_asf(model.skeleton, tmp / "actor.asf")
        write_amc(raw, model.skeleton, tmp / "capture_raw.amc")
        write_amc(final, model.skeleton, tmp / "capture.amc")
        write_bvh(model.skeleton, final, tmp / "capture.bvh", fps=fps)
        timing["smoothing_and_writing_s"] = time.perf_counter() - loop_started - timing["frames_s"]
        record = footage.quality  # the overlays read the footage again, which starts a new record
        judged = time.perf_counter()
        if realtime:
            agreement, rendered = None, {}
            notes.append("not judged (--realtime): no IoU of the posed actor against the masks, no overlays")
        else:
            shown = pick_frames(frame_ids, OVERLAY_FRAMES)
            agreement, rendered = _judge(model, final, [seen[n] for n in footage.names], mask_dir, shown, regions)
        if rendered:
            _write_overlays(
                tmp / "overlays", footage, final, model.skeleton, rendered, agreement, judges, seen, regions
            )
        timing["judging_s"] = time.perf_counter() - judged
        report = _quality_report(
            frame_ids, names, present, qual, lost, weights, record, agreement, [c.name for c in judges]
        )
        # reading the footage starts a new record each time: notes made before go in here
        report["notes"] = [*camera_check["notes"], *notes, *report["notes"]]
        report["realtime"] = bool(realtime)
        report["timing"] = {k: round(v, 4) for k, v in timing.items()}
        report["footage"] = footage_record
        report["camera_check"] = camera_check
        if parallel is not None:
            # where the refinement's segments met on different tracks, and which was kept
            report["refinement_seams"] = seams
        (tmp / "quality.json").write_text(json.dumps(report, indent=1) + "\n")
    if blend:
        run_blender_job(
            "scene_jobs:apply_take_to_blend",
            blend=str(blend),
            take=str(out),
            cameras=str(cameras_path),
            actor=str(model.actor_dir) if model.actor_dir else None,
            fps=fps,
        )
    return report["summary"]


def _judging_cameras(calibration, used, videos, folder) -> list:
    """Calibrated cameras with footage that the model does not use, in calibration order:
    they are segmented from their own footage and judge the capture."""
    if videos is not None:
        return [c for c in calibration if c.name not in used and c.name in videos]
    return [c for c in calibration if c.name not in used and (Path(folder) / c.name).is_dir()]


def _with_plates(judges, folder, scale, references, record) -> tuple[list, dict, list[str]]:
    """The judging cameras that have a clean plate in ``folder``, their plates (at ``scale``;
    the decisions go into ``record``), and a note for each that has none (it is then left
    out: a model camera's plate is required, a judge's is not)."""
    kept, plates, notes = [], {}, []
    for cam in judges:
        try:
            plates.update(read_background_plates([cam], folder, scale=scale, references=references, record=record))
        except PipelineError as error:
            notes.append(f"camera {cam.name!r} is not judged: {error}")
            continue
        kept.append(cam)
    return kept, plates, notes


def _window(mask, region):
    """The part of a working-scale mask inside ``region`` (x0, y0, x1, y1); None stays None."""
    if mask is None:
        return None
    x0, y0, x1, y1 = region
    return mask[y0:y1, x0:x1]


def _outside_cleared(mask, region):
    """The mask with everything outside ``region`` (footage without pixels there) set to 0."""
    if mask is None or tuple(region) == (0, 0, mask.shape[1], mask.shape[0]):
        return mask
    x0, y0, x1, y1 = region
    out = np.zeros_like(mask)
    out[y0:y1, x0:x1] = mask[y0:y1, x0:x1]
    return out


def _judge(model, motion, cameras, mask_dir, shown, regions) -> tuple[SilhouetteAgreement | None, dict]:
    """The captured motion's silhouettes against the segmented masks in every camera with
    footage (``cameras``: each seeing the window ``regions[name]`` of its working image),
    and the rendered masks of the ``shown`` frames ({frame: {camera: mask}}); (None, {})
    when the model keeps no actor to pose."""
    if model.actor_dir is None:
        return None, {}
    actor = load_actor(model.actor_dir)
    kept = {}

    def observed(frame, name):
        path = mask_path(mask_dir, name, frame)
        return _window(cv2.imread(str(path), cv2.IMREAD_GRAYSCALE), regions[name]) if path.is_file() else None

    with Progress(motion.n_frames, label="judge", unit="frames") as progress:

        def keep(frame, rendered):
            if frame in shown:
                kept[frame] = rendered
            progress.update(1)

        agreement = judge_capture(actor, model.skeleton, motion, cameras, observed, on_frame=keep)
    return agreement, kept


def _write_overlays(folder, footage, motion, skeleton, rendered, agreement, judges, seen, regions) -> None:
    """``folder/<frame>.jpg`` for each frame in ``rendered``: every camera's footage (the
    window of real pixels, seen by ``seen[name]``) side by side with the posed model's
    outline and skeleton, and its IoU (the cameras the model does not use marked so)."""
    folder.mkdir()
    pose = forward_kinematics(skeleton, motion)
    row_of = {int(f): i for i, f in enumerate(motion.frame_ids)}
    unused = {c.name for c in judges}
    last = max(rendered)
    for frame, images in footage.frames():
        if frame > last:
            break
        if frame not in rendered:
            continue
        row = row_of[frame]
        starts, ends = asf_to_world(pose.starts[row]), asf_to_world(pose.ends[row])
        views = []
        for name in footage.names:
            cam = seen[name]
            image = _window(images.get(name), regions[name])
            if image is None:
                image = np.zeros((cam.height, cam.width, 3), np.uint8)
            iou = agreement.frame(frame, cam.name)
            label = f"{cam.name} IoU {iou:.2f}" if iou is not None else f"{cam.name} no silhouette"
            label += " unused" if cam.name in unused else ""
            views.append(overlay_view(image, cam, rendered[frame][cam.name], starts, ends, label))
        height = max(v.shape[0] for v in views)
        views = [np.pad(v, ((0, height - v.shape[0]), (0, 4), (0, 0))) for v in views]
        cv2.imwrite(str(folder / f"{frame:06d}.jpg"), np.concatenate(views, axis=1), [cv2.IMWRITE_JPEG_QUALITY, 88])


def _quality_report(frame_ids, names, present, qual, lost, weights, record, agreement=None, judges=()) -> dict:
    frames = []
    for i, frame in enumerate(frame_ids):
        cams = {}
        for c, name in enumerate(names):
            cams[name] = {"silhouette": bool(present[i, c]), "flags": record.camera_flags(int(frame), name)}
        for name in judges:
            cams[name] = {"used": False, "flags": record.camera_flags(int(frame), name)}
        if agreement is not None:
            for name in cams:
                cams[name]["iou"] = agreement.frame(int(frame), name)
        flags = []
        if not present[i].any():
            flags.append("no_silhouette_interpolated")
        if bool(qual["off_manifold"][i]):
            flags.append("off_manifold")
        if lost[i]:
            flags.append("root_interpolated")
        frames.append(
            {
                "frame": int(frame),
                "cameras": cams,
                "distance_ratio": float(qual["distance_ratio"][i]),
                "residual_ratio": float(qual["residual_ratio"][i]),
                "confidence": float(weights[i]),
                "flags": flags,
            }
        )
    summary = {
        "frames": int(len(frame_ids)),
        "frames_without_silhouette": int((~present.any(axis=1)).sum()),
        "views_missing": int((~present).sum()),
        "off_manifold_frames": int(np.sum(qual["off_manifold"])),
        "root_interpolated_frames": int(lost.sum()),
        "median_distance_ratio": float(np.median(qual["distance_ratio"])),
        "iou": agreement.summary() if agreement is not None else None,
        "unused_cameras": list(judges),
    }
    return {"summary": summary, "notes": list(getattr(record, "notes", [])), "frames": frames}
