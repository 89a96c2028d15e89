"""Automatic skin weights: the envelope method of the report (§3.4, Fig. 7).

Each bone gets two closed surfaces around it, here capsules (all points within a radius
of the bone segment): a vertex inside the inner one has weight 1 for that bone, outside
the outer one 0, and in between a smooth (smoothstep) fall-off. The radii come from the
local cross-section: the spread of the vertices nearest to the bone. Weights are then
normalised so they sum to 1 (eq. 1).

Two guards make the capsules safe on a whole body, where a thick bone's outer capsule
reaches other limbs (the inner thigh of the other leg, the chest beside the upper arm):
a vertex only takes weight from the bone nearest to it and that bone's neighbours in the
hierarchy (parent, children, siblings), and a vertex outside every capsule falls back to
its nearest bone, so every vertex is weighted. Influences are finally limited to the
few largest per vertex (as real-time skinning does), identically for the pipeline and
for Blender.

Blender's bone heat (``ARMATURE_AUTO``) is the other method; it runs in a Blender child
process (``blender_addon.actor_blender.heat_weights``) and falls back to envelopes where
it fails (see :func:`heat_failures`).
"""

from __future__ import annotations

import numpy as np

from ..core import PipelineError

MAX_INFLUENCES = 4
MIN_WEIGHT = 0.01


def segment_distances(points, starts, ends) -> np.ndarray:
    """Distance (V, J) from each point to each segment start→end."""
    points = np.asarray(points, dtype=float)
    ab = ends - starts  # (J, 3)
    denom = np.maximum(np.einsum("ja,ja->j", ab, ab), 1e-18)
    rel = points[:, None, :] - starts[None]  # (V, J, 3)
    t = np.clip(np.einsum("vja,ja->vj", rel, ab) / denom, 0.0, 1.0)
    closest = starts[None] + t[..., None] * ab[None]
    return np.linalg.norm(points[:, None, :] - closest, axis=-1)


def _smoothstep(t):
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def bone_neighbours(names, parents) -> np.ndarray:
    """(J, J) True where bones are the same, parent/child, or siblings."""
    index = {n: i for i, n in enumerate(names)}
    n = len(names)
    near = np.eye(n, dtype=bool)
    for i, name in enumerate(names):
        p = parents.get(name)
        if p in index:
            near[i, index[p]] = near[index[p], i] = True
    for i, a in enumerate(names):
        for j, b in enumerate(names):
            if parents.get(a) is not None and parents.get(a) == parents.get(b):
                near[i, j] = True
    return near


def limit_influences(weights, max_influences: int = MAX_INFLUENCES, min_weight: float = MIN_WEIGHT):
    """Keep the largest ``max_influences`` weights of each vertex that are ≥ ``min_weight``
    (always at least the largest), renormalised to sum 1."""
    weights = np.asarray(weights, dtype=float).copy()
    if weights.ndim != 2 or weights.shape[1] == 0:
        raise PipelineError(f"weights must be (vertices, bones), got {weights.shape}")
    total = weights.sum(axis=1, keepdims=True)
    if np.any(total <= 0):
        raise PipelineError(f"{int((total <= 0).sum())} vertices have no bone weight")
    weights /= total
    k = min(max_influences, weights.shape[1])
    order = np.argsort(-weights, axis=1)
    keep = np.zeros_like(weights, dtype=bool)
    np.put_along_axis(keep, order[:, :k], True, axis=1)
    keep &= weights >= min_weight
    keep[np.arange(len(weights)), order[:, 0]] = True
    weights[~keep] = 0.0
    return weights / weights.sum(axis=1, keepdims=True)


def envelope_weights(
    vertices,
    starts,
    ends,
    names,
    parents,
    inner: float = 1.0,
    outer: float = 1.7,
    deforming=None,
    max_influences: int = MAX_INFLUENCES,
    chunk: int = 20000,
) -> np.ndarray:
    """Envelope weights (V, J) for bones given by segment ``starts``/``ends`` (J, 3) in the
    mesh's pose. ``inner``/``outer`` scale each bone's cross-section radius to its inner and
    outer capsule. ``deforming`` (J,) masks the bones that may take weight (default: every
    bone of non-zero length)."""
    vertices = np.asarray(vertices, dtype=float)
    starts = np.asarray(starts, dtype=float)
    ends = np.asarray(ends, dtype=float)
    if not 0 < inner < outer:
        raise PipelineError(f"envelope radii need 0 < inner < outer, got {inner}, {outer}")
    lengths = np.linalg.norm(ends - starts, axis=1)
    if deforming is None:
        deforming = lengths > 1e-6
    deforming = np.asarray(deforming, dtype=bool)
    if not deforming.any():
        raise PipelineError("the skeleton has no bone that can carry skin weights")
    cols = np.flatnonzero(deforming)
    near = bone_neighbours(names, parents)[np.ix_(cols, cols)]
    n = len(vertices)
    dist = np.empty((n, len(cols)))
    for a in range(0, n, chunk):
        dist[a : a + chunk] = segment_distances(vertices[a : a + chunk], starts[cols], ends[cols])
    nearest = np.argmin(dist, axis=1)
    # Cross-section radius: the spread of the vertices this bone is nearest to.
    radius = np.empty(len(cols))
    for j in range(len(cols)):
        own = dist[nearest == j, j]
        radius[j] = np.percentile(own, 75) if len(own) >= 3 else np.nan
    fallback = np.nanmedian(radius) if np.any(np.isfinite(radius)) else 0.05
    radius = np.where(np.isfinite(radius), radius, np.minimum(fallback, 0.5 * lengths[cols] + 1e-3))
    radius = np.maximum(radius, 1e-3)
    r_in, r_out = inner * radius, outer * radius
    w = 1.0 - _smoothstep((dist - r_in) / (r_out - r_in))
    w *= near[nearest]  # only the nearest bone and its neighbours
    empty = w.sum(axis=1) <= 0
    w[empty, nearest[empty]] = 1.0
    full = np.zeros((n, len(names)))
    full[:, cols] = w
    return limit_influences(full, max_influences)


def heat_failures(weights, names, deforming) -> tuple[np.ndarray, list[str]]:
    """Where bone heat failed: vertices with (almost) no total weight, and deforming bones
    whose vertex group came back empty (Blender's symptom on a non-manifold scan)."""
    weights = np.asarray(weights, dtype=float)
    unweighted = weights.sum(axis=1) < 1e-6
    empty = [n for n, d, col in zip(names, deforming, weights.T) if d and not np.any(col > 1e-6)]
    return unweighted, empty


def merge_heat_with_envelope(heat, envelope, names, deforming):
    """Bone-heat weights with the envelope's where heat failed; (weights, report)."""
    heat = np.asarray(heat, dtype=float)
    unweighted, empty = heat_failures(heat, names, deforming)
    report = {"unweighted_vertices": int(unweighted.sum()), "empty_groups": empty, "fallback": "none"}
    if empty and len(empty) > 0.25 * int(np.sum(deforming)):
        report["fallback"] = "envelope (bone heat left most vertex groups empty)"
        return limit_influences(envelope), report
    merged = heat.copy()
    if unweighted.any() or empty:
        # Vertices of empty groups' regions and unweighted vertices take envelope weights.
        cols = [names.index(n) for n in empty]
        patch = unweighted | np.isin(np.argmax(envelope, axis=1), cols)
        merged[patch] = envelope[patch]
        report["fallback"] = f"envelope on {int(patch.sum())} vertices"
    return limit_influences(merged), report
