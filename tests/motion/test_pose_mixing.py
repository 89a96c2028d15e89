import math

import numpy as np
import pytest
from support import ASSETS, run_cli

from pipeline.core.axes import asf_to_world
from pipeline.core.errors import PipelineError
from pipeline.core.rotations import angle_between, axis_rotation
from pipeline.learn.part_estimator import part_features, partwise_nearest
from pipeline.learn.pose_estimator import world_rotations
from pipeline.learn.training import skeleton_parents
from pipeline.motion.acclaim import read_asf
from pipeline.motion.kinematics import forward_kinematics, local_rotations
from pipeline.motion.pose_mixing import body_parts, choose_frames, mix_pose_set, mix_rotations, part_indices
from pipeline.motion.training_poses import poses_from_motions


@pytest.fixture(scope="module")
def skeleton():
    return read_asf(ASSETS / "cmu" / "12.asf")


@pytest.fixture(scope="module")
def source(skeleton):
    return poses_from_motions(
        skeleton, [ASSETS / "cmu" / "02_01.amc", ASSETS / "cmu" / "backflip.amc"], frames="1:200:20"
    )


def names_of(skeleton):
    return ["root", *skeleton.topological_order()]


def test_parts_cover_every_bone_once_and_follow_the_hierarchy(skeleton):
    parts = body_parts(skeleton)
    assert set(parts) == {"trunk", "left_leg", "right_leg", "left_arm", "right_arm"}
    assert parts["trunk"][0] == "root" and "head" in parts["trunk"] and "thorax" in parts["trunk"]
    assert {"lhumerus", "lradius", "lfingers"} <= set(parts["left_arm"])
    assert {"rfemur", "rtibia", "rtoes"} <= set(parts["right_leg"])
    idx = part_indices(names_of(skeleton), parts)
    assert sorted(np.concatenate(list(idx.values())).tolist()) == list(range(len(names_of(skeleton))))
    # limb roots the skeleton lacks leave their bones in the trunk
    only_trunk = body_parts(skeleton, {"tail": "nosuchbone"})
    assert list(only_trunk) == ["trunk"] and len(only_trunk["trunk"]) == len(names_of(skeleton))


def test_every_part_of_a_mixed_pose_is_a_source_frame(skeleton, source):
    mixed = mix_pose_set(source, 40, seed=3, yaw=False)
    parts = body_parts(skeleton)
    assert mixed.n_frames == 40 and mixed.sources[0].startswith("mix trunk=")
    src = {s: i for i, s in enumerate(source.sources)}
    for q in range(mixed.n_frames):
        picks = dict(item.split("=") for item in mixed.sources[q].split()[1:])
        for part, bones in parts.items():
            row = src[picks[part]]
            for bone in bones:
                np.testing.assert_allclose(mixed.motion.channels[bone][q], source.motion.channels[bone][row])
    # different parts really come from different frames
    assert len({s.split()[2] for s in mixed.sources}) > 5
    # root placed at the world origin horizontally, its height kept
    pose = forward_kinematics(skeleton, mixed.motion)
    world_root = asf_to_world(pose.starts[:, 0]) + mixed.offsets
    np.testing.assert_allclose(world_root[:, :2], 0, atol=1e-9)


def test_yaw_turns_only_the_heading(skeleton, source):
    plain = mix_pose_set(source, 200, seed=5, yaw=False)
    turned = mix_pose_set(source, 200, seed=5, yaw=True)
    names, a = local_rotations(skeleton, plain.motion)
    _, b = local_rotations(skeleton, turned.motion)
    np.testing.assert_allclose(a[:, 1:], b[:, 1:], atol=1e-9)
    # root = R_y(angle) · root: the relative rotation is about the vertical
    rel = b[:, 0] @ np.swapaxes(a[:, 0], -1, -2)
    up = np.array([0.0, 1.0, 0.0])
    np.testing.assert_allclose(rel @ up, np.broadcast_to(up, (200, 3)), atol=1e-9)
    heading = np.arctan2(rel[:, 0, 2], rel[:, 0, 0])
    # the headings spread over the whole circle
    hist, _ = np.histogram(heading, bins=4, range=(-math.pi, math.pi))
    assert hist.min() > 20


def test_mixing_is_reproducible_and_checked(skeleton, source):
    a = mix_pose_set(source, 10, seed=1)
    b = mix_pose_set(source, 10, seed=1)
    c = mix_pose_set(source, 10, seed=2)
    assert a.sources == b.sources and a.sources != c.sources
    rng = np.random.default_rng(0)
    with pytest.raises(PipelineError):
        choose_frames(0, 5, 3, rng)
    with pytest.raises(PipelineError):
        choose_frames(5, 5, 0, rng)


def test_part_features_of_a_limb_ignore_the_trunk(skeleton, source):
    names = names_of(skeleton)
    parents = skeleton_parents(skeleton, names)
    parts = body_parts(skeleton)
    _, rot = local_rotations(skeleton, source.motion)
    turned = rot.copy()
    turned[:, 0] = axis_rotation("Y", 1.0) @ rot[:, 0]  # another heading of the whole body
    turned[:, names.index("thorax")] = axis_rotation("X", 0.5) @ rot[:, names.index("thorax")]
    fa = part_features(rot, names, parents, parts)
    fb = part_features(turned, names, parents, parts)
    for limb in ("left_arm", "right_arm", "left_leg", "right_leg"):
        np.testing.assert_allclose(fa[limb], fb[limb], atol=1e-12)
    assert np.abs(fa["trunk"] - fb["trunk"]).max() > 0.1
    # the trunk feature is the trunk's world rotations
    world = world_rotations(rot, parents)
    head = parts["trunk"].index("head")
    np.testing.assert_allclose(fa["trunk"].reshape(len(rot), -1, 3, 3)[:, head], world[:, names.index("head")])


def test_partwise_oracle_recovers_a_mixed_pose_and_beats_the_whole_body_one(skeleton, source):
    names = names_of(skeleton)
    parents = skeleton_parents(skeleton, names)
    parts = body_parts(skeleton)
    _, train = local_rotations(skeleton, source.motion)
    frames = choose_frames(len(train), len(parts), 30, np.random.default_rng(4))
    test = mix_rotations(train, part_indices(names, parts), frames)
    found, rows = partwise_nearest(test, train, names, parents, parts)
    np.testing.assert_allclose(found, test, atol=1e-12)
    assert np.array_equal(rows, frames) or np.allclose(found, test)
    # the whole-body nearest neighbour cannot do that
    from pipeline.learn.pose_estimator import oracle_poses

    whole, _ = oracle_poses(test, train, parents=parents)
    assert np.degrees(angle_between(whole[..., 0], test[..., 0])).mean() > 1.0


def test_render_mix_option(tmp_path):
    out = tmp_path / "mix"
    actor = ASSETS / "cmu"  # checked before any actor is needed
    proc = run_cli(
        "render", "--actor", str(actor), "--cameras", "x", "--out", str(out), "--mix", "5", "--synthetic", "3"
    )
    assert proc.returncode != 0 and "--mix N needs --motion" in proc.stderr + proc.stdout
