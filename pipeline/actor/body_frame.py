"""The body frame of a mesh or scan: which way is up, which way the actor faces, where
the floor is; the canonical frame every later step of skeleton fitting works in.

Up is the long axis of the surface (PCA), its sign the end with two separate legs; facing
is the horizontal axis of least spread, its sign the way the feet point. Both can be
overridden. Canonical: metres, +Y up, facing +Z, the actor's left on +X (ASF axes, CMU
left = actor's left), the floor at y = 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from ..core import PipelineError
from ..scan import parse_axis as parse_axis_name


def parse_axis(text) -> np.ndarray:
    """``+Y``, ``-z``, ``X`` → unit vector; a 3-vector passes through normalised."""
    if text is None:
        return None
    if isinstance(text, str):
        return parse_axis_name(text)
    v = np.asarray(text, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)) or np.linalg.norm(v) == 0:
        raise PipelineError(f"axis {text!r} is not a non-zero 3-vector")
    return v / np.linalg.norm(v)


def surface_samples(vertices, faces=None, count: int = 60000, seed: int = 0) -> np.ndarray:
    """Points spread uniformly over the surface (area-weighted), so the mesh's own vertex
    density (dense faces and hands) does not bias the measurements. Without faces the
    vertices are the samples (a scan is already a surface sampling)."""
    vertices = np.asarray(vertices, dtype=float)
    if faces is None or len(faces) == 0:
        return vertices
    faces = np.asarray(faces, dtype=np.int64)
    a = vertices[faces[:, 1]] - vertices[faces[:, 0]]
    b = vertices[faces[:, 2]] - vertices[faces[:, 0]]
    area = 0.5 * np.linalg.norm(np.cross(a, b), axis=1)
    total = area.sum()
    if not np.isfinite(total) or total <= 0:
        raise PipelineError("the mesh has no surface area (all faces degenerate)")
    rng = np.random.default_rng(seed)
    chosen = rng.choice(len(faces), count, p=area / total)
    u = rng.random((count, 2))
    flip = u.sum(axis=1) > 1
    u[flip] = 1 - u[flip]
    return vertices[faces[chosen, 0]] + a[chosen] * u[:, :1] + b[chosen] * u[:, 1:]


# --------------------------------------------------------------------------- body frame


@dataclass
class BodyFrame:
    """canonical = (p − origin) @ rotation.T : rows of ``rotation`` are left, up, front."""

    rotation: np.ndarray
    origin: np.ndarray
    up_source: str = "detected"
    front_source: str = "detected"

    def to_canonical(self, points) -> np.ndarray:
        return (np.asarray(points, dtype=float) - self.origin) @ self.rotation.T

    def from_canonical(self, points) -> np.ndarray:
        return np.asarray(points, dtype=float) @ self.rotation + self.origin


def components_2d(uv, cell, min_count=4):
    """Connected groups of 2-D points on a raster of ``cell`` (one cell of dilation closes
    the gaps of a sampled outline). Returns a label per point (−1 for tiny groups)."""
    if len(uv) == 0:
        return np.zeros(0, int), 0
    ij = np.floor(uv / cell).astype(np.int64)
    ij -= ij.min(axis=0)
    shape = ij.max(axis=0) + 1
    if shape[0] * shape[1] > 4_000_000:
        raise PipelineError("the cross-section is too large for its raster; is the scan in metres?")
    grid = np.zeros(shape, dtype=bool)
    grid[ij[:, 0], ij[:, 1]] = True
    grid = ndimage.binary_dilation(grid, iterations=1)
    labels, count = ndimage.label(grid)
    point_labels = labels[ij[:, 0], ij[:, 1]] - 1
    sizes = np.bincount(point_labels, minlength=count)
    keep = sizes >= min_count
    remap = np.full(count, -1)
    remap[keep] = np.arange(int(keep.sum()))
    return remap[point_labels], int(keep.sum())


def slab_components(points, axis, centre, thickness, cell):
    """Components of the cross-section |p·axis − centre| < thickness/2 (2-D labels)."""
    d = points @ axis - centre
    sel = np.abs(d) < thickness / 2
    q = points[sel]
    u = np.cross(axis, [1.0, 0, 0] if abs(axis[0]) < 0.9 else [0, 1.0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)
    labels, count = components_2d(np.column_stack([q @ u, q @ v]), cell)
    return q, labels, count


def detect_body_frame(points, up=None, front=None) -> BodyFrame:
    """Rotation and origin that put an upright actor into the canonical frame."""
    points = np.asarray(points, dtype=float)
    centre = points.mean(axis=0)
    x = points - centre
    evals, evecs = np.linalg.eigh(x.T @ x / len(x))
    if evals[2] <= 0 or evals[1] < 1.3 * evals[0]:
        raise PipelineError("the body has no clear front-back axis (is it a person?)")
    # Up is one of the two long axes (height, and arm span in a T-pose, compete for the
    # first); the one with two separate legs at its low end is up.
    candidates = []
    for axis in (evecs[:, 2], evecs[:, 1]):
        for sign in (1.0, -1.0):
            candidates.append((_legs_score(points, sign * axis), sign * axis))
    score, detected = max(candidates, key=lambda c: c[0])
    confident = score > 0
    if not confident:
        detected = evecs[:, 2] * _median_sign(points, evecs[:, 2])
    up_given = parse_axis(up)
    if up_given is not None:
        reference = detected if confident else evecs[:, 2]
        cos = abs(reference @ up_given) if not confident else reference @ up_given
        tilt = float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
        if tilt > 35:
            raise PipelineError(
                f"the actor is not upright along --up {up}: its feet-to-head axis "
                f"is {tilt:.0f}° away from it (lying down?); the fitter needs a "
                "standing actor"
            )
        up_vec, up_source = up_given, "given"
    else:
        nearest = int(np.argmax(np.abs(detected)))
        if nearest == 0:
            raise PipelineError(
                "the body's feet-to-head axis is horizontal (along X): the actor "
                "seems to be lying down; stand the scan up, or pass --up X if X "
                "really is up"
            )
        up_vec = detected.copy()
        snapped = np.zeros(3)
        snapped[nearest] = np.sign(detected[nearest])
        if np.degrees(np.arccos(min(1.0, abs(detected @ snapped)))) < 10:
            up_vec = snapped  # scanners are gravity aligned; PCA tilt is body asymmetry
        up_source = "detected"
    up_vec = up_vec / np.linalg.norm(up_vec)

    horizontal = x - np.outer(x @ up_vec, up_vec)
    evals_h, evecs_h = np.linalg.eigh(horizontal.T @ horizontal / len(x))
    front_given = parse_axis(front)
    if front_given is not None:
        front_vec = front_given - (front_given @ up_vec) * up_vec
        if np.linalg.norm(front_vec) < 1e-6:
            raise PipelineError(f"--front {front} is parallel to up")
        front_vec /= np.linalg.norm(front_vec)
        front_source = "given"
    else:
        # The smallest non-zero horizontal spread is front-back (eigenvalue 0 is up itself).
        order = np.argsort(evals_h)
        front_vec = evecs_h[:, order[1]]
        front_vec -= (front_vec @ up_vec) * up_vec
        front_vec /= np.linalg.norm(front_vec)
        front_vec *= _front_sign(points, up_vec, front_vec)
        front_source = "detected"
    left = np.cross(up_vec, front_vec)
    rotation = np.vstack([left, up_vec, front_vec])
    canon = (points - centre) @ rotation.T
    floor = canon[:, 1].min()
    origin = centre + rotation.T @ np.array([0.0, floor, 0.0])
    return BodyFrame(rotation, origin, up_source, front_source)


def _legs_score(points, axis) -> float:
    """How clearly the low end of ``axis`` shows two legs: cross-sections near it with two
    parts of similar size well apart (a hand's fingers are too close, a head is one part)."""
    h = points @ axis
    lo, hi = h.min(), h.max()
    length = hi - lo
    score = 0.0
    for frac in (0.06, 0.10, 0.14):
        q, labels, count = slab_components(points, axis, lo + frac * length, 0.012 * length, 0.012 * length)
        sizes = np.bincount(labels[labels >= 0], minlength=count)
        if count < 2:
            continue
        order = np.argsort(sizes)[::-1]
        a, b = order[0], order[1]
        if sizes[b] < 0.4 * sizes[a]:
            continue
        gap = np.linalg.norm(q[labels == a].mean(axis=0) - q[labels == b].mean(axis=0))
        if gap > 0.06 * length:
            score += 1.0 + gap / length
    return score


def _median_sign(points, axis) -> float:
    """Fallback for touching legs: the upper body carries more surface than the legs."""
    h = points @ axis
    return 1.0 if np.median(h) > 0.5 * (h.min() + h.max()) else -1.0


def _front_sign(points, up, front) -> float:
    """+1 if the toes point along ``front``: the foot section reaches further forward of
    the shin above it than backwards."""
    h = points @ up
    lo, hi = h.min(), h.max()
    length = hi - lo
    rel = (h - lo) / length
    feet = points[rel < 0.03]
    shins = points[(rel > 0.08) & (rel < 0.14)]
    if len(feet) < 10 or len(shins) < 10:
        return 1.0
    f = feet @ front
    s = shins @ front
    forward = np.percentile(f, 98) - np.median(s)
    backward = np.median(s) - np.percentile(f, 2)
    return 1.0 if forward >= backward else -1.0
