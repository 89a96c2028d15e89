"""Blender jobs the pipeline runs in a child process (``python -m blender_addon.batch``).

Each job is a plain function of JSON-friendly arguments that opens or creates a .blend,
changes it, and saves it atomically (a temporary file, then rename), so an interrupted
job never leaves a half-written scene.
"""

import os
from pathlib import Path

import bpy

from . import acclaim_blender


def save_blend_atomic(path) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp.blend")
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp), check_existing=False, compress=True)
    os.replace(tmp, path)
    backup = tmp.with_name(tmp.name + "1")
    if backup.exists():
        backup.unlink()


def import_motion_to_blend(amc: str, blend: str, asf: str | None = None, fps: float = 120.0) -> dict:
    """A new scene holding the motion as an armature with its Action, saved as ``blend``."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    obj = acclaim_blender.import_acclaim(amc, asf_filepath=asf, fps=fps)
    scene = bpy.context.scene
    action = obj.animation_data.action if obj.animation_data else None
    save_blend_atomic(blend)
    return {
        "armature": obj.name,
        "action": action.name if action else None,
        "frame_start": scene.frame_start,
        "frame_end": scene.frame_end,
    }


def _find_actor_rig(skeleton_bones):
    from . import acclaim_blender

    for obj in bpy.data.objects:
        if obj.type != "ARMATURE" or not obj.data.get(acclaim_blender.ASF_TEXT_PROP):
            continue
        stored = acclaim_blender.stored_skeleton(obj)
        if stored is not None and set(stored.bones) >= set(skeleton_bones):
            return obj
    return None


def apply_take_to_blend(
    blend: str, take: str, cameras: str | None = None, actor: str | None = None, fps: float = 120.0
) -> dict:
    """Put a captured take into ``blend`` (created if missing, updated otherwise): the actor
    rig (from ``actor`` or built from the take's skeleton) and the calibrated cameras are
    added if the scene lacks them, and the take becomes a new Action on the rig."""
    from . import actor_blender, cameras_blender
    from ._core import pipeline_module
    from .ops_capture import apply_take

    acclaim = pipeline_module("motion.acclaim")
    blend_path = Path(blend)
    if blend_path.exists():
        bpy.ops.wm.open_mainfile(filepath=str(blend_path))
    else:
        bpy.ops.wm.read_factory_settings(use_empty=True)
    take_dir = Path(take)
    skeleton = acclaim.read_asf(take_dir / "actor.asf")
    rig = _find_actor_rig(skeleton.bones)
    added = []
    if rig is None and actor:
        loaded = pipeline_module("actor.build").load_actor(actor)
        rig, _ = actor_blender.build_actor_objects(loaded)
        added.append("actor")
    scene = bpy.context.scene
    if cameras and not cameras_blender.calibrated_cameras(scene):
        cameras_blender.load_into_scene(scene, cameras)
        added.append("cameras")
    for obj in bpy.context.view_layer.objects:
        obj.select_set(False)
    # no rig for the take: nothing active, so that apply_take builds one
    bpy.context.view_layer.objects.active = rig
    if rig is not None:
        rig.select_set(True)
    obj, action = apply_take(bpy.context, take_dir / "capture.amc", fps=fps)
    if rig is None:
        added.append("armature")
    save_blend_atomic(blend_path)
    return {"armature": obj.name, "action": action.name, "added": added}
