"""Linear blend skinning (eq. 1–4), skin weights, and agreement with Blender's Armature
modifier in real bpy."""

from __future__ import annotations

import numpy as np
import pytest
from support import ASSETS, run_bpy

from pipeline.actor.build import build_actor, load_actor
from pipeline.actor.skin_weights import envelope_weights, limit_influences, merge_heat_with_envelope
from pipeline.actor.skinning import LinearBlendSkin, unpose
from pipeline.motion.acclaim import load_motion
from pipeline.motion.armature_pose import ASF_TO_BLENDER
from pipeline.motion.kinematics import forward_kinematics, retarget


@pytest.fixture(scope="module")
def actor_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("skin") / "actor"
    build_actor(
        out, ASSETS / "cmu" / "02.asf", mesh=ASSETS / "actors" / "female.obj", blend=True, progress=lambda m: None
    )
    return out


@pytest.fixture(scope="module")
def actor(actor_dir):
    return load_actor(actor_dir)


@pytest.fixture(scope="module")
def take():
    skeleton, motion = load_motion(ASSETS / "cmu" / "02_01.amc")
    return skeleton, motion.select(np.arange(0, motion.n_frames, 40))


def _reference_eq4(actor, motion):
    """Eq. (4) written out with 4×4 homogeneous matrices, one vertex at a time per bone."""
    pose = forward_kinematics(actor.skeleton, motion)
    from pipeline.motion.armature_pose import rest_motion

    rest = forward_kinematics(actor.skeleton, rest_motion(actor.skeleton))
    out = np.zeros((motion.n_frames,) + actor.rest_vertices.shape)
    vh = np.c_[actor.rest_vertices, np.ones(len(actor.rest_vertices))]
    for i in range(len(pose.names)):
        w = actor.weights[:, i]
        if not w.any():
            continue
        offset = np.eye(4)
        offset[:3, :3] = rest.rotations[0, i]
        offset[:3, 3] = rest.starts[0, i]
        for f in range(motion.n_frames):
            combined = np.eye(4)
            combined[:3, :3] = pose.rotations[f, i]
            combined[:3, 3] = pose.starts[f, i]
            final = combined @ np.linalg.inv(offset)
            out[f] += w[:, None] * (vh @ final.T)[:, :3]
    return out


def test_pose_vertices_is_eq4(actor, take):
    skeleton, motion = take
    mine = retarget(skeleton, motion.select([0, 3]), actor.skeleton)
    assert np.abs(actor.pose_vertices(mine) - _reference_eq4(actor, mine)).max() < 1e-9


def test_bind_pose_gives_the_mesh_back(actor):
    assert np.abs(actor.pose_vertices(actor.bind)[0] - actor.vertices).max() < 1e-5


def test_rigid_parts_stay_rigid_under_a_take(actor, take):
    skeleton, motion = take
    verts = actor.pose_vertices(motion, skeleton)
    assert verts.shape == (motion.n_frames, len(actor.vertices), 3)
    name = actor.bone_names.index("ltibia")
    only = np.flatnonzero(actor.weights[:, name] > 0.999)
    assert len(only) > 50
    a, b = only[0], only[-1]
    d0 = np.linalg.norm(actor.vertices[a] - actor.vertices[b])
    assert np.allclose(np.linalg.norm(verts[:, a] - verts[:, b], axis=1), d0, atol=1e-9)


def test_envelope_weights_are_normalised_and_local(actor):
    w = actor.weights
    assert np.allclose(w.sum(axis=1), 1.0, atol=1e-6)
    assert ((w > 0).sum(axis=1) <= 4).all() and ((w > 0).sum(axis=1) >= 1).all()
    left_leg = (actor.vertices[:, 0] > 0.06) & (actor.vertices[:, 1] < 0.5)
    right = [actor.bone_names.index(b) for b in ("rfemur", "rtibia", "rfoot")]
    assert left_leg.sum() > 500
    assert w[np.ix_(left_leg, right)].max() == 0.0
    assert w[:, 0].max() == 0.0  # the root is a point, it carries no skin


def test_unpose_inverts_any_blend():
    rng = np.random.default_rng(3)
    from pipeline.core.rotations import quaternion_to_matrix

    j, v = 5, 200
    rest_rot = np.broadcast_to(np.eye(3), (j, 3, 3))
    rest_org = rng.normal(size=(j, 3))
    q = np.c_[np.ones(j), 0.4 * rng.normal(size=(j, 3))]  # within ~70° of the rest
    bind_rot = quaternion_to_matrix(q / np.linalg.norm(q, axis=1, keepdims=True))
    bind_org = rng.normal(size=(j, 3))
    weights = limit_influences(rng.random((v, j)) ** 4)
    bind = rng.normal(size=(v, 3))
    rest, bad = unpose(bind, weights, bind_rot, bind_org, rest_rot, rest_org)
    assert bad == 0
    skin = LinearBlendSkin(rest, weights, list("abcde"), rest_rot, rest_org)
    assert np.abs(skin.deform(bind_rot, bind_org)[0] - bind).max() < 1e-9


def test_envelope_capsules_blend_at_joints_and_fall_back_to_nearest():
    # a bent two-bone "arm": a tube of radius 5 cm around a→b and b→c, and one stray point
    starts = np.array([[0.0, 0, 0], [0, 1, 0]])
    ends = np.array([[0.0, 1, 0], [0.7, 1.7, 0]])
    t = np.linspace(0, 1, 60)[:, None]
    ring = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    tube = []
    for a, b in zip(starts, ends):
        axis = (b - a) / np.linalg.norm(b - a)
        u = np.cross(axis, [0, 0, 1.0])
        for p in a + t * (b - a):
            tube += [p + 0.05 * (np.cos(r) * u + np.sin(r) * np.array([0, 0, 1.0])) for r in ring]
    pts = np.vstack([tube, [[-3.0, 0.5, 0]]])
    w = envelope_weights(pts, starts, ends, ["a", "b"], {"b": "a"})
    assert np.allclose(w.sum(axis=1), 1)
    mid_a = np.abs(pts[:, 1] - 0.4) < 0.02
    assert np.allclose(w[mid_a & (pts[:, 0] < 0.1), 0], 1.0)
    near_joint = np.linalg.norm(pts - [0, 1, 0], axis=1) < 0.06
    assert (w[near_joint, 0] > 0.2).all() and (w[near_joint, 1] > 0.2).all()
    assert w[-1, 0] == 1.0  # far outside every capsule: its nearest bone


def test_heat_failure_falls_back_to_envelope():
    envelope = limit_influences(np.array([[1.0, 0, 0], [0.5, 0.5, 0], [0, 0.2, 0.8]]))
    heat = np.array([[1.0, 0, 0], [0.0, 0.0, 0], [0, 1.0, 0]])  # vertex 1 unweighted, c empty
    merged, report = merge_heat_with_envelope(heat, envelope, ["a", "b", "c"], [True] * 3)
    assert report["unweighted_vertices"] == 1 and report["empty_groups"] == ["c"]
    assert np.allclose(merged[1], envelope[1]) and np.allclose(merged[2], envelope[2])
    assert np.allclose(merged[0], [1, 0, 0])


@pytest.mark.bpy
def test_blender_armature_modifier_agrees_to_1mm(actor_dir, actor, take, tmp_path):
    """Same weights and pose → the evaluated Blender mesh equals pose_vertices; and a CMU
    take imported with import_acclaim, assigned to the actor rig, plays the same."""
    skeleton, motion = take
    frames = [0, 2, 5]
    retargeted = retarget(skeleton, motion, actor.skeleton)
    np.save(tmp_path / "expected.npy", actor.pose_vertices(retargeted)[frames] @ ASF_TO_BLENDER.T)
    result = run_bpy(f"""
        import numpy as np
        from pathlib import Path
        from blender_addon import acclaim_blender, actor_blender
        from pipeline.motion.acclaim import load_motion
        bpy.ops.wm.open_mainfile(filepath={str(actor_dir / "actor.blend")!r})
        rig, body = bpy.data.objects['actor'], bpy.data.objects['actor_mesh']
        assert any(m.type == 'ARMATURE' and m.object == rig for m in body.modifiers)
        from pipeline.scan.pointcloud import read_mesh
        A = np.array({ASF_TO_BLENDER.tolist()!r})
        bpy.context.scene.frame_set(1)
        bind_mesh = read_mesh({str(actor_dir / "mesh.obj")!r})[0] @ A.T
        bind_err = float(np.abs(actor_blender.evaluated_vertices(body) - bind_mesh).max())
        expected = np.load({str(tmp_path / "expected.npy")!r})
        skeleton, motion = load_motion({str(ASSETS / "cmu" / "02_01.amc")!r})
        motion = motion.select(np.arange(0, motion.n_frames, 40))
        cmu = acclaim_blender.import_acclaim({str(ASSETS / "cmu" / "02_01.amc")!r})
        # 1) the same pose keyed on the actor rig from its own skeleton
        actor_skel = acclaim_blender.stored_skeleton(rig)
        from pipeline.motion.kinematics import retarget
        acclaim_blender.apply_motion(rig, actor_skel, retarget(skeleton, motion, actor_skel), fps=None)
        own = []
        for k, f in enumerate({frames!r}):
            bpy.context.scene.frame_set(1 + f)
            own.append(float(np.abs(actor_blender.evaluated_vertices(body) - expected[k]).max()))
        # 2) the imported take's own Action assigned to the actor rig
        action = cmu.animation_data.action
        rig.animation_data.action = action
        rig.animation_data.action_slot = action.slots[0]
        assigned = []
        for k, f in enumerate({frames!r}):
            bpy.context.scene.frame_set(1 + 40 * f)
            assigned.append(float(np.abs(actor_blender.evaluated_vertices(body) - expected[k]).max()))
        emit({{"bind": bind_err, "own": own, "assigned": assigned}})
    """)
    print("blender vs pipeline max |Δ| (m):", result)
    assert result["bind"] < 1e-3
    assert max(result["own"]) < 1e-3, result
    assert max(result["assigned"]) < 1e-3, result
