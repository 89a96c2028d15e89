import math

import numpy as np
import pytest
from support import ASSETS

from pipeline.core.axes import asf_to_world
from pipeline.core.errors import PipelineError
from pipeline.motion.acclaim import read_amc, read_asf
from pipeline.motion.kinematics import forward_kinematics
from pipeline.motion.training_poses import (
    concatenate,
    parse_frame_range,
    poses_from_motions,
    sample_synthetic_poses,
    turn_about_vertical,
)


def test_frame_ranges_use_amc_frame_numbers():
    ids = np.arange(5, 25)
    assert parse_frame_range("10:14", 20, ids).tolist() == [5, 6, 7, 8, 9]
    assert parse_frame_range("5::5", 20, ids).tolist() == [0, 5, 10, 15]
    assert parse_frame_range(None, 20, ids).size == 20
    assert parse_frame_range("7", 20, ids).tolist() == [2]
    for bad in ("a:b", "1:2:0", "100:200", "1:2:3:4"):
        with pytest.raises(PipelineError):
            parse_frame_range(bad, 20, ids)


def test_motion_poses_are_retargeted_and_placed():
    actor = read_asf(ASSETS / "cmu" / "12.asf")
    centre = poses_from_motions(
        actor, [ASSETS / "cmu" / "02_01.amc", ASSETS / "cmu" / "backflip.amc"], frames="1:100:10", placement="centre"
    )
    assert centre.n_frames == 20
    assert centre.motion.frame_ids.tolist() == list(range(1, 21))
    assert centre.sources[0] == "02_01.amc:1" and centre.sources[10] == "backflip.amc:1"
    pose = forward_kinematics(actor, centre.motion)
    world_root = asf_to_world(pose.starts[:, 0]) + centre.offsets
    np.testing.assert_allclose(world_root[:, :2], 0, atol=1e-9)
    # The height is kept and matches the source take's root height in metres.
    src = read_asf(ASSETS / "cmu" / "02.asf")
    walk = read_amc(ASSETS / "cmu" / "02_01.amc", src)
    src_root = forward_kinematics(src, walk.select([0])).starts[0, 0]
    assert world_root[0, 2] == pytest.approx(src_root[1], abs=1e-9)
    motion = poses_from_motions(actor, [ASSETS / "cmu" / "02_01.amc"], frames="1:1", placement="motion")
    assert np.all(motion.offsets == 0)


def test_synthetic_poses_stay_within_limits_and_only_move_chosen_bones():
    actor = read_asf(ASSETS / "cmu" / "02.asf")
    poses = sample_synthetic_poses(actor, 200, joints=["lhumerus"], yaw=False, seed=1)
    values = poses.motion.channels["lhumerus"]
    limits = np.array(actor.bones["lhumerus"].limits)
    assert np.all(values >= limits[:, 0] - 1e-12) and np.all(values <= limits[:, 1] + 1e-12)
    assert values.std(axis=0).min() > 0.2
    assert np.all(poses.motion.channels["rhumerus"] == 0)
    full = sample_synthetic_poses(actor, 50, seed=2, yaw=True)
    assert full.motion.channels["rfemur"].std() > 0.1
    with pytest.raises(PipelineError, match="nobone"):
        sample_synthetic_poses(actor, 5, joints=["nobone"])


def test_yaw_turns_the_whole_body_about_the_vertical():
    actor = read_asf(ASSETS / "cmu" / "02.asf")
    walk = read_amc(ASSETS / "cmu" / "02_01.amc", actor).select(np.arange(0, 300, 50))
    turned = turn_about_vertical(actor, walk, np.full(walk.n_frames, math.pi / 2))
    a, b = forward_kinematics(actor, walk), forward_kinematics(actor, turned)
    rel_a = a.ends - a.starts[:, :1]
    rel_b = b.ends - b.starts[:, :1]
    rot = np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]])  # +90 deg about Y
    np.testing.assert_allclose(rel_b, rel_a @ rot.T, atol=1e-9)


def test_concatenate_renumbers_frames():
    actor = read_asf(ASSETS / "cmu" / "02.asf")
    a = poses_from_motions(actor, [ASSETS / "cmu" / "02_01.amc"], frames="1:5")
    b = sample_synthetic_poses(actor, 3, first_id=6)
    both = concatenate([a, b])
    assert both.motion.frame_ids.tolist() == list(range(1, 9))
    assert both.sources[-1] == "synthetic" and both.offsets.shape == (8, 3)
