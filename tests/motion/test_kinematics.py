import numpy as np
import pytest
from support.motions import ASSETS, random_motion_text, reference_fk, scrambled_skeleton_text

from pipeline.motion.acclaim import read_amc, read_asf
from pipeline.motion.kinematics import (
    forward_kinematics,
    local_rotations,
    motion_from_local_rotations,
    retarget,
    root_translation,
)


def _check_against_reference(tmp_path, asf_text, amc_text, tol_m=1e-3):
    (tmp_path / "s.asf").write_text(asf_text)
    (tmp_path / "m.amc").write_text(amc_text)
    skel = read_asf(tmp_path / "s.asf")
    pose = forward_kinematics(skel, read_amc(tmp_path / "m.amc", skel))
    ref = reference_fk(asf_text, amc_text)
    worst = 0.0
    for name, ends in ref.items():
        worst = max(worst, float(np.abs(pose.ends[:, pose.index(name)] - ends).max()))
    assert worst < tol_m
    return worst


@pytest.mark.parametrize("asf,amc", [("02.asf", "02_01.amc"), ("backflip.asf", "backflip.amc")])
def test_fk_matches_independent_implementation_on_cmu(tmp_path, asf, amc):
    text = (ASSETS / "cmu" / amc).read_text()
    # 60 frames keep the per-frame reference quick; the maths is the same on all frames.
    lines = text.splitlines()
    cut = next(i for i, ln in enumerate(lines) if ln.strip() == "61")
    worst = _check_against_reference(tmp_path, (ASSETS / "cmu" / asf).read_text(), "\n".join(lines[:cut]) + "\n")
    assert worst < 1e-9


@pytest.mark.parametrize("seed,radians", [(1, False), (2, True), (3, False)])
def test_fk_matches_reference_on_unseen_skeletons_and_takes(tmp_path, seed, radians):
    base = ASSETS / "cmu" / ("12.asf" if seed != 3 else "pirouette.asf")
    asf_text = scrambled_skeleton_text(base, seed, radians=radians)
    amc_text = random_motion_text(asf_text, 40, seed, radians=radians, first_frame=7)
    assert _check_against_reference(tmp_path, asf_text, amc_text) < 1e-9


@pytest.mark.parametrize("varying", ["lfemur", "root", "none"])
def test_fk_of_frames_that_differ_in_one_limb_equals_fk_frame_by_frame(tmp_path, varying):
    """Frames alike but for one segment's channels (a limb's candidates) are posed once for
    the rest of the body: the answer is the same as posing every frame on its own."""
    from pipeline.motion.acclaim import Motion

    asf_text = scrambled_skeleton_text(ASSETS / "cmu" / "12.asf", 4)
    amc_text = random_motion_text(asf_text, 6, 4)
    (tmp_path / "s.asf").write_text(asf_text)
    (tmp_path / "m.amc").write_text(amc_text)
    skel = read_asf(tmp_path / "s.asf")
    random = read_amc(tmp_path / "m.amc", skel)
    channels = {name: np.repeat(v[:1], 6, axis=0) for name, v in random.channels.items()}
    if varying != "none":
        channels[varying] = random.channels[varying].copy()
    motion = Motion(random.frame_ids.copy(), channels)
    pose = forward_kinematics(skel, motion)
    for f in range(6):
        one = forward_kinematics(skel, motion.select([f]))
        assert np.array_equal(pose.rotations[f], one.rotations[0])
        assert np.allclose(pose.ends[f], one.ends[0], rtol=0, atol=1e-12)
    if varying == "lfemur":  # the limb moved, the other leg did not
        j, k = pose.index("ltibia"), pose.index("rtibia")
        assert np.ptp(pose.ends[:, j], axis=0).max() > 1e-3 and np.ptp(pose.ends[:, k], axis=0).max() == 0


def test_rest_pose_is_bone_directions_times_lengths(tmp_path):
    skel = read_asf(ASSETS / "cmu" / "12.asf")
    text = "1\n"  # one frame, every channel zero
    (tmp_path / "z.amc").write_text(text)
    pose = forward_kinematics(skel, read_amc(tmp_path / "z.amc", skel))
    femur = skel.bones["lfemur"]
    vec = pose.ends[0, pose.index("lfemur")] - pose.starts[0, pose.index("lfemur")]
    np.testing.assert_allclose(vec, femur.direction * femur.length * skel.scale, atol=1e-12)
    np.testing.assert_allclose(pose.rotations[0], np.broadcast_to(np.eye(3), pose.rotations[0].shape), atol=1e-12)


def test_channels_round_trip_through_rotations(tmp_path):
    asf_text = scrambled_skeleton_text(ASSETS / "cmu" / "02.asf", 5)
    (tmp_path / "s.asf").write_text(asf_text)
    (tmp_path / "m.amc").write_text(random_motion_text(asf_text, 50, 5))
    skel = read_asf(tmp_path / "s.asf")
    motion = read_amc(tmp_path / "m.amc", skel)
    names, local = local_rotations(skel, motion)
    again = motion_from_local_rotations(skel, names, local, root_translation(skel, motion), motion.frame_ids)
    a, b = forward_kinematics(skel, motion), forward_kinematics(skel, again)
    assert np.abs(a.ends - b.ends).max() < 1e-9


def test_retarget_keeps_world_pose_across_different_bone_axes():
    import copy

    a = read_asf(ASSETS / "cmu" / "02.asf")
    b = copy.deepcopy(a)
    rng = np.random.default_rng(9)
    for bone in b.bones.values():
        # A hinge can only keep its pose if its axis is kept; ball joints may change frame.
        if len(bone.rotation_order) == 3:
            bone.axis = rng.uniform(-1.5, 1.5, 3)
            bone.axis_order = str(rng.choice(["XZY", "YXZ", "ZYX"]))
            bone.dofs = list(rng.permutation(bone.dofs))
    motion = read_amc(ASSETS / "cmu" / "02_01.amc", a).select(np.arange(0, 343, 17))
    moved = retarget(a, motion, b)
    assert not np.allclose(moved.channels["lfemur"], motion.channels["lfemur"])
    pa, pb = forward_kinematics(a, motion), forward_kinematics(b, moved)
    assert np.abs(pa.ends - pb.ends).max() < 1e-9
