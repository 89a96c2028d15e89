"""Rotation maths shared by kinematics, skinning, pose combination and smoothing.

Conventions (docs/conventions.md): an Euler order string lists the axes in the order they are
applied, so ``"XYZ"`` with angles (a, b, c) is ``Rz(c) @ Ry(b) @ Rx(a)``. Everything is
vectorised over leading axes; angles are radians.
"""

from __future__ import annotations

import numpy as np

_AXIS_INDEX = {"X": 0, "Y": 1, "Z": 2}


def axis_rotation(axis: str, angle) -> np.ndarray:
    """Rotation matrices about one coordinate axis, shape ``angle.shape + (3, 3)``."""
    angle = np.asarray(angle, dtype=float)
    c, s = np.cos(angle), np.sin(angle)
    out = np.zeros(angle.shape + (3, 3))
    i = _AXIS_INDEX[axis.upper()]
    j, k = (i + 1) % 3, (i + 2) % 3
    out[..., i, i] = 1.0
    out[..., j, j] = c
    out[..., k, k] = c
    out[..., j, k] = -s
    out[..., k, j] = s
    return out


def euler_to_matrix(angles, order: str) -> np.ndarray:
    """Compose per-axis rotations; ``angles[..., n]`` goes with ``order[n]``, applied first to last."""
    angles = np.asarray(angles, dtype=float)
    if angles.shape[-1] != len(order):
        raise ValueError(f"{angles.shape[-1]} angles for order {order!r}")
    out = np.broadcast_to(np.eye(3), angles.shape[:-1] + (3, 3)).copy()
    for n, axis in enumerate(order):
        out = axis_rotation(axis, angles[..., n]) @ out
    return out


def matrix_to_euler(matrix, order: str) -> np.ndarray:
    """Angles that :func:`euler_to_matrix` turns back into ``matrix``.

    ``order`` may have one, two or three distinct axes. With fewer than three the matrix is
    projected onto the rotations those axes can make (least squares on the angles for
    the two-axis case, the exact twist for one axis), which is what a bone with a subset of
    rotational DOFs can represent.
    """
    matrix = np.asarray(matrix, dtype=float)
    order = order.upper()
    if len(set(order)) != len(order) or not 1 <= len(order) <= 3:
        raise ValueError(f"unsupported rotation order {order!r}")
    if len(order) == 3:
        return _tait_bryan(matrix, order)
    if len(order) == 1:
        i = _AXIS_INDEX[order]
        j, k = (i + 1) % 3, (i + 2) % 3
        # Twist about axis i: the rotation about i closest to ``matrix`` in Frobenius norm.
        angle = np.arctan2(matrix[..., k, j] - matrix[..., j, k], matrix[..., j, j] + matrix[..., k, k])
        return angle[..., None]
    return _two_axis(matrix, order)


def _tait_bryan(matrix, order):
    # R = R_c(γ) R_b(β) R_a(α) with a, b, c = order; solved through the permuted frame in
    # which the product is R_z R_y R_x up to the parity sign.
    a, b, c = (_AXIS_INDEX[ch] for ch in order)
    parity = 1.0 if (b - a) % 3 == 1 else -1.0
    m = matrix
    sin_beta = -parity * m[..., c, a]
    sin_beta = np.clip(sin_beta, -1.0, 1.0)
    beta = np.arcsin(sin_beta)
    cos_beta = np.sqrt(np.maximum(0.0, 1.0 - sin_beta**2))
    gimbal = cos_beta < 1e-9
    alpha = np.arctan2(parity * m[..., c, b], m[..., c, c])
    gamma = np.arctan2(parity * m[..., b, a], m[..., a, a])
    if np.any(gimbal):
        # At gimbal lock only α ± γ is defined; put it all in α.
        alpha_g = np.arctan2(-parity * m[..., b, c], m[..., b, b])
        alpha = np.where(gimbal, alpha_g, alpha)
        gamma = np.where(gimbal, 0.0, gamma)
    return np.stack([alpha, beta, gamma], axis=-1)


def _two_axis(matrix, order):
    # Exact when the matrix is reachable; otherwise start from the three-axis solution with
    # the missing axis appended last and refine the two angles by Gauss-Newton.
    missing = ({"X", "Y", "Z"} - set(order)).pop()
    first = _tait_bryan(matrix, order + missing)
    # Every Tait-Bryan rotation has a twin solution (α+π, π−β, γ+π); the one whose
    # unused third angle is nearer zero is the right start, or hinges past 90° flip.
    second = _wrap(first + np.array([np.pi, 0.0, np.pi])) * np.array([1.0, -1.0, 1.0])
    second[..., 1] = _wrap(np.pi - first[..., 1])
    use_second = np.abs(_wrap(second[..., 2])) < np.abs(_wrap(first[..., 2]))
    angles = np.where(use_second[..., None], second[..., :2], first[..., :2])
    for _ in range(8):
        r = euler_to_matrix(angles, order)
        residual = (r - matrix).reshape(r.shape[:-2] + (9,))
        if not np.any(np.abs(residual) > 1e-12):
            break  # reachable (channels turned into a matrix and back, the usual case): exact
        eps = 1e-6
        jac = []
        for n in range(2):
            step = np.zeros(2)
            step[n] = eps
            jac.append(((euler_to_matrix(angles + step, order) - r) / eps).reshape(residual.shape))
        jac = np.stack(jac, axis=-1)
        jtj = np.einsum("...ki,...kj->...ij", jac, jac) + 1e-12 * np.eye(2)
        jtr = np.einsum("...ki,...k->...i", jac, residual)
        angles = angles - np.linalg.solve(jtj, jtr[..., None])[..., 0]
    return angles


def _wrap(angle):
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


def matrix_to_quaternion(matrix) -> np.ndarray:
    """Unit quaternions (w, x, y, z) with w >= 0, robust for every rotation."""
    m = np.asarray(matrix, dtype=float)
    shape = m.shape[:-2]
    m = m.reshape(-1, 3, 3)
    trace = np.trace(m, axis1=1, axis2=2)
    # Pick the largest of 4w², 4x², 4y², 4z² to avoid dividing by a small number.
    cand = np.stack([trace, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=1)
    best = np.argmax(cand, axis=1)
    q = np.empty((m.shape[0], 4))
    for k in range(4):
        sel = best == k
        if not np.any(sel):
            continue
        r = m[sel]
        if k == 0:
            s = np.sqrt(1.0 + trace[sel]) * 2
            q[sel] = np.stack(
                [0.25 * s, (r[:, 2, 1] - r[:, 1, 2]) / s, (r[:, 0, 2] - r[:, 2, 0]) / s, (r[:, 1, 0] - r[:, 0, 1]) / s],
                1,
            )
        else:
            i = k - 1
            j, l = (i + 1) % 3, (i + 2) % 3
            s = np.sqrt(np.maximum(1.0 + r[:, i, i] - r[:, j, j] - r[:, l, l], 1e-300)) * 2
            v = np.empty((r.shape[0], 4))
            v[:, 0] = (r[:, l, j] - r[:, j, l]) / s
            v[:, 1 + i] = 0.25 * s
            v[:, 1 + j] = (r[:, j, i] + r[:, i, j]) / s
            v[:, 1 + l] = (r[:, l, i] + r[:, i, l]) / s
            q[sel] = v
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1
    return q.reshape(shape + (4,))


def quaternion_to_matrix(quat) -> np.ndarray:
    q = np.asarray(quat, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - w * z)
    out[..., 0, 2] = 2 * (x * z + w * y)
    out[..., 1, 0] = 2 * (x * y + w * z)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - w * x)
    out[..., 2, 0] = 2 * (x * z - w * y)
    out[..., 2, 1] = 2 * (y * z + w * x)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def project_to_rotation(matrix) -> np.ndarray:
    """The nearest rotation (Frobenius norm) to each 3×3 matrix, via SVD."""
    u, _, vt = np.linalg.svd(np.asarray(matrix, dtype=float))
    det = np.linalg.det(u @ vt)
    fix = np.ones(u.shape[:-1])
    fix[..., -1] = np.sign(det + (det == 0))
    return (u * fix[..., None, :]) @ vt


def weighted_rotation_mean(rotations, weights, axis: int = 0) -> np.ndarray:
    """Chordal L2 mean of rotations: the weighted sum of matrices projected back to SO(3).

    ``rotations`` has the samples along ``axis``; weights may be negative (LLE weights),
    as long as the combination stays well inside a hemisphere, which it does for
    neighbours.
    """
    rotations = np.moveaxis(np.asarray(rotations, dtype=float), axis, 0)
    weights = np.asarray(weights, dtype=float)
    weights = weights.reshape(weights.shape + (1,) * (rotations.ndim - weights.ndim))
    # a contraction: a product the size of the stack, then its sum, was slower (pose
    # combination gathers 40 neighbours × 31 bones per frame)
    return project_to_rotation(np.einsum("k...,k...->...", weights, rotations))


def rotation_angle(matrix) -> np.ndarray:
    """Angle of each rotation in radians."""
    trace = np.trace(np.asarray(matrix), axis1=-2, axis2=-1)
    return np.arccos(np.clip((trace - 1.0) / 2.0, -1.0, 1.0))


def angle_between(u, v) -> np.ndarray:
    """Angle in radians between vectors along the last axis (robust near 0 and π)."""
    u = np.asarray(u, dtype=float)
    v = np.asarray(v, dtype=float)
    cross = np.linalg.norm(np.cross(u, v), axis=-1)
    dot = np.sum(u * v, axis=-1)
    return np.arctan2(cross, dot)
