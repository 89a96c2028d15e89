"""The pure armature maths (pipeline/motion/armature_pose.py), checked against an independent
re-implementation of how Blender composes pose bones, on CMU and synthetic skeletons."""

from __future__ import annotations

import numpy as np
import pytest
from support import ASSETS
from support.motions import random_motion, synthetic_skeleton

from pipeline.core.rotations import euler_to_matrix, matrix_to_euler
from pipeline.motion import acclaim, kinematics
from pipeline.motion import armature_pose as ap
from pipeline.motion.acclaim import TRANSLATION_DOFS


# A skeleton unlike CMU's: radians, non-XYZ axis orders, dof subsets in odd orders, a
# zero-length bone, a translating bone, a root with rotations before translations.
def blender_pose_positions(rest: ap.RestArmature, quaternions, root_location, locations=None):
    """Heads and tails (F, J, 3) the way Blender evaluates an armature:
    pose_j = pose_parent · rest_parent⁻¹ · rest_j · basis_j with 4×4 matrices."""
    from pipeline.core.rotations import quaternion_to_matrix

    n, count = quaternions.shape[:2]
    rest4 = np.tile(np.eye(4), (count, 1, 1))
    rest4[:, :3, :3] = rest.matrices
    rest4[:, :3, 3] = rest.heads
    basis = np.tile(np.eye(4), (n, count, 1, 1))
    basis[:, :, :3, :3] = quaternion_to_matrix(quaternions)
    basis[:, 0, :3, 3] = root_location
    if locations:
        for j, loc in locations.items():
            basis[:, j, :3, 3] = loc
    pose = np.empty_like(basis)
    for j, parent in enumerate(rest.parents):
        if parent is None:
            pose[:, j] = rest4[j] @ basis[:, j]
        else:
            p = rest.index(parent)
            pose[:, j] = pose[:, p] @ np.linalg.inv(rest4[p]) @ rest4[j] @ basis[:, j]
    lengths = np.linalg.norm(rest.tails - rest.heads, axis=1)
    heads = pose[:, :, :3, 3]
    tails = heads + pose[:, :, :3, 1] * lengths[None, :, None]
    return heads, tails


def to_blender(points):
    return points @ ap.ASF_TO_BLENDER.T


@pytest.fixture(params=["cmu", "synthetic"])
def take(request, tmp_path):
    if request.param == "cmu":
        skeleton, motion = acclaim.load_motion(ASSETS / "cmu" / "02_01.amc")
        return skeleton, motion.select(np.arange(0, motion.n_frames, 7))
    skeleton = synthetic_skeleton(tmp_path, length_unit=0.45)
    return skeleton, random_motion(skeleton, 40, seed=3)


def _locations(skeleton, motion, rest, local):
    out = {}
    for j, name in enumerate(rest.names[1:], start=1):
        offset = ap.bone_offsets(skeleton, motion, name)
        if offset is not None:
            out[j] = ap.location_from_offset(rest, j, local[:, j], offset)
    return out


def test_rest_armature_matches_rest_fk(take):
    skeleton, _ = take
    rest = ap.rest_armature(skeleton, global_scale=2.0)
    pose = kinematics.forward_kinematics(skeleton, ap.rest_motion(skeleton), scale=skeleton.scale * 2)
    assert rest.names == pose.names
    np.testing.assert_allclose(rest.heads, to_blender(pose.starts[0]), atol=1e-12)
    b = rest.matrices
    np.testing.assert_allclose(b @ np.swapaxes(b, 1, 2), np.broadcast_to(np.eye(3), b.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(b), 1.0, atol=1e-12)
    # Y points head→tail; bones of zero length get a short stub, never a zero-length bone.
    vec = rest.tails - rest.heads
    length = np.linalg.norm(vec, axis=1)
    assert np.all(length > 0.01)
    np.testing.assert_allclose(vec / length[:, None], b[:, :, 1], atol=1e-9)
    real = np.linalg.norm(pose.ends[0] - pose.starts[0], axis=1) > 0
    np.testing.assert_allclose(rest.tails[real], to_blender(pose.ends[0])[real], atol=1e-12)


def test_posed_armature_reproduces_fk_joint_positions(take):
    skeleton, motion = take
    rest = ap.rest_armature(skeleton)
    names, local = kinematics.local_rotations(skeleton, motion)
    assert names == rest.names
    quats, root_loc = ap.pose_from_local(rest, local, kinematics.root_translation(skeleton, motion))
    heads, tails = blender_pose_positions(rest, quats, root_loc, _locations(skeleton, motion, rest, local))
    pose = kinematics.forward_kinematics(skeleton, motion)
    np.testing.assert_allclose(heads, to_blender(pose.starts), atol=1e-9)
    real = np.linalg.norm(pose.ends[0] - pose.starts[0], axis=1) > 0
    np.testing.assert_allclose(tails[:, real], to_blender(pose.ends)[:, real], atol=1e-9)


def test_pose_to_channels_round_trip_reproduces_positions(take):
    skeleton, motion = take
    rest = ap.rest_armature(skeleton, global_scale=0.5)
    names, local = kinematics.local_rotations(skeleton, motion)
    quats, root_loc = ap.pose_from_local(rest, local, kinematics.root_translation(skeleton, motion))
    locations = _locations(skeleton, motion, rest, local)
    back, root_position = ap.local_from_quaternions(rest, quats, root_loc)
    np.testing.assert_allclose(back, local, atol=1e-9)
    extra = {}
    for j, loc in locations.items():
        name = rest.names[j]
        offset = ap.offset_from_location(rest, j, back[:, j], loc)
        dofs = skeleton.bones[name].dofs
        extra[name] = np.zeros((motion.n_frames, len(dofs)))
        for i, d in enumerate(dofs):
            if d in TRANSLATION_DOFS:
                extra[name][:, i] = offset[:, TRANSLATION_DOFS.index(d)]
    rebuilt = kinematics.motion_from_local_rotations(skeleton, names, back, root_position, motion.frame_ids, extra)
    a = kinematics.forward_kinematics(skeleton, motion)
    b = kinematics.forward_kinematics(skeleton, rebuilt)
    np.testing.assert_allclose(b.starts, a.starts, atol=1e-9)
    np.testing.assert_allclose(b.ends, a.ends, atol=1e-9)


def test_quaternions_are_hemisphere_continuous(take):
    skeleton, motion = take
    rest = ap.rest_armature(skeleton)
    names, local = kinematics.local_rotations(skeleton, motion)
    quats, _ = ap.pose_from_local(rest, local, kinematics.root_translation(skeleton, motion))
    assert np.all(np.sum(quats[1:] * quats[:-1], axis=-1) >= 0)
    if skeleton.name == "synthetic":
        # The raw conversion (w ≥ 0) jumps for random poses, so the flip did something.
        raw = ap.matrix_to_quaternion(ap._to_bone(rest.matrices, local))
        assert np.any(np.sum(raw[1:] * raw[:-1], axis=-1) < 0)


def test_continuous_quaternions_flips_only_signs():
    q = np.array([[1, 0, 0, 0], [-0.9, -0.1, 0, 0], [0.8, 0.2, 0, 0], [-0.7, -0.3, 0, 0.0]])
    out = ap.continuous_quaternions(q)
    np.testing.assert_allclose(np.abs(out), np.abs(q))
    assert np.all(out[:, 0] > 0)


def test_cmu_limb_limits_map_exactly_onto_bone_axes():
    skeleton = acclaim.read_asf(ASSETS / "cmu" / "02.asf")
    rest = ap.rest_armature(skeleton)
    rng = np.random.default_rng(1)
    exact = 0
    for j, name in enumerate(rest.names[1:], start=1):
        bone = skeleton.bones[name]
        settings = ap.limit_rotation_settings(skeleton, name, rest.matrices[j])
        if not bone.dofs:
            assert settings.use_limit == (True, True, True)
            assert settings.maximum == (0.0, 0.0, 0.0) and settings.minimum == (0.0, 0.0, 0.0)
            continue
        if settings.misalignment > 1e-5:
            continue
        exact += 1
        # Angles inside the ASF limits are, about the mapped bone axes, inside the mapped limits.
        lo, hi = np.array(bone.limits).T
        values = rng.uniform(lo, hi, (50, len(lo)))
        m = euler_to_matrix(values, bone.rotation_order)
        c = kinematics.axis_matrix(skeleton, name)
        basis = ap._to_bone(rest.matrices[j : j + 1], (c @ m @ c.T)[:, None])[:, 0]
        angles = matrix_to_euler(basis, settings.euler_order)
        for n, axis in enumerate(settings.euler_order):
            a = "XYZ".index(axis)
            if settings.use_limit[a]:
                assert np.all(angles[:, n] >= settings.minimum[a] - 1e-5)
                assert np.all(angles[:, n] <= settings.maximum[a] + 1e-5)
        # … and they are the ASF values themselves, up to sign.
        used = angles[:, : len(lo)]
        np.testing.assert_allclose(np.abs(used), np.abs(values), atol=1e-5)
    assert exact >= 18  # every limb bone of the CMU skeleton points along a joint axis


def test_limit_settings_of_a_subset_dof_bone(tmp_path):
    skeleton = synthetic_skeleton(tmp_path)
    rest = ap.rest_armature(skeleton)
    settings = ap.limit_rotation_settings(skeleton, "forearm", rest.matrices[rest.index("forearm")])
    assert settings.misalignment < 1e-9  # forearm points along its joint axis −x
    assert sum(settings.use_limit) == 3  # rz limited, the two missing axes locked
    limited = [a for a in range(3) if settings.maximum[a] - settings.minimum[a] > 0]
    assert len(limited) == 1
    lo, hi = settings.minimum[limited[0]], settings.maximum[limited[0]]
    assert (lo, hi) in ((0.0, 2.5), (-2.5, -0.0))
    free = ap.limit_rotation_settings(skeleton, "leg", rest.matrices[rest.index("leg")])
    assert free.use_limit == (False, False, False)  # 3 dofs, no limits given
    props = settings.as_constraint_properties()
    assert props["owner_space"] == "LOCAL" and sorted(props["euler_order"]) == ["X", "Y", "Z"]
