"""Kalman/RTS smoothing of rotations and translations: identity at 0, less jitter and less
error than the noisy input, gaps, confidence weights, many-turn rotations, real takes."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from support import ASSETS

from pipeline.capture.temporal_smoothing import (
    MODELS,
    continuous_quaternions,
    jitter,
    kalman_smooth,
    rotation_error,
    smooth_motion,
    smooth_rotations,
    smooth_translations,
)
from pipeline.core.errors import PipelineError
from pipeline.motion.acclaim import load_motion
from pipeline.motion.kinematics import local_rotations, motion_from_local_rotations, root_translation
from pipeline.motion.metrics import evaluate_motions


def rotvecs_to_matrices(rv):
    shape = rv.shape[:-1]
    return Rotation.from_rotvec(rv.reshape(-1, 3)).as_matrix().reshape(shape + (3, 3))


def synthetic_take(seed, frames=240, bones=6, noise_deg=3.0):
    """Smooth truth (sinusoidal swings about random axes, a root spinning several turns)
    and a noisy copy (random rotation of noise_deg per axis on every bone and frame)."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames)[:, None, None]
    axes = rng.normal(size=(bones, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    periods = rng.uniform(40, 120, (bones, 1))
    rv = rng.uniform(0.3, 1.2, (bones, 1)) * np.sin(2 * np.pi * t / periods + rng.uniform(0, 6)) * axes
    rv[:, 0] = 0.0
    truth = rotvecs_to_matrices(rv)
    spin = rotvecs_to_matrices(np.arange(frames)[:, None] * 0.06 * np.array([0.0, 0.0, 1.0]))
    truth[:, 0] = spin @ rotvecs_to_matrices(np.array([0.2, 0.0, 0.0]))  # 2.3 turns
    noise = rotvecs_to_matrices(rng.normal(0, np.radians(noise_deg), (frames, bones, 3)))
    return truth, noise @ truth


def test_strength_zero_is_identity():
    truth, noisy = synthetic_take(0)
    out = smooth_rotations(noisy, 0)
    assert np.array_equal(out, noisy) and out is not noisy
    pos = np.random.default_rng(1).normal(size=(50, 3))
    pos[5] = np.nan
    assert np.array_equal(smooth_translations(pos, 0), pos, equal_nan=True)
    assert np.array_equal(kalman_smooth(pos, 0), pos, equal_nan=True)
    skel, motion = load_motion(ASSETS / "cmu" / "02_01.amc")
    same = smooth_motion(skel, motion, 0)
    for name, values in motion.channels.items():
        assert np.array_equal(same.channels[name], values)


@pytest.mark.parametrize("model", MODELS)
def test_smoothing_lowers_jitter_and_error(model):
    truth, noisy = synthetic_take(2)
    out = smooth_rotations(noisy, 10, model=model)
    assert jitter(out) < 0.2 * jitter(noisy)
    err_noisy = rotation_error(noisy, truth).mean()
    err_out = rotation_error(out, truth).mean()
    assert err_out < 0.6 * err_noisy
    # The spinning root (2.3 turns, through ±180° and the quaternion sign flips) too.
    assert rotation_error(out[:, 0], truth[:, 0]).mean() < 0.6 * rotation_error(noisy[:, 0], truth[:, 0]).mean()
    assert np.allclose(out @ np.swapaxes(out, -1, -2), np.eye(3), atol=1e-9)


def test_frequency_response_matches_strength():
    t = np.arange(1600)
    for model, fast_gain in (("velocity", 0.1), ("acceleration", 0.03)):
        for strength in (6.0, 24.0):
            gains = []
            for ratio in (0.5, 1.0, 3.0):
                x = np.sin(2 * np.pi * t / (strength * ratio))
                y = kalman_smooth(x, strength, model=model)[300:-300]
                gains.append(np.std(y) / np.std(x[300:-300]))
            assert gains[0] < fast_gain
            assert gains[1] == pytest.approx(0.5, abs=0.03)
            assert gains[2] > 0.97


def test_linear_and_quadratic_trends_are_kept():
    t = np.arange(100.0)
    line = np.stack([3 + 0.5 * t, -2 * t], axis=1)
    assert np.allclose(kalman_smooth(line, 20, model="velocity"), line, atol=1e-6)
    quad = (0.01 * (t - 40) ** 2)[:, None]
    assert np.allclose(kalman_smooth(quad, 20, model="acceleration"), quad, atol=1e-5)


def test_missing_frames_are_filled():
    truth, noisy = synthetic_take(3, noise_deg=1.0)
    holed = noisy.copy()
    gaps = [10, 11, 12, 13, 80, 150, 151]
    holed[gaps] = np.nan
    holed[100:104, 2] = np.nan  # one bone only
    out = smooth_rotations(holed, 6)
    assert np.all(np.isfinite(out))
    assert rotation_error(out[gaps], truth[gaps]).max() < 4.0
    assert rotation_error(out[100:104, 2], truth[100:104, 2]).max() < 4.0
    pos = np.cumsum(np.random.default_rng(4).normal(0, 0.01, (60, 3)), axis=0)
    holed = pos.copy()
    holed[20:25] = np.nan
    filled = smooth_translations(holed, 4)
    assert np.all(np.isfinite(filled))
    assert np.abs(filled[20:25] - pos[20:25]).max() < 0.1


def test_low_confidence_frames_follow_their_neighbours():
    truth, noisy = synthetic_take(5, noise_deg=1.0)
    bad = noisy.copy()
    kick = rotvecs_to_matrices(np.array([np.radians(40.0), 0, 0]))
    bad[60] = kick @ bad[60]  # a wrong frame (an ambiguous view)
    trusted = smooth_rotations(bad, 6)
    weights = np.ones(len(bad))
    weights[60] = 0.02
    doubted = smooth_rotations(bad, 6, weights=weights)
    e_trusted = rotation_error(trusted[60], truth[60]).mean()
    e_doubted = rotation_error(doubted[60], truth[60]).mean()
    assert e_doubted < 0.3 * e_trusted
    # Per-bone weights are accepted; a weight of zero everywhere on a bone leaves it unknown.
    per_bone = np.ones(bad.shape[:2])
    per_bone[:, 3] = 0
    out = smooth_rotations(bad, 6, weights=per_bone)
    assert np.all(np.isnan(out[:, 3])) and np.all(np.isfinite(out[:, 2]))
    with pytest.raises(PipelineError, match="weights"):
        smooth_rotations(bad, 6, weights=np.ones(5))


def test_continuous_quaternions_remove_sign_flips():
    truth, _ = synthetic_take(6)
    q = continuous_quaternions(truth)
    assert np.all(np.sum(q[1:] * q[:-1], axis=-1) > 0)


def test_jitter_of_known_motion():
    # Constant angular velocity: no acceleration; a 1° kick on one frame of one bone
    # gives accelerations 1, 2, 1 (degrees) on three consecutive frames.
    rv = np.zeros((20, 2, 3))
    rv[:, :, 2] = np.radians(2.0) * np.arange(20)[:, None]
    R = rotvecs_to_matrices(rv)
    assert jitter(R) == pytest.approx(0.0, abs=1e-9)
    R[10, 1] = rotvecs_to_matrices(np.array([np.radians(1.0), 0, 0])) @ R[10, 1]
    per_bone = jitter(R, per_bone=True)
    assert per_bone[0] == pytest.approx(0.0, abs=1e-9)
    assert per_bone[1] == pytest.approx(4.0 / 18, rel=1e-3)


def test_smooth_motion_on_a_real_take():
    skel, motion = load_motion(ASSETS / "cmu" / "02_01.amc")
    motion = motion.select(np.arange(200))
    names, local = local_rotations(skel, motion)
    rng = np.random.default_rng(7)
    noise = rotvecs_to_matrices(rng.normal(0, np.radians(4.0), local.shape[:2] + (3,)))
    root = root_translation(skel, motion) + rng.normal(0, 0.3, (motion.n_frames, 3))
    noisy = motion_from_local_rotations(skel, names, noise @ local, root, motion.frame_ids)
    smooth = smooth_motion(skel, noisy, 12)
    before = evaluate_motions(skel, motion, noisy)["bone_axis_deg"]
    after = evaluate_motions(skel, motion, smooth)["bone_axis_deg"]
    assert after < 0.7 * before
    _, local_s = local_rotations(skel, smooth)
    _, local_n = local_rotations(skel, noisy)
    assert jitter(local_s) < 0.3 * jitter(local_n)
    root_err = lambda m: np.abs(root_translation(skel, m) - root_translation(skel, motion)).mean()  # noqa: E731
    assert root_err(smooth) < 0.6 * root_err(noisy)
    assert np.array_equal(smooth.frame_ids, motion.frame_ids)


def test_bad_arguments():
    with pytest.raises(PipelineError, match="strength"):
        smooth_rotations(np.tile(np.eye(3), (5, 1, 1, 1)), -1)
    with pytest.raises(PipelineError, match="model"):
        kalman_smooth(np.zeros((5, 1)), 3, model="spline")
    with pytest.raises(PipelineError, match="frames, bones"):
        smooth_rotations(np.zeros((5, 3, 3)), 3)


def test_confidence_from_quality():
    from pipeline.capture.footage import QualityRecord
    from pipeline.capture.temporal_smoothing import confidence_from_quality

    q = QualityRecord()
    q.add(2, "a", "missing")
    q.add(3, "a", "touches_border")
    q.add(4, "a", "empty")
    q.add(4, "b", "unreadable")
    q.add(5, "b", "rescaled")  # not a problem for the pose
    w = confidence_from_quality(q, [1, 2, 3, 4, 5], ["a", "b"])
    assert w.tolist() == [1.0, 0.25, 0.5625, 0.0, 1.0]
