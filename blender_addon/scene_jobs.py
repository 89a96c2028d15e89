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
    return {"armature": obj.name, "action": action.name if action else None,
            "frame_start": scene.frame_start, "frame_end": scene.frame_end}
