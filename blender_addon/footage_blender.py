"""A take's footage and masks as background images of the calibrated cameras.

Looking through a calibrated camera then shows the person filmed behind the estimated
skeleton, frame by frame: the scene frame that holds the take's first frame shows the
footage of that frame. Footage from image folders becomes an image sequence, a video a
movie clip, and the masks the capture wrote (``TAKE_DIR/masks``) a second, fainter image
sequence over it. Both sit behind the scene (depth Back), so the armature stays in front.
Footage of another size that the capture placed by registration is drawn over the part of
the camera frame it covers (``take_footage.blender_background_placement``).
Images and clips made here carry the custom property ``mocap_take``, which is how showing
a take again replaces them rather than piling up backgrounds.
"""

from __future__ import annotations

from pathlib import Path

import bpy

from ._core import pipeline_module
from .cameras_blender import PROP, calibrated_cameras, stored_calibration

TAKE_PROP = "mocap_take"  # also the property Apply Take puts on the take's action


def _ours(background) -> bool:
    source = background.clip if background.source == "MOVIE_CLIP" else background.image
    return source is not None and source.get(TAKE_PROP) is not None


def _sequence_image(source, take_dir):
    image = bpy.data.images.load(str(source.path), check_existing=False)
    image.source = "SEQUENCE"
    image[TAKE_PROP] = str(take_dir)
    return image


def _add_sequence(camera_data, source, take_dir, first_scene_frame, take_first, alpha):
    background = camera_data.background_images.new()
    background.source = "IMAGE"
    background.image = _sequence_image(source, take_dir)
    user = background.image_user
    user.frame_start = first_scene_frame + (source.take_frame - take_first)
    # Blender shows the file numbered (scene frame − frame_start + 1 + frame_offset)
    user.frame_offset = source.file_first - 1
    user.frame_duration = max(source.count, 1)
    user.use_auto_refresh = True
    return _finish(background, alpha)


def _add_movie(camera_data, source, take_dir, first_scene_frame, take_first, alpha):
    clip = bpy.data.movieclips.load(str(source.path))
    clip[TAKE_PROP] = str(take_dir)
    # the clip's first frame plays at frame_start
    clip.frame_start = first_scene_frame + (source.take_frame - take_first)
    clip.frame_offset = 0
    background = camera_data.background_images.new()
    background.source = "MOVIE_CLIP"
    background.use_camera_clip = False
    background.clip = clip
    return _finish(background, alpha)


def _finish(background, alpha):
    background.alpha = alpha
    background.display_depth = "BACK"
    # footage and masks cover the calibrated image: Stretch fills the frame, whatever the
    # pixel aspect (placed footage gets Fit with its region in _place)
    background.frame_method = "STRETCH"
    background.show_background_image = True
    return background


def _place(background, region, calibration):
    """Footage covering only ``region`` of the calibrated image drawn just there."""
    take_footage = pipeline_module("capture.take_footage")
    scale, x, y = take_footage.blender_background_placement(region, calibration.K, calibration.size)
    background.frame_method = "FIT"
    background.scale = scale
    background.offset = (x, y)


def show_take_footage(
    scene, take_dir, first_scene_frame: int, masks: bool = True, footage_alpha: float = 0.8, mask_alpha: float = 0.35
) -> dict:
    """Give every calibrated camera of ``scene`` its footage (and masks) of the take in
    ``take_dir`` as background images, the take's first frame at ``first_scene_frame``.
    Returns {"cameras": names shown, "missing": calibrated cameras without footage,
    "notes": what the take's record says about sources left out or placed}."""
    take_dir = Path(take_dir)
    plan = pipeline_module("capture.take_footage").take_footage(take_dir)
    shown, missing = [], []
    for obj in calibrated_cameras(scene):
        name = str(obj[PROP]["name"])
        data = obj.data
        for background in [b for b in data.background_images if _ours(b)]:
            data.background_images.remove(background)
        footage = plan.footage.get(name)
        mask = plan.masks.get(name) if masks else None
        if footage is None and mask is None:
            missing.append(name)
            continue
        if footage is not None:
            add = _add_movie if footage.kind == "movie" else _add_sequence
            background = add(data, footage, take_dir, first_scene_frame, plan.first_frame, footage_alpha)
            if footage.region is not None:
                _place(background, footage.region, stored_calibration(obj))
        if mask is not None:
            _add_sequence(data, mask, take_dir, first_scene_frame, plan.first_frame, mask_alpha)
        data.show_background_images = True
        shown.append(name)
    return {"cameras": shown, "missing": missing, "notes": list(plan.notes)}


def take_dir_of(obj):
    """The take folder of the take on an armature (set by Apply Take), or None."""
    action = obj.animation_data.action if obj is not None and obj.animation_data else None
    return action.get(TAKE_PROP) if action is not None else None


def first_scene_frame_of(obj, scene) -> int:
    """The scene frame of the take's first frame: the first key of the armature's take,
    else the scene's start."""
    action = obj.animation_data.action if obj is not None and obj.animation_data else None
    if action is not None and action.get(TAKE_PROP) is not None:
        return int(round(action.frame_range[0]))
    return scene.frame_start
