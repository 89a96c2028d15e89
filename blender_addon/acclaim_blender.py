"""Acclaim skeletons and motions as Blender armatures and actions (the bpy side).

The maths lives in ``pipeline.motion.armature_pose``; these functions only create bones, read
their rest matrices back, and move arrays in and out of fcurves. They are the building
blocks for anything that puts an Acclaim skeleton into Blender (the importer, actor
building, applying captured takes) and for reading a keyed armature back as AMC.

What an armature built here carries, so that it can be exported again:
- ``armature.data["acclaim_asf"]``: the skeleton as ASF text (``acclaim.format_asf``),
- ``armature.data["acclaim_global_scale"]``: the multiplier on top of the ASF units,
- a bone per ASF bone (same name) plus ``root``, none connected, rest pose = ASF rest pose,
- pose bones in QUATERNION mode; the root's pose location is the AMC root translation,
  a bone's pose location its tx/ty/tz channels (if any), and an ``l`` channel is kept in the
  pose-bone property ``acclaim_length`` (exported, but Blender does not stretch the bone).
"""

from __future__ import annotations

import dataclasses
import math
import tempfile
from pathlib import Path

import bpy
import numpy as np
from bpy_extras import anim_utils

from ._core import pipeline_module

acclaim = pipeline_module("motion.acclaim")
ap = pipeline_module("motion.armature_pose")
errors = pipeline_module("core.errors")
kinematics = pipeline_module("motion.kinematics")
rotations = pipeline_module("core.rotations")

ASF_TEXT_PROP = "acclaim_asf"
ASF_NAME_PROP = "acclaim_asf_name"
SCALE_PROP = "acclaim_global_scale"
LENGTH_PROP = "acclaim_length"
FIRST_FRAME_PROP = "acclaim_first_frame_id"
LIMIT_CONSTRAINT_NAME = "Acclaim limits"
_LINEAR = bpy.types.Keyframe.bl_rna.properties["interpolation"].enum_items["LINEAR"].value


# --------------------------------------------------------------------------- armature


def _object_mode(context):
    if context.mode != "OBJECT" and context.view_layer.objects.active is not None:
        bpy.ops.object.mode_set(mode="OBJECT")


def build_armature(skeleton, name: str | None = None, global_scale: float = 1.0, collection=None, context=None):
    """A new armature object in the ASF rest pose (Z-up, metres × ``global_scale``).

    The object is linked to ``collection`` (default: the context's), made active and
    selected, and left in Object mode.
    """
    context = context or bpy.context
    if not global_scale > 0:
        raise errors.PipelineError(f"global scale must be positive, not {global_scale}")
    rest = ap.rest_armature(skeleton, global_scale)
    name = name or skeleton.name
    collection = collection or context.collection or context.scene.collection
    _object_mode(context)
    data = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, data)
    collection.objects.link(obj)
    view_layer = context.view_layer
    for other in view_layer.objects.selected:
        other.select_set(False)
    view_layer.objects.active = obj
    obj.select_set(True)
    bpy.ops.object.mode_set(mode="EDIT")
    try:
        for j, bone_name in enumerate(rest.names):
            edit_bone = data.edit_bones.new(bone_name)
            if edit_bone.name != bone_name:
                raise errors.PipelineError(f"bone name {bone_name!r} cannot be used in Blender (longer than 63 bytes?)")
            edit_bone.head = rest.heads[j]
            edit_bone.tail = rest.tails[j]
            edit_bone.align_roll(rest.matrices[j][:, 2])
            edit_bone.use_connect = False
            # The root stub is a handle for moving the whole body, not a body part.
            edit_bone.use_deform = bone_name != "root"
            if rest.parents[j] is not None:
                edit_bone.parent = data.edit_bones[rest.parents[j]]
    finally:
        bpy.ops.object.mode_set(mode="OBJECT")
    data[ASF_TEXT_PROP] = acclaim.format_asf(skeleton)
    data[SCALE_PROP] = float(global_scale)
    if skeleton.source:
        data[ASF_NAME_PROP] = Path(skeleton.source).name
    for bone_name in rest.names:
        pose_bone = obj.pose.bones[bone_name]
        pose_bone.rotation_mode = "QUATERNION"
        if bone_name != "root" and "l" in skeleton.bones[bone_name].dofs:
            pose_bone[LENGTH_PROP] = 0.0
    return obj


def stored_skeleton(obj):
    """The Acclaim skeleton an armature was built from (see the module docstring)."""
    if obj is None or obj.type != "ARMATURE":
        raise errors.PipelineError(f"{getattr(obj, 'name', 'nothing')!r} is not an armature")
    text = obj.data.get(ASF_TEXT_PROP)
    if not text:
        raise errors.PipelineError(
            f"the armature {obj.name!r} was not built from an ASF skeleton by this add-on; build the "
            "actor with Build Actor or import the ASF first (File > Import > Acclaim (.asf/.amc))"
        )
    name = obj.data.get(ASF_NAME_PROP) or f"{obj.name}.asf"
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / Path(name).name
        path.write_text(text)
        skeleton = acclaim.read_asf(path)
    skeleton.source = name
    return skeleton


def rest_from_armature(obj, skeleton):
    """``armature_pose.RestArmature`` with the rest matrices Blender actually stored."""
    global_scale = float(obj.data.get(SCALE_PROP, 1.0))
    rest = ap.rest_armature(skeleton, global_scale)
    heads = rest.heads.copy()
    matrices = rest.matrices.copy()
    for j, name in enumerate(rest.names):
        bone = obj.data.bones.get(name)
        if bone is None:
            raise errors.PipelineError(f"armature {obj.name!r} has no bone {name!r} of its Acclaim skeleton")
        heads[j] = bone.head_local
        matrices[j] = np.array(bone.matrix_local)[:3, :3]
    matrices = rotations.project_to_rotation(matrices)
    return dataclasses.replace(rest, heads=heads, matrices=matrices)


def add_limit_constraints(obj, skeleton) -> dict[str, float]:
    """Limit Rotation constraints from the ASF dofs and limits (``armature_pose.
    limit_rotation_settings``); returns each constrained bone's axis misalignment in
    degrees (0 = exact). Bones with three free, unlimited dofs and the root get none."""
    rest = rest_from_armature(obj, skeleton)
    misalignment = {}
    for j, name in enumerate(rest.names):
        if name == "root":
            continue
        settings = ap.limit_rotation_settings(skeleton, name, rest.matrices[j])
        if not any(settings.use_limit):
            continue
        pose_bone = obj.pose.bones[name]
        old = pose_bone.constraints.get(LIMIT_CONSTRAINT_NAME)
        if old is not None:
            pose_bone.constraints.remove(old)
        constraint = pose_bone.constraints.new("LIMIT_ROTATION")
        constraint.name = LIMIT_CONSTRAINT_NAME
        for key, value in settings.as_constraint_properties().items():
            setattr(constraint, key, value)
        misalignment[name] = math.degrees(settings.misalignment)
    return misalignment


# --------------------------------------------------------------------------- motion


def set_scene_fps(scene, fps: float) -> None:
    if not fps > 0:
        raise errors.PipelineError(f"frame rate must be positive, not {fps}")
    whole = max(1, round(fps))
    scene.render.fps = whole
    scene.render.fps_base = whole / fps


def _bone_path(name: str) -> str:
    return f'pose.bones["{bpy.utils.escape_identifier(name)}"]'


def _write_curves(action, obj, data_path, frames, values, group):
    """One LINEAR fcurve per column of ``values`` (F, k), written in bulk."""
    values = np.asarray(values, dtype=float).reshape(len(frames), -1)
    co = np.empty((len(frames), 2), dtype=np.float32)
    co[:, 0] = frames
    interpolation = np.full(len(frames), _LINEAR, dtype=np.int32)
    for index in range(values.shape[1]):
        fcurve = action.fcurve_ensure_for_datablock(obj, data_path, index=index, group_name=group)
        points = fcurve.keyframe_points
        points.clear()
        points.add(len(frames))
        co[:, 1] = values[:, index]
        points.foreach_set("co", co.ravel())
        points.foreach_set("interpolation", interpolation)
        fcurve.update()


def apply_motion(
    obj, skeleton, motion, fps: float | None = 120.0, frame_start: int = 1, action_name: str | None = None, scene=None
):
    """Key ``motion`` on an armature built for ``skeleton``: a new Action with one key per
    AMC frame from ``frame_start``, assigned to ``obj``. Sets the scene's frame range, and
    its rate unless ``fps`` is None. Returns the action."""
    scene = scene or bpy.context.scene
    rest = rest_from_armature(obj, skeleton)
    names, local = kinematics.local_rotations(skeleton, motion)
    quaternions, root_location = ap.pose_from_local(rest, local, kinematics.root_translation(skeleton, motion))
    n = motion.n_frames
    frames = int(frame_start) + np.arange(n)
    action = bpy.data.actions.new(action_name or obj.name)
    animation = obj.animation_data or obj.animation_data_create()
    animation.action = action
    for j, name in enumerate(names):
        path = _bone_path(name)
        obj.pose.bones[name].rotation_mode = "QUATERNION"
        _write_curves(action, obj, path + ".rotation_quaternion", frames, quaternions[:, j], name)
        if j == 0:
            _write_curves(action, obj, path + ".location", frames, root_location, name)
            continue
        offset = ap.bone_offsets(skeleton, motion, name)
        if offset is not None:
            location = ap.location_from_offset(rest, j, local[:, j], offset)
            _write_curves(action, obj, path + ".location", frames, location, name)
        dofs = skeleton.bones[name].dofs
        if "l" in dofs:
            obj.pose.bones[name][LENGTH_PROP] = 0.0
            values = motion.channels[name][:, dofs.index("l")]
            _write_curves(action, obj, f'{path}["{LENGTH_PROP}"]', frames, values, name)
    action[FIRST_FRAME_PROP] = int(motion.frame_ids[0]) if n else 1
    if fps is not None:
        set_scene_fps(scene, fps)
    scene.frame_start = int(frame_start)
    scene.frame_end = int(frame_start) + max(n - 1, 0)
    return action


def _action_fcurves(obj) -> dict:
    animation = obj.animation_data
    if animation is None or animation.action is None:
        return {}
    bag = anim_utils.action_get_channelbag_for_slot(animation.action, animation.action_slot)
    if bag is None:
        return {}
    return {(fc.data_path, fc.array_index): fc for fc in bag.fcurves}


def _sample(fcurve, frames) -> np.ndarray:
    """fcurve values at integer ``frames``: straight from the keys when there is one key per
    frame (what apply_motion writes), else by evaluating the curve."""
    points = fcurve.keyframe_points
    if len(points) == len(frames):
        co = np.empty(2 * len(points), dtype=np.float32)
        points.foreach_get("co", co)
        co = co.reshape(-1, 2)
        if np.allclose(co[:, 0], frames, atol=1e-4):
            return co[:, 1].astype(float)
    return np.array([fcurve.evaluate(float(f)) for f in frames])


def read_motion(obj, frame_range: tuple[int, int] | None = None):
    """The armature's keyed motion as (skeleton, Motion) for its stored skeleton.

    Reads the active action's fcurves (not the evaluated pose: constraints and drivers are
    not baked) at every integer frame of ``frame_range`` (default: the keyed range), in
    any rotation mode. Pose locations count only on the root and on bones with tx/ty/tz
    dofs; pose scale and the object's own transform are not part of the motion (it is
    read in armature space, as it was written).
    """
    skeleton = stored_skeleton(obj)
    rest = rest_from_armature(obj, skeleton)
    curves = _action_fcurves(obj)
    if frame_range is None:
        if curves:
            ranges = np.array([fc.range() for fc in curves.values()])
            frame_range = (int(round(ranges[:, 0].min())), int(round(ranges[:, 1].max())))
        else:
            current = bpy.context.scene.frame_current
            frame_range = (current, current)
    frames = np.arange(frame_range[0], frame_range[1] + 1)
    n = len(frames)

    def channel(path, count, current):
        out = np.empty((n, count))
        for index in range(count):
            fcurve = curves.get((path, index))
            out[:, index] = _sample(fcurve, frames) if fcurve else current[index]
        return out

    basis = np.empty((n, len(rest.names), 3, 3))
    locations = {}
    for j, name in enumerate(rest.names):
        pose_bone = obj.pose.bones[name]
        path = _bone_path(name)
        mode = pose_bone.rotation_mode
        if mode == "QUATERNION":
            quaternion = channel(path + ".rotation_quaternion", 4, pose_bone.rotation_quaternion)
        elif mode == "AXIS_ANGLE":
            axis_angle = channel(path + ".rotation_axis_angle", 4, pose_bone.rotation_axis_angle)
            axis = axis_angle[:, 1:]
            norm = np.linalg.norm(axis, axis=1, keepdims=True)
            axis = np.divide(axis, norm, out=np.tile([0.0, 1.0, 0.0], (n, 1)), where=norm > 1e-12)
            half = axis_angle[:, :1] / 2
            quaternion = np.hstack([np.cos(half), np.sin(half) * axis])
        else:
            euler = channel(path + ".rotation_euler", 3, pose_bone.rotation_euler)
            # Blender keeps Euler angles by axis (x, y, z); the mode only says the order.
            by_order = euler[:, ["XYZ".index(axis) for axis in mode]]
            basis[:, j] = rotations.euler_to_matrix(by_order, mode)
            quaternion = None
        if quaternion is not None:
            basis[:, j] = rotations.quaternion_to_matrix(quaternion)
        locations[name] = channel(path + ".location", 3, pose_bone.location)
    local, root_position = ap.local_from_pose(rest, basis, locations["root"])

    extra = {}
    for j, name in enumerate(rest.names[1:], start=1):
        dofs = skeleton.bones[name].dofs
        if not any(d in acclaim.TRANSLATION_DOFS or d == "l" for d in dofs):
            continue
        values = np.zeros((n, len(dofs)))
        offset = ap.offset_from_location(rest, j, local[:, j], locations[name])
        for i, d in enumerate(dofs):
            if d in acclaim.TRANSLATION_DOFS:
                values[:, i] = offset[:, acclaim.TRANSLATION_DOFS.index(d)]
            elif d == "l":
                pose_bone = obj.pose.bones[name]
                values[:, i] = channel(f'{_bone_path(name)}["{LENGTH_PROP}"]', 1, [pose_bone.get(LENGTH_PROP, 0.0)])[
                    :, 0
                ]
        extra[name] = values

    action = obj.animation_data.action if obj.animation_data else None
    first_id = int(action.get(FIRST_FRAME_PROP, 1)) if action is not None else 1
    frame_ids = first_id + (frames - frames[0])
    motion = kinematics.motion_from_local_rotations(skeleton, rest.names, local, root_position, frame_ids, extra)
    for values in motion.channels.values():
        # float32 keys leave ~1e-15 crumbs where the source had exact zeros.
        values[np.abs(values) < 1e-10] = 0.0
    return skeleton, motion


# --------------------------------------------------------------------------- files


def import_acclaim(
    filepath,
    asf_filepath=None,
    global_scale: float = 1.0,
    fps: float = 120.0,
    frame_start: int = 1,
    use_limits: bool = False,
    context=None,
):
    """Import an .amc (with its .asf, found beside it unless given) or an .asf alone.

    Both files are parsed before anything is created, so a bad file leaves the scene as it
    was. Returns the new armature object.
    """
    context = context or bpy.context
    path = Path(filepath)
    if not path.is_file():
        raise errors.FileFormatError(path, "no such file")
    if path.suffix.lower() == ".asf":
        skeleton, motion = acclaim.read_asf(path), None
    else:
        skeleton, motion = acclaim.load_motion(path, Path(asf_filepath) if asf_filepath else None)
    obj = build_armature(skeleton, name=path.stem, global_scale=global_scale, context=context)
    if motion is not None:
        apply_motion(
            obj, skeleton, motion, fps=fps, frame_start=frame_start, action_name=path.stem, scene=context.scene
        )
    elif fps:
        set_scene_fps(context.scene, fps)
    if use_limits:
        add_limit_constraints(obj, skeleton)
    return obj


def export_acclaim(obj, filepath, degrees: bool = True) -> tuple[Path, Path]:
    """Write the armature's action as an AMC and its stored skeleton as the ASF beside it
    (same stem). Returns (amc_path, asf_path)."""
    amc_path = Path(filepath)
    asf_path = amc_path.with_suffix(".asf")
    if asf_path == amc_path:
        raise errors.PipelineError(f"{amc_path}: an AMC export needs a name other than .asf")
    skeleton, motion = read_motion(obj)
    skeleton.source = str(asf_path)
    acclaim.write_asf(skeleton, asf_path)
    acclaim.write_amc(motion, skeleton, amc_path, degrees=degrees)
    return amc_path, asf_path
