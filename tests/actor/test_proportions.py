"""An actor reshaped part by part: lengths and thicknesses, exact where they must be."""

from __future__ import annotations

import numpy as np
import pytest
from support import ASSETS

from pipeline.actor.build import build_actor, load_actor
from pipeline.actor.proportions import LENGTH_PARTS, THICKNESS_PARTS, BodyShape, posed_shape_basis, reshaped_actor
from pipeline.core import asf_to_world
from pipeline.motion import forward_kinematics
from pipeline.motion.acclaim import load_motion


@pytest.fixture(scope="module")
def actor(tmp_path_factory):
    out = tmp_path_factory.mktemp("proportions") / "actor"
    build_actor(
        out,
        ASSETS / "cmu" / "02.asf",
        mesh=ASSETS / "actors" / "male.obj",
        weights="envelope",
        blend=False,
        progress=lambda m: None,
    )
    return load_actor(out)


@pytest.fixture(scope="module")
def walk(actor):
    skeleton, motion = load_motion(ASSETS / "cmu" / "02_01.amc")
    return actor.motion_for(motion.select(np.arange(0, motion.n_frames, 60)), skeleton)


def test_factors_of_one_give_the_actor_back(actor):
    same = reshaped_actor(actor, BodyShape())
    assert np.abs(same.vertices - actor.vertices).max() < 1e-5
    assert np.abs(same.rest_vertices - actor.rest_vertices).max() < 1e-9


def test_every_factor_alike_scales_the_body_uniformly(actor):
    shape = BodyShape({p: 1.1 for p in LENGTH_PARTS}, {p: 1.1 for p in THICKNESS_PARTS})
    bigger = reshaped_actor(actor, shape)
    assert np.abs(bigger.rest_vertices - 1.1 * actor.rest_vertices).max() < 1e-9
    for name, bone in actor.skeleton.bones.items():
        assert bigger.skeleton.bones[name].length == pytest.approx(1.1 * bone.length)


def test_a_part_moves_its_own_bones_and_what_hangs_on_them(actor, walk):
    longer_legs = reshaped_actor(actor, BodyShape(length={"legs": 1.1}))
    before = forward_kinematics(actor.skeleton, walk)
    after = forward_kinematics(longer_legs.skeleton, walk)
    at = {n: i for i, n in enumerate(before.names)}
    tibia = at["ltibia"]
    grown = np.linalg.norm(after.ends[:, tibia] - after.starts[:, tibia], axis=1)
    assert np.allclose(grown, 1.1 * np.linalg.norm(before.ends[:, tibia] - before.starts[:, tibia], axis=1))
    # the trunk and arms stay where they were relative to the root
    for name in ("thorax", "lhumerus", "head"):
        i = at[name]
        assert np.allclose(after.ends[:, i] - after.starts[:, 0], before.ends[:, i] - before.starts[:, 0])
    # thinner arms: arm skin comes nearer its bones, the legs' skin stays
    thin = reshaped_actor(actor, BodyShape(thickness={"arms": 0.8}))
    moved = np.linalg.norm(thin.rest_vertices - actor.rest_vertices, axis=1)
    arm = actor.weights[:, actor.bone_names.index("lhumerus")] > 0.9
    leg = actor.weights[:, actor.bone_names.index("lfemur")] > 0.9
    assert np.median(moved[arm]) > 0.005 and moved[leg].max() < 1e-9


def test_the_posed_skin_is_affine_in_the_factors(actor, walk):
    rows = np.arange(0, len(actor.rest_vertices), 7)
    start = BodyShape.from_vector(np.r_[1.05, 0.95, 1.0, 1.1, 0.9, 1.0, 1.0, 1.2, 0.9, 1.0])
    base, basis = posed_shape_basis(actor, walk, start, rows)
    target = np.r_[0.9, 1.1, 1.05, 0.95, 1.2, 0.85, 1.3, 0.8, 1.1, 0.95]
    exact = asf_to_world(reshaped_actor(actor, BodyShape.from_vector(target)).pose_vertices(walk))[:, rows]
    predicted = base + np.tensordot(target - start.vector(), basis, axes=1)
    assert np.abs(exact - predicted).max() < 1e-9
    assert np.abs(exact - base).max() > 0.05  # and the factors do move the body


def test_the_shape_round_trips_through_its_record():
    shape = BodyShape({"legs": 1.07, "neck": 1.2}, {"arms": 0.85})
    again = BodyShape(**shape.to_dict())
    assert np.allclose(again.vector(), shape.vector(), atol=1e-4)
    assert len(shape.vector()) == len(BodyShape.NAMES)
