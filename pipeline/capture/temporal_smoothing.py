"""Temporal smoothing of captured motion: Kalman filter + Rauch–Tung–Striebel smoother.

The report (§8) notes that poses found frame by frame do not make a smooth animation and
proposes Kalman filtering of the joint rotations. Here every bone's rotation is smoothed
as a unit quaternion: the quaternions of a bone are made hemisphere-continuous over time
(q and −q are the same rotation; the sign is chosen to be nearest the previous frame), each
of the four components is smoothed by a constant-velocity (or constant-acceleration)
Kalman filter and RTS smoother, and the result is renormalised. Because the quaternion
path is continuous on the sphere, rotations of any size and any number of turns (a
pirouette's root) are handled; for the small steps between frames the renormalised
linear smoothing equals smoothing in the rotation's tangent space to second order.
Euler angles are never smoothed (wrap-around, gimbal lock).

``strength`` is the cut-off period in frames: a wiggle of that period keeps half its
amplitude, faster ones are removed (gain 0.06 at half the period with the
constant-velocity model, 0.02 with constant acceleration) and slower motion is kept (0.94
/ 0.985 at twice the period; measured in the tests). The RTS mean depends only on the
ratio of process to measurement noise, so the strength fixes that ratio: for the
constant-velocity model (white acceleration) q/r = (2π/strength)⁴, for the
constant-acceleration model (white jerk) q/r = (2π/strength)⁶, the cubic and quintic
smoothing splines' cut-offs. Strength 0 switches smoothing off and returns the input
unchanged. A good start is fps / 6 (a 6 Hz cut-off, usual for human motion).

Per-frame confidence weights w ∈ [0, 1] scale the measurement noise as r / w: a flagged,
low-confidence frame is pulled more towards its neighbours. Missing frames (NaN, or weight
0) are filled in by the smoother.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from ..core import PipelineError, matrix_to_quaternion, quaternion_to_matrix, rotation_angle
from ..motion import Motion, Skeleton, local_rotations, motion_from_local_rotations, root_translation

MODELS = ("velocity", "acceleration")


def _model(model: str, strength: float):
    """Transition A, process noise Q (for r = 1) of the chosen motion model."""
    omega = 2.0 * math.pi / strength
    if model == "velocity":
        q = omega**4
        A = np.array([[1.0, 1.0], [0.0, 1.0]])
        Q = q * np.array([[1 / 3, 1 / 2], [1 / 2, 1.0]])
    elif model == "acceleration":
        q = omega**6
        A = np.array([[1.0, 1.0, 0.5], [0.0, 1.0, 1.0], [0.0, 0.0, 1.0]])
        Q = q * np.array([[1 / 20, 1 / 8, 1 / 6], [1 / 8, 1 / 3, 1 / 2], [1 / 6, 1 / 2, 1.0]])
    else:
        raise PipelineError(f"unknown smoothing model {model!r}; choose one of {', '.join(MODELS)}")
    return A, Q


def _check_strength(strength) -> float:
    strength = float(strength)
    if not math.isfinite(strength) or strength < 0:
        raise PipelineError(f"smoothing strength must be a number ≥ 0 (frames), got {strength}")
    return strength


def _weights(weights, shape) -> np.ndarray:
    """Weights broadcast to ``shape`` (F, K), clipped to [0, 1]; NaN counts as 0."""
    if weights is None:
        return np.ones(shape)
    w = np.asarray(weights, dtype=float)
    if w.ndim == 1:
        w = w[:, None]
    try:
        w = np.broadcast_to(w, shape)
    except ValueError:
        raise PipelineError(f"confidence weights of shape {np.shape(weights)} do not match {shape[0]} frames") from None
    return np.clip(np.nan_to_num(w, nan=0.0), 0.0, 1.0)


def kalman_smooth(measurements, strength: float, weights=None, model: str = "velocity") -> np.ndarray:
    """RTS-smoothed series. ``measurements`` (F, K): K independent series over F frames,
    NaN where missing; ``weights`` (F,) or (F, K) confidences in [0, 1]."""
    z = np.array(measurements, dtype=float)
    strength = _check_strength(strength)
    if strength == 0:
        return z
    squeeze = z.ndim == 1
    if squeeze:
        z = z[:, None]
    if z.ndim != 2:
        raise PipelineError(f"measurements must be (frames, series), got shape {z.shape}")
    n_frames, k = z.shape
    w = _weights(weights, z.shape)
    valid = np.isfinite(z) & (w > 0)
    if n_frames < 2 or not valid.any():
        return z[:, 0] if squeeze else z
    A, Q = _model(model, strength)
    n = A.shape[0]
    # Diffuse start: the first valid measurement, no velocity, a variance far above r.
    first = np.argmax(valid, axis=0)
    x = np.zeros((k, n))
    x[:, 0] = np.where(valid.any(axis=0), z[first, np.arange(k)], 0.0)
    count = np.maximum(valid.sum(axis=0), 1)
    zero = np.where(valid, z, 0.0)
    spread2 = (zero**2).sum(axis=0) / count - (zero.sum(axis=0) / count) ** 2
    P = np.eye(n) * (1e4 * (1.0 + np.maximum(spread2, 0.0)))[:, None, None]
    xs_pred = np.empty((n_frames, k, n))
    Ps_pred = np.empty((n_frames, k, n, n))
    xs = np.empty((n_frames, k, n))
    Ps = np.empty((n_frames, k, n, n))
    r = np.divide(1.0, w, out=np.full_like(w, np.inf), where=w > 0)
    for t in range(n_frames):
        if t > 0:
            x = x @ A.T
            P = A @ P @ A.T + Q
        xs_pred[t], Ps_pred[t] = x, P
        sel = valid[t]
        if sel.any():
            s = P[sel, 0, 0] + r[t, sel]
            gain = P[sel, :, 0] / s[:, None]  # (k', n)
            innovation = z[t, sel] - x[sel, 0]
            x = x.copy()
            P = P.copy()
            x[sel] += gain * innovation[:, None]
            P[sel] -= gain[:, :, None] * P[sel, 0, :][:, None, :]
        xs[t], Ps[t] = x, P
    smoothed = xs[-1].copy()
    out = np.empty((n_frames, k))
    out[-1] = smoothed[:, 0]
    for t in range(n_frames - 2, -1, -1):
        # C = P_t Aᵀ P_pred(t+1)⁻¹, by solving P_pred(t+1)ᵀ Cᵀ = A P_tᵀ (both symmetric).
        C = np.linalg.solve(Ps_pred[t + 1], A @ Ps[t]).transpose(0, 2, 1)
        smoothed = xs[t] + np.einsum("kij,kj->ki", C, smoothed - xs_pred[t + 1])
        out[t] = smoothed[:, 0]
    return out[:, 0] if squeeze else out


# --- rotations ---------------------------------------------------------------------------------


def continuous_quaternions(rotations) -> np.ndarray:
    """Quaternions (F, J, 4) of rotations (F, J, 3, 3), signs chosen so each bone's path is
    continuous over frames (NaN frames stay NaN and are skipped for the sign choice)."""
    R = np.asarray(rotations, dtype=float)
    finite = np.all(np.isfinite(R), axis=(-2, -1))
    q = np.full(R.shape[:-2] + (4,), np.nan)
    q[finite] = matrix_to_quaternion(R[finite])
    last = np.full(q.shape[1:], np.nan)
    for t in range(q.shape[0]):
        cur = q[t]
        ok = finite[t]
        dot = np.sum(cur * last, axis=-1)
        flip = ok & np.isfinite(dot) & (dot < 0)
        cur[flip] *= -1
        last[ok] = cur[ok]
    return q


def smooth_rotations(rotations, strength: float, weights=None, model: str = "velocity") -> np.ndarray:
    """Smoothed rotations (F, J, 3, 3); ``weights`` (F,) or (F, J); NaN frames filled in."""
    R = np.asarray(rotations, dtype=float)
    if R.ndim != 4 or R.shape[-2:] != (3, 3):
        raise PipelineError(f"rotations must be (frames, bones, 3, 3), got shape {R.shape}")
    if _check_strength(strength) == 0:
        return R.copy()
    n_frames, n_bones = R.shape[:2]
    q = continuous_quaternions(R)
    w = _weights(weights, (n_frames, n_bones))
    w4 = np.repeat(w, 4, axis=1)
    flat = kalman_smooth(q.reshape(n_frames, -1), strength, w4, model)
    q_s = flat.reshape(n_frames, n_bones, 4)
    norm = np.linalg.norm(q_s, axis=-1, keepdims=True)
    bad = ~np.isfinite(norm[..., 0]) | (norm[..., 0] < 1e-9)
    q_s = np.where(bad[..., None], np.array([1.0, 0, 0, 0]), q_s / np.where(norm > 0, norm, 1))
    out = quaternion_to_matrix(q_s)
    never_seen = ~np.any(np.all(np.isfinite(R), axis=(-2, -1)) & (w > 0), axis=0)
    out[:, never_seen] = np.nan  # a bone with no measurement at all stays unknown
    return out


def smooth_translations(positions, strength: float, weights=None, model: str = "velocity") -> np.ndarray:
    """Smoothed positions (F, 3) (any units); NaN frames filled in."""
    p = np.asarray(positions, dtype=float)
    if _check_strength(strength) == 0:
        return p.copy()
    return kalman_smooth(p, strength, weights, model)


def smooth_motion(
    skeleton: Skeleton, motion: Motion, strength: float, weights=None, model: str = "velocity", smooth_root: bool = True
) -> Motion:
    """A Motion with every bone's rotation (and the root translation) smoothed.

    Each bone's rotation is smoothed as a rotation and converted back to its own DOFs at
    the end (a hinge keeps only its axis), as docs/conventions.md asks. ``weights``: (F,) or (F, J)
    in the order of :func:`pipeline.motion.kinematics.local_rotations`.
    """
    if _check_strength(strength) == 0:
        return motion.select(np.arange(motion.n_frames))
    names, local = local_rotations(skeleton, motion)
    local = smooth_rotations(local, strength, weights, model)
    if np.isnan(local).any():
        raise PipelineError("a bone has no valid frame at all: nothing to smooth it from")
    root = root_translation(skeleton, motion)
    if smooth_root:
        w_root = None if weights is None else np.asarray(weights, float).reshape(motion.n_frames, -1)[:, 0]
        root = smooth_translations(root, strength, w_root, model)
    extra = {name: np.asarray(v, float) for name, v in motion.channels.items() if name != "root"}
    return motion_from_local_rotations(skeleton, names, local, root, motion.frame_ids, extra)


# --- how smooth -------------------------------------------------------------------------------


def angular_velocity(rotations) -> np.ndarray:
    """Rotation vectors of R_{t+1} R_tᵀ (F − 1, ..., 3), radians per frame."""
    R = np.asarray(rotations, dtype=float)
    step = R[1:] @ np.swapaxes(R[:-1], -1, -2)
    shape = step.shape[:-2]
    flat = step.reshape(-1, 3, 3)
    out = np.full((flat.shape[0], 3), np.nan)
    ok = np.all(np.isfinite(flat), axis=(1, 2))
    if ok.any():
        out[ok] = Rotation.from_matrix(flat[ok]).as_rotvec()
    return out.reshape(shape + (3,))


def jitter(rotations, per_bone: bool = False):
    """Mean angular acceleration in degrees / frame²: |ω_{t+1} − ω_t| with ω the rotation
    vector between consecutive frames, averaged over frames (and bones, unless
    ``per_bone``). Frames next to NaN rotations are skipped."""
    R = np.asarray(rotations, dtype=float)
    if R.shape[0] < 3:
        raise PipelineError("jitter needs at least 3 frames")
    omega = angular_velocity(R)
    acc = np.degrees(np.linalg.norm(omega[1:] - omega[:-1], axis=-1))
    if per_bone:
        return np.nanmean(acc, axis=0)
    return float(np.nanmean(acc))


def rotation_error(estimate, truth) -> np.ndarray:
    """Angle in degrees between two sets of rotations (..., 3, 3)."""
    rel = np.asarray(estimate) @ np.swapaxes(np.asarray(truth), -1, -2)
    return np.degrees(rotation_angle(rel))


def confidence_from_quality(
    quality,
    frame_numbers,
    camera_names,
    bad_flags=("missing", "unreadable", "empty", "too_large", "outlier_view"),
    doubtful_flags=("touches_border",),
) -> np.ndarray:
    """Per-frame confidence weights for the smoother from a capture's quality record.

    A view with a ``bad_flags`` flag counts 0, one with only ``doubtful_flags`` counts ½,
    a clean view 1; the weight is the squared mean over the cameras (a frame seen well
    by half the cameras is much less certain), 0 when no view is usable (the frame is
    then filled in by the smoother).
    """
    names = list(camera_names)
    if not names:
        raise PipelineError("no cameras to judge the frames by")
    out = np.empty(len(frame_numbers))
    for i, frame in enumerate(frame_numbers):
        score = 0.0
        for cam in names:
            flags = quality.camera_flags(frame, cam)
            if any(f in bad_flags for f in flags):
                continue
            score += 0.5 if any(f in doubtful_flags for f in flags) else 1.0
        out[i] = (score / len(names)) ** 2
    return out
