"""The active armature's take as BVH and FBX files (the workers of ``ops_export``).

BVH goes through the pipeline's own writer (``pipeline.motion.bvh``) from the armature's
stored ASF skeleton and its action read back as AMC channels, so a take exported from the
panel is the file ``capture`` writes: ASF joint names, the ASF rest pose, Y up, metres by
default, and it imports back in Blender's BVH importer onto the same joint positions.
Blender's own BVH exporter would write the Blender rest pose (bone rolls, Z up) instead.
FBX goes through Blender's bundled exporter, which knows the armature as Blender has it.

Both write a temporary file beside the target and rename it into place, so an exporter
that fails leaves the old file, if any, as it was.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

import addon_utils
import bpy

from . import acclaim_blender
from ._core import pipeline_module

errors = pipeline_module("core.errors")
outputs = pipeline_module("core.outputs")


def take_action(obj):
    """The action on ``obj``, an armature, or an error that says how to get one."""
    if obj is None or obj.type != "ARMATURE":
        raise errors.PipelineError(f"{getattr(obj, 'name', 'nothing')!r} is not an armature; select the actor's rig")
    action = obj.animation_data.action if obj.animation_data else None
    if action is None:
        raise errors.PipelineError(
            f"the armature {obj.name!r} has no take; capture one or load it with Apply Take first"
        )
    return action


def check_target(filepath, replace: bool, suffix: str) -> Path:
    """The file to write: ``suffix`` added if missing; an existing file only with ``replace``
    (the file browser, which warns about it, chose the name)."""
    path = Path(bpy.path.abspath(str(filepath)))
    if path.suffix.lower() != suffix:
        path = path.with_name(path.name + suffix)
    outputs.check_output_file(path, replace, "file name", "confirm it in the file browser")
    return path


@contextlib.contextmanager
def _temporary_beside(path: Path):
    """A temporary file name beside ``path`` (same suffix) that becomes ``path`` on success."""
    handle, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}", dir=path.parent)
    os.close(handle)
    tmp = Path(tmp)
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def scene_fps(scene) -> float:
    return scene.render.fps / scene.render.fps_base


def export_bvh(obj, filepath, scale: str = "metres", replace: bool = False, scene=None) -> Path:
    """Write the armature's take as BVH (see the module docstring); returns the path."""
    bvh = pipeline_module("motion.bvh")
    take_action(obj)
    path = check_target(filepath, replace, ".bvh")
    skeleton, motion = acclaim_blender.read_motion(obj)
    fps = scene_fps(scene or bpy.context.scene)
    bvh.write_bvh(skeleton, motion, path, fps=fps, scale=scale)  # atomic by itself
    return path


def _fbx_exporter():
    """Blender's FBX exporter, the bundled add-on enabled first if it is not."""
    if not addon_utils.check("io_scene_fbx")[1]:
        addon_utils.enable("io_scene_fbx", default_set=False, handle_error=None)
    try:
        bpy.ops.export_scene.fbx.get_rna_type()
    except KeyError:
        raise errors.PipelineError(
            "Blender's FBX exporter (the bundled add-on io_scene_fbx) is not available"
        ) from None
    return bpy.ops.export_scene.fbx


def skinned_meshes(obj) -> list:
    """The mesh objects an armature deforms (an Armature modifier pointing at it)."""
    return [
        o
        for o in bpy.data.objects
        if o.type == "MESH" and any(m.type == "ARMATURE" and m.object == obj for m in o.modifiers)
    ]


def export_fbx(obj, filepath, include_meshes: bool = True, replace: bool = False, context=None) -> Path:
    """Write the armature (and the meshes it deforms) with its take baked, by Blender's
    exporter; the selection and the scene's frame range are put back afterwards."""
    context = context or bpy.context
    action = take_action(obj)
    path = check_target(filepath, replace, ".fbx")
    exporter = _fbx_exporter()
    scene = context.scene
    chosen = [obj] + (skinned_meshes(obj) if include_meshes else [])
    view_layer = context.view_layer
    selected = list(view_layer.objects.selected)
    active = view_layer.objects.active
    frames = (scene.frame_start, scene.frame_end)
    first, last = (int(round(f)) for f in action.frame_range)
    try:
        for other in selected:
            other.select_set(False)
        for o in chosen:
            o.select_set(True)
        view_layer.objects.active = obj
        scene.frame_start, scene.frame_end = first, last
        with _temporary_beside(path) as tmp:
            result = exporter(
                filepath=str(tmp),
                check_existing=False,
                use_selection=True,
                object_types={"ARMATURE", "MESH"} if include_meshes else {"ARMATURE"},
                add_leaf_bones=False,
                bake_anim=True,
                bake_anim_use_all_actions=False,
                bake_anim_use_nla_strips=False,
                bake_anim_force_startend_keying=True,
                bake_anim_simplify_factor=0.0,
            )
            if "FINISHED" not in result:
                raise errors.PipelineError(f"{path}: Blender's FBX exporter did not finish ({', '.join(result)})")
    finally:
        scene.frame_start, scene.frame_end = frames
        for o in chosen:
            o.select_set(False)
        for other in selected:
            other.select_set(True)
        view_layer.objects.active = active
    return path
