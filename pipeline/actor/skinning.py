"""Linear blend skinning, the report's eq. (1)–(4).

    v_t = Σ_i w_i F_i v_s,   Σ_i w_i = 1,   F_i = C_i O_i⁻¹,   C_i = L_i C_parent

C_i is bone i's world transform at frame t (rotation G_i from forward kinematics, origin at
the bone's start), O_i its transform in the pose the skin vertices v_s are given in. As in
the report, v_s is the mesh in the skeleton's rest pose (the template's T-pose), so the
same formula is what Blender's Armature modifier evaluates for an armature built from the
ASF: the two agree to float precision.

A scanned actor stands in its own bind pose, not in the rest pose; :func:`unpose` brings
its vertices to the rest pose by inverting each vertex's blended transform exactly, so
skinning with the bind pose gives the scanned mesh back.

Weights are stored dense (V, J) but skinned through their few non-zero entries per vertex
(:func:`sparse_influences`), vectorised over vertices and over frames in batches.
"""

from __future__ import annotations

import numpy as np

from ..core import PipelineError
from ..motion import Motion, Skeleton, forward_kinematics


def bone_frames(skeleton: Skeleton, motion: Motion) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Bone names (root first), world rotations (F, J, 3, 3) and origins (F, J, 3) in metres:
    the transforms C_i of eq. (2), composed down the hierarchy by forward kinematics."""
    pose = forward_kinematics(skeleton, motion)
    return pose.names, pose.rotations, pose.starts


def skinning_matrices(rotations, origins, rest_rotations, rest_origins) -> np.ndarray:
    """F_i = C_i O_i⁻¹ as affine (…, J, 3, 4): rotation G·G_restᵀ, translation
    t − G·G_restᵀ·t_rest."""
    rotations = np.asarray(rotations, dtype=float)
    origins = np.asarray(origins, dtype=float)
    linear = rotations @ np.swapaxes(rest_rotations, -1, -2)
    shift = origins - np.einsum("...jab,jb->...ja", linear, rest_origins)
    return np.concatenate([linear, shift[..., None]], axis=-1)


def sparse_influences(weights, max_influences: int | None = None):
    """(V, k) bone indices and weights of the non-zero entries of dense weights (V, J)."""
    weights = np.asarray(weights, dtype=float)
    nonzero = int((weights > 0).sum(axis=1).max()) if weights.size else 0
    k = max(1, nonzero if max_influences is None else min(nonzero, max_influences))
    index = np.argsort(-weights, axis=1)[:, :k]
    values = np.take_along_axis(weights, index, axis=1)
    return index, values


def blend(matrices, index, values) -> np.ndarray:
    """Per-vertex blended affine Σ_i w_i F_i: (F, J, 3, 4) → (F, V, 3, 4)."""
    return np.einsum("fvkab,vk->fvab", matrices[:, index], values)


def apply_affine(affine, vertices) -> np.ndarray:
    return np.einsum("...vab,vb->...va", affine[..., :3], vertices) + affine[..., 3]


def check_weights(weights, n_vertices: int, n_bones: int) -> np.ndarray:
    weights = np.asarray(weights, dtype=float)
    if weights.shape != (n_vertices, n_bones):
        raise PipelineError(f"weights have shape {weights.shape}, expected ({n_vertices}, {n_bones})")
    if not np.all(np.isfinite(weights)) or np.any(weights < 0):
        raise PipelineError("weights must be finite and non-negative")
    total = weights.sum(axis=1)
    if np.any(total <= 0):
        raise PipelineError(f"{int((total <= 0).sum())} vertices have no bone weight")
    if not np.allclose(total, 1.0, atol=1e-6):
        raise PipelineError("weights of every vertex must sum to 1 (eq. 1)")
    return weights


class LinearBlendSkin:
    """A mesh skinned to a skeleton: rest-pose vertices, weights and rest bone frames.

    ``deform(rotations, origins)`` gives the vertices (F, V, 3) for bone frames (F, J, 3, 3)
    and (F, J, 3) in ``bone_names`` order.
    """

    def __init__(self, rest_vertices, weights, bone_names, rest_rotations, rest_origins, batch_frames: int = 64):
        self.rest_vertices = np.asarray(rest_vertices, dtype=float)
        self.bone_names = list(bone_names)
        self.weights = check_weights(weights, len(self.rest_vertices), len(self.bone_names))
        self.rest_rotations = np.asarray(rest_rotations, dtype=float)
        self.rest_origins = np.asarray(rest_origins, dtype=float)
        self.batch_frames = int(batch_frames)
        # v_t = Σ_i w_i F_i v_s = Σ_c Σ_i (w_i v_s[c]) F_i[:, c] with v_s homogeneous: per-vertex
        # factors (V, 4J') times the stacked bone matrices (4J', 3F) of many frames is one
        # BLAS product (J' = bones that carry weight).
        self._bones = np.nonzero(self.weights.any(axis=0))[0]
        rest = np.concatenate([self.rest_vertices, np.ones((len(self.rest_vertices), 1))], axis=1)
        w = self.weights[:, self._bones]
        self._factors = np.concatenate([w * rest[:, c : c + 1] for c in range(4)], axis=1)

    def deform(self, rotations, origins, transform=None, offsets=None) -> np.ndarray:
        """Vertices (F, V, 3); ``transform`` (3, 3) and ``offsets`` (F, 3) map the result
        (e.g. ASF → world plus each frame's placement) inside the same product, which is
        exact because the weights of a vertex sum to one."""
        rotations = np.asarray(rotations, dtype=float)
        origins = np.asarray(origins, dtype=float)
        if rotations.ndim == 3:
            rotations, origins = rotations[None], origins[None]
        n = len(rotations)
        out = np.empty((n, len(self.rest_vertices), 3))
        for start in range(0, n, self.batch_frames):
            sl = slice(start, min(start + self.batch_frames, n))
            m = skinning_matrices(rotations[sl], origins[sl], self.rest_rotations, self.rest_origins)[
                :, self._bones
            ]  # (f, J', 3, 4)
            if transform is not None:
                m = np.einsum("ab,fjbc->fjac", np.asarray(transform, dtype=float), m)
            if offsets is not None:
                m[..., 3] += np.asarray(offsets, dtype=float)[sl][:, None, :]
            k = len(m)
            stacked = m.transpose(3, 1, 0, 2).reshape(4 * len(self._bones), 3 * k)
            out[sl] = (self._factors @ stacked).reshape(-1, k, 3).transpose(1, 0, 2)
        return out


def unpose(bind_vertices, weights, bind_rotations, bind_origins, rest_rotations, rest_origins):
    """Rest-pose vertices whose skinning with the bind pose is exactly ``bind_vertices``.

    Each vertex's blended transform M_v = Σ_i w_i F_i (bind relative to rest) is inverted.
    Returns (rest vertices, number of vertices whose blend was too degenerate to invert
    and used their main bone instead)."""
    bind_vertices = np.asarray(bind_vertices, dtype=float)
    index, values = sparse_influences(weights)
    f = skinning_matrices(
        np.asarray(bind_rotations)[None], np.asarray(bind_origins)[None], rest_rotations, rest_origins
    )
    m = blend(f, index, values)[0]  # (V, 3, 4)
    linear, shift = m[:, :, :3], m[:, :, 3]
    det = np.linalg.det(linear)
    bad = np.abs(det) < 0.05
    if np.any(bad):
        main = f[0, index[bad, 0]]
        linear[bad], shift[bad] = main[:, :, :3], main[:, :, 3]
    rest = np.linalg.solve(linear, (bind_vertices - shift)[..., None])[..., 0]
    return rest, int(bad.sum())
