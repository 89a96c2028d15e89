"""Actors in Blender (the bpy side of ``pipeline.actor.build``): bone-heat weights and the rigged,
skinned actor (armature + mesh with an Armature modifier), as plain functions.

The CLI runs them in a child process (``python -m blender_addon.batch
actor_blender:FUNCTION``) so that a crash inside Blender cannot take the command down; the
add-on's Build Actor operator calls them in the running session.

Why the actor is rigged the way it is: the armature is the one ``acclaim_blender`` builds
from ``actor.asf`` (rest = the template's T-pose, Z-up), so an Action imported from any take
of the template has pose-bone rotations that mean the same on it. The Armature modifier
deforms from that rest pose, so the mesh data holds the actor unposed into it (the
``rest_vertices`` of ``weights.npz``) and an action "actor_bind" (``bind.amc``) poses it back
exactly into the scanned shape of ``mesh.obj``.
"""

from __future__ import annotations

from pathlib import Path

import bpy
import numpy as np

from ._core import pipeline_module

ap = pipeline_module("motion.armature_pose")
errors = pipeline_module("core.errors")
A = ap.ASF_TO_BLENDER
BIND_ACTION = "actor_bind"


def _reset_scene():
    bpy.ops.wm.read_factory_settings(use_empty=True)


def _object_mode():
    if bpy.context.mode != "OBJECT" and bpy.context.view_layer.objects.active is not None:
        bpy.ops.object.mode_set(mode="OBJECT")


def mesh_object(name, vertices, faces, collection=None):
    """A mesh object from vertices (n, 3) in Blender coordinates and triangles (m, 3)."""
    collection = collection or bpy.context.collection or bpy.context.scene.collection
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(np.asarray(vertices, float).tolist(), [], np.asarray(faces, int).tolist())
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    collection.objects.link(obj)
    return obj


def set_vertex_groups(obj, weights, names):
    """One vertex group per bone with any weight (weights (V, J), columns = ``names``)."""
    weights = np.asarray(weights, dtype=float)
    for j, name in enumerate(names):
        column = weights[:, j]
        idx = np.flatnonzero(column > 0)
        if len(idx) == 0:
            continue
        group = obj.vertex_groups.get(name) or obj.vertex_groups.new(name=name)
        values = column[idx]
        # vertex_groups.add takes one weight for many vertices: batch by exact value
        order = np.argsort(values)
        values, idx = values[order], idx[order]
        cuts = np.flatnonzero(np.diff(values)) + 1
        for part_idx, part_val in zip(np.split(idx, cuts), np.split(values, cuts)):
            group.add(part_idx.tolist(), float(part_val[0]), "REPLACE")


def read_vertex_groups(obj, names) -> np.ndarray:
    """Weights (V, J) of the object's vertex groups named in ``names`` (others ignored)."""
    column_of = {}
    for group in obj.vertex_groups:
        if group.name in names:
            column_of[group.index] = names.index(group.name)
    out = np.zeros((len(obj.data.vertices), len(names)))
    for v in obj.data.vertices:
        for g in v.groups:
            j = column_of.get(g.group)
            if j is not None:
                out[v.index, j] = g.weight
    return out


def evaluated_vertices(obj, depsgraph=None) -> np.ndarray:
    """World-space vertices of the evaluated (modifier-deformed) mesh."""
    depsgraph = depsgraph or bpy.context.evaluated_depsgraph_get()
    evaluated = obj.evaluated_get(depsgraph)
    mesh = evaluated.to_mesh()
    try:
        co = np.empty(3 * len(mesh.vertices), dtype=np.float64)
        mesh.vertices.foreach_get("co", co)
    finally:
        evaluated.to_mesh_clear()
    co = co.reshape(-1, 3)
    m = np.array(obj.matrix_world)
    return co @ m[:3, :3].T + m[:3, 3]


# --------------------------------------------------------------------------- bone heat


def heat_weights_for(vertices, faces, starts, ends, names, deforming):
    """Bone-heat (ARMATURE_AUTO) weights (V, J) in the current session, on temporary objects.

    ``vertices``/``starts``/``ends`` are in ASF axes (metres) in the mesh's pose; bones are
    built in that pose as the rest pose, which is what bone heat measures against."""
    _object_mode()
    collection = bpy.context.scene.collection
    mesh_obj = mesh_object("heat_mesh", np.asarray(vertices) @ A.T, faces, collection)
    data = bpy.data.armatures.new("heat_rig")
    rig = bpy.data.objects.new("heat_rig", data)
    collection.objects.link(rig)
    view_layer = bpy.context.view_layer
    try:
        for other in view_layer.objects.selected:
            other.select_set(False)
        view_layer.objects.active = rig
        rig.select_set(True)
        bpy.ops.object.mode_set(mode="EDIT")
        for name, head, tail, use in zip(names, starts, ends, deforming):
            if not use:
                continue
            bone = data.edit_bones.new(name)
            bone.head = A @ np.asarray(head)
            bone.tail = A @ np.asarray(tail)
        bpy.ops.object.mode_set(mode="OBJECT")
        mesh_obj.select_set(True)
        rig.select_set(True)
        view_layer.objects.active = rig
        bpy.ops.object.parent_set(type="ARMATURE_AUTO")
        weights = read_vertex_groups(mesh_obj, list(names))
    finally:
        for obj in (mesh_obj, rig):
            data_block = obj.data
            bpy.data.objects.remove(obj, do_unlink=True)
            if isinstance(data_block, bpy.types.Mesh):
                bpy.data.meshes.remove(data_block)
            else:
                bpy.data.armatures.remove(data_block)
    return weights


def heat_weights_in_session(vertices, faces, skeleton, bind, names):
    """``pipeline.actor.build.build_actor``'s ``heat_function`` for use inside Blender."""
    kinematics = pipeline_module("motion.kinematics")
    pose = kinematics.forward_kinematics(skeleton, bind)
    deforming = [n != "root" and skeleton.bones[n].length > 0 for n in names]
    weights = heat_weights_for(vertices, faces, pose.starts[0], pose.ends[0], names, deforming)
    return weights, {"groups": int((weights.max(axis=0) > 0).sum())}


def heat_weights(mesh_path, asf_path, amc_path, out_path):
    """Child-process job: bone-heat weights of the mesh file for the skeleton in its bind
    pose, written to ``out_path`` (npz: weights, bone_names)."""
    acclaim = pipeline_module("motion.acclaim")
    pointcloud = pipeline_module("scan.pointcloud")
    _reset_scene()
    skeleton = acclaim.read_asf(asf_path)
    bind = acclaim.read_amc(amc_path, skeleton)
    vertices, faces = pointcloud.read_mesh(mesh_path)
    names = ["root", *skeleton.topological_order()]
    weights, info = heat_weights_in_session(vertices, faces, skeleton, bind, names)
    np.savez(out_path, weights=weights, bone_names=np.array(names))
    info["unweighted_vertices"] = int((weights.sum(axis=1) < 1e-6).sum())
    return info


# --------------------------------------------------------------------------- the actor rig


def build_actor_objects(actor, name="actor", context=None):
    """Armature (from actor.asf, rest = T-pose) and the skinned mesh parented to it, posed
    by the "actor_bind" action into the scanned pose. Returns (armature, mesh object)."""
    acclaim_blender = _acclaim_blender()
    context = context or bpy.context
    rig = acclaim_blender.build_armature(actor.skeleton, name=name, context=context)
    collection = rig.users_collection[0]
    body = mesh_object(f"{name}_mesh", np.asarray(actor.rest_vertices) @ A.T, actor.faces, collection)
    set_vertex_groups(body, actor.weights, actor.bone_names)
    modifier = body.modifiers.new("Armature", "ARMATURE")
    modifier.object = rig
    modifier.use_vertex_groups = True
    modifier.use_bone_envelopes = False
    modifier.use_deform_preserve_volume = False
    body.parent = rig
    body.matrix_parent_inverse.identity()
    acclaim_blender.apply_motion(
        rig, actor.skeleton, actor.bind, fps=None, frame_start=1, action_name=BIND_ACTION, scene=context.scene
    )
    rig["actor_bind_action"] = BIND_ACTION
    if actor.path is not None:
        rig["actor_dir"] = str(actor.path)
    context.scene.frame_set(1)
    return rig, body


def _acclaim_blender():
    from . import acclaim_blender

    return acclaim_blender


def build_actor_blend(actor_dir, out_path):
    """Child-process job: actor.blend for an actor directory (a fresh scene with the rig)."""
    actor_module = pipeline_module("actor.build")
    _reset_scene()
    actor = actor_module.load_actor(actor_dir)
    actor.path = None  # the directory is still a temporary one while building
    rig, body = build_actor_objects(actor)
    check = evaluated_vertices(body)
    bind_error = float(np.abs(check - np.asarray(actor.vertices) @ A.T).max())
    bpy.ops.wm.save_as_mainfile(filepath=str(Path(out_path)), check_existing=False)
    return {
        "armature": rig.name,
        "mesh": body.name,
        "vertex_groups": len(body.vertex_groups),
        "bind_pose_max_error_m": bind_error,
    }
