"""Skeleton fitting from geometry alone: joint accuracy, body frame, skeleton/bind maths,
and the bad inputs that must fail clearly."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from pipeline.actor.body_frame import detect_body_frame, parse_axis, surface_samples
from pipeline.actor.skeleton_fit import SkeletonFitter
from pipeline.core.errors import PipelineError
from pipeline.core.rotations import rotation_angle
from pipeline.motion.acclaim import format_amc, read_amc, read_asf, write_asf
from pipeline.motion.kinematics import forward_kinematics, local_rotations
from pipeline.scan.body_variants import ASSETS, joint_errors, load_actor_mesh, unseen_actor


@pytest.fixture(scope="module")
def template():
    return read_asf(ASSETS / "cmu" / "02.asf")


@pytest.mark.parametrize("name", ["male", "female"])
def test_bundled_actor_joints_within_3cm(name):
    vertices, faces, truth = load_actor_mesh(name)
    fitter = SkeletonFitter().fit(vertices, faces)
    errors = joint_errors(fitter, truth)
    assert np.mean(list(errors.values())) < 0.03, errors
    assert max(errors.values()) < 0.06, errors


def test_unseen_actor_t_pose_z_up_rotated():
    vertices, faces, truth = unseen_actor("female", yaw_deg=-60.0, leg_factor=1.15)
    fitter = SkeletonFitter().fit(vertices, faces)
    # Z-up: the canonical up row must be +Z of the input
    assert fitter.frame_.rotation[1] @ np.array([0.0, 0.0, 1.0]) > 0.99
    errors = joint_errors(fitter, truth)
    assert np.mean(list(errors.values())) < 0.03, errors
    assert fitter.info_["bend_deg"]["l"] > 12  # the forearm stays bent, found as such


def test_up_and_front_overrides_and_lying_down():
    vertices, faces, truth = unseen_actor("male", yaw_deg=0.0)
    samples = surface_samples(vertices, faces, 20000)
    frame = detect_body_frame(samples, up="+Z", front="-Y")
    assert np.allclose(frame.rotation[1], [0, 0, 1]) and np.allclose(frame.rotation[2], [0, -1, 0])
    with pytest.raises(PipelineError, match="lying down"):
        detect_body_frame(samples, up="+Y")
    lying = samples @ np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]]).T  # long axis to X
    with pytest.raises(PipelineError, match="lying down"):
        detect_body_frame(lying)


def test_parse_axis():
    assert np.allclose(parse_axis("-z"), [0, 0, -1])
    assert np.allclose(parse_axis("Y"), [0, 1, 0])
    with pytest.raises(PipelineError):
        parse_axis("up")


def test_fitted_skeleton_lands_on_joints_and_keeps_template(template, tmp_path):
    vertices, faces, _ = load_actor_mesh("male")
    fitter = SkeletonFitter(n_samples=30000).fit(vertices, faces, template=template)
    skel, bind = fitter.skeleton_, fitter.bind_
    assert list(skel.bones) == list(template.bones)
    assert skel.children == template.children
    for name, bone in skel.bones.items():
        assert bone.dofs == template.bones[name].dofs
        assert np.allclose(bone.axis, template.bones[name].axis)
    # bones with DOFs keep the template's rest direction (its takes then play unchanged)
    for name, bone in skel.bones.items():
        if bone.dofs:
            assert np.allclose(bone.direction, template.bones[name].direction), name
    write_asf(skel, tmp_path / "actor.asf")
    (tmp_path / "bind.amc").write_text(format_amc(bind, skel))
    skel2 = read_asf(tmp_path / "actor.asf")
    pose = forward_kinematics(skel2, read_amc(tmp_path / "bind.amc", skel2))
    for bone, target in fitter.targets_.items():
        miss = np.linalg.norm(pose.ends[0, pose.index(bone)] - target)
        if bone in fitter.residuals_:  # DOFs could not reach: reported, and small
            assert miss < 0.04, bone
        else:
            assert miss < 1e-4, bone
    assert set(fitter.residuals_) <= {
        "lwrist",
        "rwrist",
        "lfingers",
        "rfingers",
        "lthumb",
        "rthumb",
        "ltoes",
        "rtoes",
        "lhand",
        "rhand",
    }
    # no bone is flipped or wrung to reach the A-pose from the T-pose rest
    names, local = local_rotations(skel2, read_amc(tmp_path / "bind.amc", skel2))
    turns = dict(zip(names, np.degrees(rotation_angle(local[0]))))
    assert max(turns[b] for b in skel.bones) < 90, turns
    j = fitter.joints_
    assert np.linalg.norm(pose.ends[0, pose.index("lfemur")] - j["lknee"]) < 1e-4
    assert np.linalg.norm(pose.ends[0, pose.index("rradius")] - j["rwrist"]) < 1e-4
    assert np.linalg.norm(pose.starts[0, pose.index("lfemur")] - j["lhip"]) < 1e-4


def test_template_missing_bones(template):
    broken = copy.deepcopy(template)
    del broken.bones["ltibia"]
    vertices, faces, _ = load_actor_mesh("female")
    with pytest.raises(PipelineError, match="ltibia"):
        SkeletonFitter(n_samples=20000).fit(vertices, faces, template=broken)


@pytest.mark.parametrize("case", ["few", "nan", "flat", "blob"])
def test_bad_point_clouds(case):
    rng = np.random.default_rng(0)
    if case == "few":
        points = rng.normal(size=(50, 3))
    elif case == "nan":
        points = rng.normal(size=(5000, 3))
        points[17, 1] = np.nan
    elif case == "flat":
        points = np.column_stack([rng.random(5000), rng.random(5000) * 1.7, np.zeros(5000)])
    else:  # a sphere: no body at all
        points = rng.normal(size=(20000, 3))
        points /= np.linalg.norm(points, axis=1, keepdims=True)
    with pytest.raises(PipelineError):
        SkeletonFitter().fit(points)
