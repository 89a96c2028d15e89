"""Fit a CMU-style skeleton inside an actor's mesh or scan from the geometry alone.

A real scan carries no landmarks, so joint centres come from the shape of the body of an
actor standing roughly upright in a T- or A-pose:

* **Body frame.** Up is the long axis of the surface (PCA), its sign the end with two
  separate legs; facing is the horizontal axis of least spread, its sign the way the feet
  point. Both can be overridden. Everything below works in the canonical frame: metres,
  +Y up, facing +Z, the actor's left on +X (ASF axes, CMU left = actor's left), the floor
  at y = 0.
* **Legs and trunk** come from horizontal cross-sections: the two leg sections are
  tracked upwards until they merge at the crotch; the ankle is where the section starts
  to grow into the foot; the neck is the narrowest section below the head and its base
  where the section doubles into the shoulders.
* **Arms** are traced from the fingertip inwards with cross-sections perpendicular to the
  arm's own centre line, so a T-pose and an A-pose are handled alike; the wrist is the
  narrowest section behind the hand, the elbow the bend of the centre line and the
  shoulder the point of the upper-arm axis nearest to a trunk-based estimate.
* Joints that cross-sections do not show (the hip centre inside the pelvis, the knee
  along a straight leg, the skull base) use proportions between measured landmarks (the
  crotch, the ankles, the neck base, the crown), so non-uniform scaling and longer limbs
  carry over.

:func:`fit_skeleton` then turns joint positions into an actor skeleton that keeps the
template's hierarchy, DOFs, axes and rest directions (its T-pose rest), with fitted bone
lengths, plus a one-frame bind motion whose FK lands on the joints. Keeping the rest
directions is what lets any take of the template play on the actor unchanged (in Blender,
an Action's pose-bone rotations are relative to the rest frames). A 3-DOF bone's twist is
chosen so that its hinge child (elbow, knee) can bend exactly into the mesh's pose; a bone
whose DOFs still cannot reach (CMU's twist-only wrist against a bent hand) keeps its best
angles, its end misses by a little, which is reported, and its children aim from there.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage
from scipy.optimize import minimize_scalar
from scipy.spatial import cKDTree

from .acclaim import ROTATION_DOFS, TRANSLATION_DOFS, Motion, Skeleton
from .errors import PipelineError
from .kinematics import axis_matrix, forward_kinematics
from .rotations import angle_between, axis_rotation, euler_to_matrix, matrix_to_euler

MIN_POINTS = 500
REQUIRED_BONES = ("lfemur", "ltibia", "rfemur", "rtibia", "lhumerus", "lradius", "rhumerus", "rradius")
LANDMARKS = ("lhip", "lknee", "lankle", "rhip", "rknee", "rankle", "lshoulder", "lelbow", "lwrist",
             "rshoulder", "relbow", "rwrist", "neck", "head")

# Proportions between measured landmarks for joints the surface does not show. They are
# ratios of body segments (not absolute sizes), so they follow a taller, wider or
# longer-legged actor. Values from adult anthropometry (hip centre about a quarter of the
# way from the crotch to the neck base, knee halfway between hip and ankle, skull base a
# little below mid-way from neck base to crown, shoulder centre about an eighth of the
# trunk below the neck base and a fifth wider than the chest).
HIP_ABOVE_CROTCH = 0.19  # × (neck base − crotch)
HIP_DEPTH = 0.45  # hip centre: fraction of the pelvis depth from the back
HIP_LATERAL = 0.88  # × lateral offset of the thigh section just below the crotch
KNEE_FRACTION = 0.505  # from ankle to hip
HEAD_FRACTION = 0.42  # from neck base to crown
HEAD_DEPTH = 0.35  # skull base: fraction of the head depth from the back
SHOULDER_BELOW_NECK = 0.137  # × (neck base − crotch)
SHOULDER_WIDTH = 1.22  # × chest half width
CHEST_HEIGHT = 0.55  # fraction from crotch to neck base where the chest is measured
ANKLE_DEPTH_RATIO = 1.45  # the ankle is where the section depth reaches this × the shin's
NECK_WIDTH_RATIO = 2.0  # the neck base is where the section width reaches this × the neck's
TWIST_COST = 0.05  # radians of child residual one radian of extra twist is worth


def parse_axis(text) -> np.ndarray:
    """``+Y``, ``-z``, ``X`` → unit vector; a 3-vector passes through normalised."""
    if text is None:
        return None
    if isinstance(text, str):
        from .scan_simulator import parse_axis as parse_axis_name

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


def _components_2d(uv, cell, min_count=4):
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


def _slab_components(points, axis, centre, thickness, cell):
    """Components of the cross-section |p·axis − centre| < thickness/2 (2-D labels)."""
    d = points @ axis - centre
    sel = np.abs(d) < thickness / 2
    q = points[sel]
    u = np.cross(axis, [1.0, 0, 0] if abs(axis[0]) < 0.9 else [0, 1.0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)
    labels, count = _components_2d(np.column_stack([q @ u, q @ v]), cell)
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
            raise PipelineError(f"the actor is not upright along --up {up}: its feet-to-head axis "
                                f"is {tilt:.0f}° away from it (lying down?); the fitter needs a "
                                "standing actor")
        up_vec, up_source = up_given, "given"
    else:
        nearest = int(np.argmax(np.abs(detected)))
        if nearest == 0:
            raise PipelineError("the body's feet-to-head axis is horizontal (along X): the actor "
                                "seems to be lying down; stand the scan up, or pass --up X if X "
                                "really is up")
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
        q, labels, count = _slab_components(points, axis, lo + frac * length,
                                            0.012 * length, 0.012 * length)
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


# --------------------------------------------------------------------------- joint finding

@dataclass
class _Section:
    centre: np.ndarray
    radius: float
    extent: float
    count: int


def _section(points, tree, position, direction, thickness, reach, cell) -> _Section | None:
    """The cross-section part nearest ``position`` of the plane through it normal to
    ``direction``, limited to a ball of radius ``reach``."""
    idx = tree.query_ball_point(position, reach)
    if len(idx) < 4:
        return None
    q = points[idx]
    d = (q - position) @ direction
    q = q[np.abs(d) < thickness / 2]
    if len(q) < 4:
        return None
    u = np.cross(direction, [1.0, 0, 0] if abs(direction[0]) < 0.9 else [0, 1.0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(direction, u)
    uv = np.column_stack([(q - position) @ u, (q - position) @ v])
    labels, count = _components_2d(uv, cell)
    best, best_d = -1, np.inf
    for k in range(count):
        m = labels == k
        dist = np.min(np.linalg.norm(uv[m], axis=1))
        if dist < best_d:
            best, best_d = k, dist
    if best < 0:
        return None
    m = labels == best
    c2 = uv[m].mean(axis=0)
    radius = float(np.linalg.norm(uv[m] - c2, axis=1).mean())
    extent = float(np.ptp(uv[m], axis=0).max())
    return _Section(position + c2[0] * u + c2[1] * v, radius, extent, int(m.sum()))


def _fit_line(points):
    c = points.mean(axis=0)
    if len(points) < 2:
        return c, np.array([0.0, 1.0, 0.0])
    d = np.linalg.svd(points - c)[2][0]
    return c, d


def _line_intersection(o1, d1, o2, d2, fallback):
    """Midpoint of the closest points of two lines (``fallback`` if nearly parallel)."""
    w = o1 - o2
    a, b, c = d1 @ d1, d1 @ d2, d2 @ d2
    denom = a * c - b * b
    if denom < 1e-6:
        return fallback
    s = (b * (d2 @ w) - c * (d1 @ w)) / denom
    t = (a * (d2 @ w) - b * (d1 @ w)) / denom
    return 0.5 * (o1 + s * d1 + o2 + t * d2)


def _closest_on_line(point, origin, direction):
    return origin + ((point - origin) @ direction) * direction


@dataclass
class _HorizontalSlices:
    heights: np.ndarray
    slices: list  # per height: (points (n, 3), labels, count)


class JointFinder:
    """Joint centres of an upright actor from surface points in the canonical frame.

    ``fit(points)`` with points (n, 3) canonical (metres, Y up, facing +Z, floor y = 0)
    sets ``joints_`` (landmark name → position), ``chains_`` (diagnostics) and
    ``height_``.
    """

    def __init__(self, slice_step: float = 0.01):
        self.slice_step = slice_step

    # ----------------------------------------------------------------- helpers
    def _horizontal(self, points, height_frac):
        key = round(float(height_frac), 4)
        if key not in self._cache:
            H = self.height_
            self._cache[key] = _slab_components(points, np.array([0.0, 1.0, 0.0]), key * H,
                                                0.012 * H, 0.012 * H)
        return self._cache[key]

    def _component_near(self, points, height_frac, xz, max_dist):
        q, labels, count = self._horizontal(points, height_frac)
        best, best_d = None, max_dist
        for k in range(count):
            part = q[labels == k]
            c = part.mean(axis=0)
            d = np.hypot(c[0] - xz[0], c[2] - xz[1])
            if d < best_d:
                best, best_d = part, d
        return best

    # ----------------------------------------------------------------- fit
    def fit(self, points):
        points = np.asarray(points, dtype=float)
        self._cache = {}
        H = float(points[:, 1].max() - points[:, 1].min())
        if not np.isfinite(H) or H < 0.3:
            raise PipelineError(f"the body is only {H:.2f} m tall; the fitter needs a full-size "
                                "actor in metres")
        self.height_ = H
        self._tree = cKDTree(points)
        joints, chains = {}, {}
        legs = self._legs(points)
        crotch = legs["crotch"]
        mid_x = 0.5 * (legs["l"]["crotch_xz"][0] + legs["r"]["crotch_xz"][0])
        neck, head, crown, neck_info = self._neck_head(points, mid_x)
        trunk = neck[1] - crotch
        if trunk < 0.15 * H:
            raise PipelineError("could not separate the trunk: the neck base is found barely above "
                                "the crotch; is the actor standing upright?")
        hip_y = crotch + HIP_ABOVE_CROTCH * trunk
        torso_at_hip = self._component_near(points, hip_y / H, (mid_x, legs["mid_z"]), 0.2 * H)
        if torso_at_hip is not None:
            hip_z = torso_at_hip[:, 2].min() + HIP_DEPTH * np.ptp(torso_at_hip[:, 2])
        else:
            hip_z = legs["mid_z"]
        for side, sign in (("l", 1.0), ("r", -1.0)):
            leg = legs[side]
            offset = leg["crotch_xz"][0] - mid_x
            if sign * offset <= 0:
                raise PipelineError("the legs are crossed or the facing direction is wrong; "
                                    "pass --front")
            hip = np.array([mid_x + HIP_LATERAL * offset, hip_y, hip_z])
            ankle = leg["ankle"]
            knee_y = ankle[1] + KNEE_FRACTION * (hip[1] - ankle[1])
            knee_xz = leg["centre_at"](knee_y)
            knee = np.array([knee_xz[0], knee_y, knee_xz[1]])
            joints[f"{side}hip"], joints[f"{side}knee"], joints[f"{side}ankle"] = hip, knee, ankle
            joints[f"{side}ball"], joints[f"{side}toe"] = leg["ball"], leg["toe"]
        joints["neck"], joints["head"], joints["crown"] = neck, head, crown
        chest_y = crotch + CHEST_HEIGHT * trunk
        chest = self._component_near(points, chest_y / H, (mid_x, neck[2]), 0.2 * H)
        if chest is None:
            raise PipelineError("no chest cross-section found between the crotch and the neck")
        chest_half = 0.5 * np.ptp(chest[:, 0])
        chest_z = chest[:, 2].mean()
        shoulder_y = neck[1] - SHOULDER_BELOW_NECK * trunk
        for side, sign in (("l", 1.0), ("r", -1.0)):
            guess = np.array([mid_x + sign * SHOULDER_WIDTH * chest_half, shoulder_y, chest_z])
            arm = self._arm(points, sign, guess, crotch)
            shoulder = arm["shoulder"]
            # The arm's axis fixes the shoulder across and up; front-back it is the middle
            # of the trunk at that height (the axis curves back towards the armpit).
            trunk_slice = self._component_near(points, shoulder[1] / H, (mid_x, chest_z), 0.2 * H)
            if trunk_slice is not None:
                central = trunk_slice[np.abs(trunk_slice[:, 0] - mid_x) < 0.2 * H]
                shoulder = np.array([shoulder[0], shoulder[1], central[:, 2].mean()])
            joints[f"{side}shoulder"] = shoulder
            joints[f"{side}elbow"] = arm["elbow"]
            joints[f"{side}wrist"] = arm["wrist"]
            joints[f"{side}fingertip"] = arm["tip"]
            chains[f"{side}arm"] = arm
        hips_mid = 0.5 * (joints["lhip"] + joints["rhip"])
        # The spine as a curve from the hips to the neck base, at the same depth fraction
        # as the hips, so spine bones placed on it do not zigzag.
        curve = []
        for t in np.linspace(0.0, 1.0, 9):
            y = hips_mid[1] + t * (neck[1] - hips_mid[1])
            part = self._component_near(points, y / H, (mid_x, chest_z), 0.2 * H)
            if part is not None:
                part = part[np.abs(part[:, 0] - mid_x) < chest_half]
            if part is None or len(part) < 10:
                continue
            curve.append((y, part[:, 2].min() + HIP_DEPTH * np.ptp(part[:, 2])))
        curve = np.array(curve) if curve else np.array([[hips_mid[1], hips_mid[2]]])
        if len(curve) >= 3:
            curve[1:-1, 1] = np.convolve(curve[:, 1], np.ones(3) / 3, mode="valid")
        self.spine_curve_ = curve
        for name, frac in (("spine1", 1 / 3), ("spine2", 2 / 3)):
            y = hips_mid[1] + frac * (neck[1] - hips_mid[1])
            joints[name] = np.array([mid_x, y, np.interp(y, curve[:, 0], curve[:, 1])])
        self.joints_ = joints
        self.chains_ = chains
        self.info_ = {"height_m": H, "crotch_m": crotch, "neck_width_m": neck_info["width"],
                      "chest_half_width_m": float(chest_half), "bend_deg": {
                          side: chains[f"{side}arm"]["bend_deg"] for side in "lr"}}
        return self

    # ----------------------------------------------------------------- legs
    def _legs(self, points):
        H = self.height_
        step = self.slice_step
        start = 0.12
        q, labels, count = self._horizontal(points, start)
        parts = sorted((q[labels == k] for k in range(count)), key=len, reverse=True)
        if len(parts) < 2 or len(parts[1]) < 0.3 * len(parts[0]):
            raise PipelineError("could not find two separate legs above the feet; the actor must "
                                "stand with the feet apart, upright (see --up)")
        a, b = parts[0].mean(axis=0), parts[1].mean(axis=0)
        tracks = {"l": [], "r": []}
        first = {"l": a if a[0] > b[0] else b, "r": b if a[0] > b[0] else a}
        prev = {s: np.array([first[s][0], first[s][2]]) for s in "lr"}
        reach = 0.08 * H
        size = {s: len(parts[0]) for s in "lr"}
        misses = 0
        crotch = None
        h = start
        while h < 0.75:
            q, labels, count = self._horizontal(points, h)
            sizes = np.bincount(labels[labels >= 0], minlength=count)
            cents = [q[labels == k].mean(axis=0) for k in range(count)]
            chosen = {}
            for s in "lr":
                # a sparse scan breaks a section into fragments: only sizeable parts count
                dists = [np.hypot(c[0] - prev[s][0], c[2] - prev[s][1]) if sizes[k] >= 0.3 * size[s]
                         else np.inf for k, c in enumerate(cents)]
                k = int(np.argmin(dists)) if dists else -1
                if k >= 0 and dists[k] <= reach:
                    chosen[s] = k
            if len(chosen) < 2:
                misses += 1
                if misses > 4:
                    side = "left" if "l" not in chosen else "right"
                    raise PipelineError(f"lost the {side} leg at {h * H:.2f} m while tracing it "
                                        "upwards (is the actor upright, see --up?)")
                h = round(h + step, 4)
                continue
            misses = 0
            if chosen["l"] == chosen["r"]:
                crotch = (h - 0.5 * step) * H
                break
            for s in "lr":
                part = q[labels == chosen[s]]
                c = part.mean(axis=0)
                tracks[s].append((h * H, c[0], c[2], np.ptp(part[:, 0]), np.ptp(part[:, 2])))
                prev[s] = np.array([c[0], c[2]])
                size[s] = len(part)
            h = round(h + step, 4)
        if crotch is None or len(tracks["l"]) < 5:
            raise PipelineError("the legs never join into a trunk (no crotch found); "
                                "is the actor upright (see --up)?")
        down = {}
        for s in "lr":
            rows = []
            p = np.array(tracks[s][0][1:3])
            h = round(start - step, 4)
            while h > 0.005:
                part = self._component_near(points, h, p, reach)
                if part is None:
                    break
                c = part.mean(axis=0)
                rows.append((h * H, c[0], c[2], np.ptp(part[:, 0]), np.ptp(part[:, 2])))
                p = np.array([c[0], c[2]])
                h = round(h - step, 4)
            down[s] = rows[::-1]
        mid_z = np.mean([tracks[s][-1][2] for s in "lr"])
        mid_x = np.mean([tracks[s][-1][1] for s in "lr"])
        # The slices merge where the inner thighs come within a raster cell of each other,
        # a little below the crotch itself: the lowest surface point on the midline is it.
        column = points[(np.abs(points[:, 0] - mid_x) < 0.01 * H)
                        & (np.abs(points[:, 2] - mid_z) < 0.08 * H)
                        & (points[:, 1] > crotch - 0.05 * H) & (points[:, 1] < crotch + 0.1 * H)]
        if len(column) >= 5:
            crotch = float(np.percentile(column[:, 1], 1))
        out = {"crotch": crotch, "mid_z": mid_z}
        for s in "lr":
            rows = np.array(down[s] + tracks[s])  # heights ascending
            out[s] = self._leg_landmarks(points, rows, s)
            last = np.array(tracks[s][-2:])[:, 1:3].mean(axis=0)
            out[s]["crotch_xz"] = last
        return out

    def _leg_landmarks(self, points, rows, side):
        H = self.height_
        hts, cx, cz, width, depth = rows.T

        def centre_at(y):
            return np.array([np.interp(y, hts, cx), np.interp(y, hts, cz)])

        shin = (hts > 0.05 * H) & (hts < 0.16 * H)
        if not np.any(shin):
            raise PipelineError("the legs are too short to measure the ankles")
        k_min = np.flatnonzero(shin)[np.argmin(depth[shin])]
        limit = ANKLE_DEPTH_RATIO * depth[k_min]
        ankle_y = hts[0]
        for k in range(k_min, -1, -1):
            if depth[k] >= limit:
                # linear crossing between k and k + 1
                d0, d1 = depth[k], depth[k + 1]
                t = (limit - d1) / (d0 - d1) if d0 != d1 else 0.0
                ankle_y = hts[k + 1] + t * (hts[k] - hts[k + 1])
                break
        ankle_y = float(np.clip(ankle_y, 0.02 * H, 0.08 * H))
        axz = centre_at(ankle_y + 0.03 * H)
        ankle = np.array([axz[0], ankle_y, axz[1]])
        near = points[(points[:, 1] < ankle_y + 0.01 * H)
                      & (np.hypot(points[:, 0] - axz[0], points[:, 2] - axz[1]) < 0.2 * H)]
        near = near[np.abs(near[:, 0] - axz[0]) < 0.06 * H]
        if len(near) < 10:
            raise PipelineError(f"no foot found under the {'left' if side == 'l' else 'right'} ankle")
        tip = near[np.argmax(near[:, 2])]
        toe = np.array([tip[0], min(tip[1], 0.02 * H), tip[2]])
        ball_xz = axz + (2.0 / 3.0) * (np.array([toe[0], toe[2]]) - axz)
        ball = np.array([ball_xz[0], 0.025 * H, ball_xz[1]])
        return {"ankle": ankle, "ball": ball, "toe": toe, "centre_at": centre_at}

    # ----------------------------------------------------------------- neck and head
    def _neck_head(self, points, mid_x):
        H = self.height_
        top = points[np.argmax(points[:, 1])]
        crown = np.array([mid_x, top[1], top[2]])
        rows = []
        h = 0.97
        xz = (mid_x, top[2])
        while h > 0.70:
            part = self._component_near(points, h, xz, 0.15 * H)
            if part is None:
                break
            c = part.mean(axis=0)
            rows.append((h * H, np.ptp(part[:, 0]), c[2], part[:, 2].min(), np.ptp(part[:, 2])))
            xz = (mid_x, c[2])
            h = round(h - self.slice_step, 4)
        rows = np.array(rows)
        if len(rows) < 10:
            raise PipelineError("could not follow the head and neck downwards from the crown")
        hts, width = rows[:, 0], rows[:, 1]
        window = (hts > 0.78 * H) & (hts < 0.95 * H)
        k_neck = np.flatnonzero(window)[np.argmin(width[window])]
        w_neck = width[k_neck]
        neck_y = None
        for k in range(k_neck, len(rows)):  # rows descend in height
            if width[k] >= NECK_WIDTH_RATIO * w_neck:
                w0, w1 = width[k - 1], width[k]
                t = (NECK_WIDTH_RATIO * w_neck - w0) / (w1 - w0) if w1 != w0 else 0.0
                neck_y = hts[k - 1] + t * (hts[k] - hts[k - 1])
                break
        if neck_y is None:
            raise PipelineError("no shoulders found below the neck")
        neck_z = float(np.interp(neck_y, hts[::-1], rows[::-1, 2]))
        neck = np.array([mid_x, neck_y, neck_z])
        head_y = neck_y + HEAD_FRACTION * (crown[1] - neck_y)
        back = float(np.interp(head_y, hts[::-1], rows[::-1, 3]))
        depth = float(np.interp(head_y, hts[::-1], rows[::-1, 4]))
        head = np.array([mid_x, head_y, back + HEAD_DEPTH * depth])
        return neck, head, crown, {"width": float(w_neck)}

    # ----------------------------------------------------------------- arms
    def _arm(self, points, sign, shoulder_guess, crotch):
        H = self.height_
        tree = self._tree
        upper = points[points[:, 1] > crotch]
        tip = upper[np.argmax(sign * upper[:, 0])]
        if sign * (tip[0] - shoulder_guess[0]) < 0.1 * H:
            raise PipelineError(f"the {'left' if sign > 0 else 'right'} arm does not reach out from "
                                "the body; the fitter needs a T- or A-pose with the arms away from it")
        direction = shoulder_guess - tip
        direction /= np.linalg.norm(direction)
        step = 0.008 * H
        position = tip.copy()
        sections, arc = [], []
        travelled = 0.0
        while travelled < 0.6 * H:
            position = position + direction * step
            travelled += step
            sec = _section(points, tree, position, direction, 0.008 * H, 0.12 * H, 0.012 * H)
            if sec is None:
                break
            if len(sections) > 25:
                recent_r = np.median([s.radius for s in sections[-10:]])
                recent_e = np.median([s.extent for s in sections[-10:]])
                if sec.radius > 1.6 * recent_r or sec.extent > 2.0 * recent_e:
                    break  # the section has reached the trunk: the armpit
            sections.append(sec)
            arc.append(travelled)
            cs = np.array([s.centre for s in sections[-8:]])
            if len(cs) >= 4:
                _, d = _fit_line(cs)
                if d @ direction < 0:
                    d = -d
                direction = 0.5 * direction + 0.5 * d
                direction /= np.linalg.norm(direction)
            position = sec.centre
        if len(sections) < 30:
            raise PipelineError(f"could not trace the {'left' if sign > 0 else 'right'} arm from the "
                                "hand to the shoulder")
        centres = np.array([s.centre for s in sections])
        radii = np.array([s.radius for s in sections])
        arc = np.array(arc)
        smooth = np.convolve(radii, np.ones(3) / 3, mode="same")
        window = np.flatnonzero((arc > 0.05 * H) & (arc < 0.16 * H))
        if len(window) == 0:
            raise PipelineError("the arm is too short to find the wrist")
        k_wrist = int(window[np.argmin(smooth[window])])
        wrist = centres[k_wrist]
        end = len(centres) - 3
        # Elbow: breakpoint of a two-line fit of the centre line from the wrist to the armpit.
        best = (np.inf, None)
        for k in range(k_wrist + 5, end - 5):
            r1 = self._line_residual(centres[k_wrist:k + 1])
            r2 = self._line_residual(centres[k:end])
            if r1 + r2 < best[0]:
                best = (r1 + r2, k)
        k_elbow = best[1]
        o1, d1 = _fit_line(centres[k_wrist:k_elbow + 1])
        o2, d2 = _fit_line(centres[k_elbow:end])
        if d2 @ (centres[end - 1] - centres[k_elbow]) < 0:
            d2 = -d2
        if d1 @ (centres[k_elbow] - centres[k_wrist]) < 0:
            d1 = -d1
        bend = float(np.degrees(np.arccos(np.clip(d1 @ d2, -1, 1))))
        if bend > 12:
            # The joint sits where the two axes meet, on the outer side of the rounded bend
            # that the section centres cut across.
            elbow = _line_intersection(o1, d1, o2, d2, fallback=centres[k_elbow])
            upper_origin, upper_dir = o2, d2
            shoulder = _closest_on_line(shoulder_guess, upper_origin, upper_dir)
        else:  # a straight arm has no bend to show the elbow: use the proportion
            o, d = _fit_line(centres[k_wrist:end])
            if d @ (centres[end - 1] - wrist) < 0:
                d = -d
            shoulder = _closest_on_line(shoulder_guess, o, d)
            elbow = wrist + 0.5 * (shoulder - wrist)
        return {"tip": tip, "wrist": wrist, "elbow": elbow, "shoulder": shoulder,
                "bend_deg": bend, "centres": centres, "radii": radii}

    @staticmethod
    def _line_residual(points):
        if len(points) < 2:
            return 0.0
        c = points - points.mean(axis=0)
        s = np.linalg.svd(c, compute_uv=False)
        return float(np.sum(s[1:] ** 2))


# --------------------------------------------------------------------------- skeleton

@dataclass
class FitResult:
    skeleton: Skeleton
    bind: Motion
    targets: dict  # bone name → end position (metres, canonical)
    residuals: dict = field(default_factory=dict)  # bone → {"deg", "mm"} its DOFs could not reach


def _path_to(skeleton: Skeleton, name: str) -> list[str]:
    parents = skeleton.parents
    path = [name]
    while path[-1] in parents and parents[path[-1]] != "root":
        path.append(parents[path[-1]])
    return path[::-1]


def _longest_chain(skeleton: Skeleton, start: str) -> list[str]:
    """Bones below ``start`` along the longest (by template length) path to a leaf."""
    kids = skeleton.children.get(start, [])
    if not kids:
        return []
    best = []
    best_len = -1.0
    for kid in kids:
        chain = [kid] + _longest_chain(skeleton, kid)
        length = sum(skeleton.bones[b].length for b in chain)
        if length > best_len:
            best, best_len = chain, length
    return best


def _split_chain(skeleton, chain, start, end, targets):
    """Place the ends of ``chain`` on the segment start→end in template length proportions."""
    lengths = np.array([skeleton.bones[b].length for b in chain], dtype=float)
    total = lengths.sum()
    if total <= 0:
        lengths = np.ones(len(chain))
        total = len(chain)
    cum = np.cumsum(lengths) / total
    for b, t in zip(chain, cum):
        targets[b] = start + t * (end - start)


def check_template(template: Skeleton) -> None:
    missing = [b for b in REQUIRED_BONES if b not in template.bones]
    if missing:
        raise PipelineError(f"template ASF {template.source or template.name}: missing bone(s) "
                            f"{', '.join(missing)} that the fitter places (CMU names are expected)")
    parents = template.parents
    for femur in ("lfemur", "rfemur"):
        if parents[femur] == "root":
            raise PipelineError(f"template ASF: {femur} hangs from the root directly; the fitter "
                                "needs a hip bone between them (like CMU's lhipjoint)")
    if parents["lfemur"] == parents["rfemur"]:
        raise PipelineError("template ASF: both femurs hang from the same bone; the fitter needs "
                            "one hip bone per side")
    for humerus in ("lhumerus", "rhumerus"):
        if parents[humerus] == "root":
            raise PipelineError(f"template ASF: {humerus} hangs from the root directly")
    chest_l = parents[parents["lhumerus"]]
    chest_r = parents[parents["rhumerus"]]
    if chest_l != chest_r or chest_l == "root":
        raise PipelineError("template ASF: the two clavicles must hang from one chest bone")
    if parents["ltibia"] != "lfemur" or parents["rtibia"] != "rfemur" \
            or parents["lradius"] != "lhumerus" or parents["rradius"] != "rhumerus":
        raise PipelineError("template ASF: tibia must hang from femur and radius from humerus")


def template_height(template: Skeleton) -> float:
    """Standing height (metres) of the template's rest skeleton, feet to crown."""
    from .armature_pose import rest_motion
    pose = forward_kinematics(template, rest_motion(template))
    ys = np.concatenate([pose.starts[0, :, 1], pose.ends[0, :, 1]])
    return float(ys.max() - ys.min())


def skeleton_targets(template: Skeleton, joints: dict, spine_curve=None) -> tuple[np.ndarray, dict]:
    """Root position and the end position of every template bone placed from ``joints``.

    ``spine_curve`` (k, 2) gives the spine's depth (z) by height (y), from the hips up."""
    check_template(template)
    parents = template.parents
    from .armature_pose import rest_motion
    rest = forward_kinematics(template, rest_motion(template))
    index = {n: j for j, n in enumerate(rest.names)}
    hips_mid = 0.5 * (joints["lhip"] + joints["rhip"])
    neck = joints["neck"]
    t_hip = 0.5 * (rest.ends[0, index[parents["lfemur"]]] + rest.ends[0, index[parents["rfemur"]]])
    chest = parents[parents["lhumerus"]]
    t_neck = rest.ends[0, index[chest]]
    t_root = rest.starts[0, 0]
    frac = (t_root[1] - t_hip[1]) / max(t_neck[1] - t_hip[1], 1e-9)
    root = hips_mid + np.clip(frac, 0.0, 0.5) * np.array([0.0, neck[1] - hips_mid[1], 0.0])
    targets: dict[str, np.ndarray] = {}
    for s in "lr":
        targets[parents[f"{s}femur"]] = joints[f"{s}hip"]
        targets[f"{s}femur"] = joints[f"{s}knee"]
        targets[f"{s}tibia"] = joints[f"{s}ankle"]
        foot = _longest_chain(template, f"{s}tibia")
        if foot:
            targets[foot[0]] = joints[f"{s}ball"]
            if len(foot) > 1:
                _split_chain(template, foot[1:], joints[f"{s}ball"], joints[f"{s}toe"], targets)
        targets[parents[f"{s}humerus"]] = joints[f"{s}shoulder"]
        targets[f"{s}humerus"] = joints[f"{s}elbow"]
        targets[f"{s}radius"] = joints[f"{s}wrist"]
        hand = _longest_chain(template, f"{s}radius")
        if hand:
            _split_chain(template, hand, joints[f"{s}wrist"], joints[f"{s}fingertip"], targets)
    spine = _path_to(template, chest)  # root's child … chest
    curve = spine_curve
    if curve is not None and len(curve) >= 2:
        root[2] = np.interp(root[1], curve[:, 0], curve[:, 1])
    lengths = np.array([template.bones[b].length for b in spine], dtype=float)
    cum = np.cumsum(lengths) / max(lengths.sum(), 1e-12)
    for b, t in zip(spine[:-1], cum[:-1]):
        p = root + t * (neck - root)
        if curve is not None and len(curve) >= 2:
            p[2] = np.interp(p[1], curve[:, 0], curve[:, 1])
        targets[b] = p
    targets[spine[-1]] = neck
    neck_kids = [k for k in template.children.get(chest, [])
                 if k not in (parents["lhumerus"], parents["rhumerus"])]
    if neck_kids:
        chain = [neck_kids[0]] + _longest_chain(template, neck_kids[0])
        if len(chain) >= 2:
            _split_chain(template, chain[:-1], neck, joints["head"], targets)
            targets[chain[-1]] = joints["crown"]
        else:
            targets[chain[0]] = joints["head"]
    return root, targets


def _bone_local_fit(skeleton, name, parent_rot, direction_world):
    """Channel angles (by rotation dof) that turn the bone's rest direction towards
    ``direction_world`` under ``parent_rot``, and the remaining local rotation."""
    bone = skeleton.bones[name]
    c = axis_matrix(skeleton, name)
    target_local = parent_rot.T @ direction_world
    rest = bone.direction / max(np.linalg.norm(bone.direction), 1e-12)
    rot_dofs = [d for d in bone.dofs if d in ROTATION_DOFS]
    order = "".join(d[1].upper() for d in rot_dofs)
    if not order:
        return np.zeros(0), np.eye(3)
    if len(order) == 3:
        m = c.T @ _swing(rest, target_local) @ c
        angles = matrix_to_euler(m, order)
        return angles, c @ euler_to_matrix(angles, order) @ c.T
    # Fewer DOFs: least squares on the reachable angles.
    from scipy.optimize import least_squares

    def resid(a):
        return c @ euler_to_matrix(a, order) @ c.T @ rest - target_local

    # Several angle sets can reach the same direction (a 2-DOF bone flipped 180° about its
    # own axis); among the equally good ones take the smallest rotation from rest, so the
    # bind pose does not wring the skin.
    solutions = []
    for start in ([0.0] * len(order), [np.pi / 2] * len(order), [-np.pi / 2] * len(order)):
        sol = least_squares(resid, np.array(start), method="lm")
        angles = (sol.x + np.pi) % (2 * np.pi) - np.pi
        local = c @ euler_to_matrix(angles, order) @ c.T
        turn = float(np.arccos(np.clip((np.trace(local) - 1) / 2, -1.0, 1.0)))
        solutions.append((sol.cost, turn, angles, local))
    best_cost = min(s[0] for s in solutions)
    good = [s for s in solutions if s[0] <= best_cost + 1e-6]
    _, _, angles, local = min(good, key=lambda s: s[1])
    return angles, local


def _swing(a, b) -> np.ndarray:
    """Smallest rotation taking unit vector a onto unit vector b."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    v = np.cross(a, b)
    s = np.linalg.norm(v)
    cosang = float(np.clip(a @ b, -1, 1))
    if s < 1e-12:
        if cosang > 0:
            return np.eye(3)
        perp = np.cross(a, [1.0, 0, 0] if abs(a[0]) < 0.9 else [0, 1.0, 0])
        perp /= np.linalg.norm(perp)
        return 2 * np.outer(perp, perp) - np.eye(3)
    k = v / s
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    ang = np.arctan2(s, cosang)
    return np.eye(3) + np.sin(ang) * K + (1 - np.cos(ang)) * K @ K


def _twist(axis, angle) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def _limit_penalty(bone, angles):
    if not bone.limits:
        return 0.0
    rot = [i for i, d in enumerate(bone.dofs) if d in ROTATION_DOFS]
    pen = 0.0
    for a, i in zip(angles, rot):
        lo, hi = bone.limits[i]
        pen += max(0.0, lo - a) + max(0.0, a - hi)
    return pen


def fit_skeleton(template: Skeleton, joints: dict, spine_curve=None) -> FitResult:
    """Actor skeleton (template hierarchy, DOFs, axes, rest directions; fitted lengths) and
    the bind motion whose FK puts every bone end on its target."""
    root_pos, targets = skeleton_targets(template, joints, spine_curve)
    skel = copy.deepcopy(template)
    skel.source = None
    scale = skel.scale
    order = skel.topological_order()
    parents = skel.parents
    body_scale = float(np.linalg.norm(joints["crown"] - 0.5 * (joints["lankle"] + joints["rankle"]))
                       / max(template_height(template), 1e-9))
    world = {"root": np.eye(3)}
    ends = {"root": root_pos}
    channels = {}
    residuals = {}
    for name in order:
        bone = skel.bones[name]
        p = parents[name]
        start = ends[p]
        g_p = world[p]
        if name in targets:
            vec = targets[name] - start
            length = float(np.linalg.norm(vec))
        else:
            vec = g_p @ bone.direction
            length = bone.length * scale * body_scale
        if length < 1e-6:
            direction_world = g_p @ bone.direction
            length = 0.0
        else:
            direction_world = vec / np.linalg.norm(vec)
        rot_idx = [i for i, d in enumerate(bone.dofs) if d in ROTATION_DOFS]
        if len(rot_idx) == 3 and name in targets:
            local = _twisted_local(skel, name, g_p, direction_world, targets, ends, start)
        else:
            _, local = _bone_local_fit(skel, name, g_p, direction_world)
        c = axis_matrix(skel, name)
        if rot_idx:
            order_str = "".join(bone.dofs[i][1].upper() for i in rot_idx)
            angles = matrix_to_euler(c.T @ local @ c, order_str)
        else:
            angles = np.zeros(0)
        reached = g_p @ local @ bone.direction
        miss = float(np.degrees(angle_between(reached, direction_world)))
        if length > 0 and not rot_idx:
            # A bone without DOFs (CMU's hip bones) is a fixed offset: it takes the fitted
            # direction. Bones with DOFs keep the template's rest direction, so that the
            # pose-bone rotations of any take of the template mean the same on this actor;
            # where their DOFs cannot reach (a twist-only wrist) the end misses a little
            # and the children aim from where it landed.
            new_dir = (g_p @ local).T @ direction_world
            bone.direction = new_dir / np.linalg.norm(new_dir)
            reached = direction_world
        elif miss > 0.01 and length > 0:
            residuals[name] = {"deg": round(miss, 3),
                               "mm": round(1000 * length * 2 * np.sin(np.radians(miss) / 2), 2)}
        bone.length = length / scale
        values = np.zeros(len(bone.dofs))
        values[rot_idx] = angles
        channels[name] = values[None, :]
        world[name] = g_p @ local
        ends[name] = start + reached * length
    root_values = np.zeros(len(skel.root.order))
    for i, d in enumerate(skel.root.order):
        if d in TRANSLATION_DOFS:
            root_values[i] = root_pos[TRANSLATION_DOFS.index(d)] / scale
    channels["root"] = root_values[None, :]
    skel.root.position = np.zeros(3)
    bind = Motion(np.array([1]), channels)
    return FitResult(skel, bind, targets, residuals)


def _twisted_local(skel, name, g_p, direction_world, targets, ends, start):
    """Local rotation of a 3-DOF bone: the swing onto its target plus the twist about it
    that lets its limited-DOF children (a hinge elbow or knee) reach theirs best."""
    bone = skel.bones[name]
    target_local = g_p.T @ direction_world
    swing = _swing(bone.direction, target_local)
    kids = [k for k in skel.children.get(name, []) if k in targets
            and len([d for d in skel.bones[k].dofs if d in ROTATION_DOFS]) < 3]
    end = start + direction_world * np.linalg.norm(targets[name] - start)
    if not kids:
        return swing

    def residual(theta):
        local = _twist(target_local, theta) @ swing
        g = g_p @ local
        total = 0.0
        for k in kids:
            vec = targets[k] - end
            if np.linalg.norm(vec) < 1e-9:
                continue
            d = vec / np.linalg.norm(vec)
            angles, kl = _bone_local_fit(skel, k, g, d)
            reached = g @ kl @ skel.bones[k].direction
            total += float(angle_between(reached, d)) + 2.0 * _limit_penalty(skel.bones[k], angles)
        return total

    def cost(theta):
        # A twist away from the swing costs a little, so a near-straight knee does not
        # buy a tiny residual with a half-turn of the thigh (which would wring the skin).
        wrapped = (theta + np.pi) % (2 * np.pi) - np.pi
        return residual(theta) + TWIST_COST * abs(wrapped)

    grid = np.linspace(-np.pi, np.pi, 37)
    values = [cost(t) for t in grid]
    t0 = grid[int(np.argmin(values))]
    res = minimize_scalar(cost, bounds=(t0 - 0.2, t0 + 0.2), method="bounded",
                          options={"xatol": 1e-4})
    theta = res.x if res.fun <= min(values) else t0
    # Within the basin the penalty chose, reach the child exactly if a little more twist can.
    exact = minimize_scalar(residual, bounds=(theta - 0.3, theta + 0.3), method="bounded",
                            options={"xatol": 1e-6})
    if exact.fun < residual(theta):
        theta = exact.x
    if residual(0.0) <= residual(theta) + 1e-6:
        theta = 0.0  # no twist needed: keep the swing
    return _twist(target_local, theta) @ swing


# --------------------------------------------------------------------------- estimator

class SkeletonFitter:
    """Detect the body frame, find the joints and fit ``template`` to an actor.

    Parameters: ``up``/``front`` ("+Y", "-Z", … or None to detect), ``n_samples`` surface
    samples for a mesh, ``random_state``. After ``fit(vertices, faces)``: ``frame_``
    (:class:`BodyFrame`), ``joints_`` (canonical landmark positions), ``skeleton_``,
    ``bind_``, ``targets_``, ``residuals_``, ``info_``.
    """

    def __init__(self, up=None, front=None, n_samples: int = 60000, random_state: int = 0):
        self.up = up
        self.front = front
        self.n_samples = n_samples
        self.random_state = random_state

    def fit(self, vertices, faces=None, template: Skeleton | None = None):
        vertices = validate_points(vertices)
        samples = surface_samples(vertices, faces, self.n_samples, self.random_state)
        self.frame_ = detect_body_frame(samples, self.up, self.front)
        # the floor is the lowest vertex, not the lowest random surface sample
        floor = float(self.frame_.to_canonical(vertices)[:, 1].min())
        self.frame_.origin = self.frame_.origin + floor * self.frame_.rotation[1]
        canon = self.frame_.to_canonical(samples)
        finder = JointFinder().fit(canon)
        self.joints_ = finder.joints_
        self.info_ = finder.info_
        self.chains_ = finder.chains_
        self.spine_curve_ = finder.spine_curve_
        if template is not None:
            result = fit_skeleton(template, self.joints_, finder.spine_curve_)
            self.skeleton_ = result.skeleton
            self.bind_ = result.bind
            self.targets_ = result.targets
            self.residuals_ = result.residuals
        return self


def validate_points(points) -> np.ndarray:
    points = np.asarray(points, dtype=float)
    if points.ndim != 2 or points.shape[1] != 3:
        raise PipelineError(f"expected points of shape (n, 3), got {points.shape}")
    if len(points) < MIN_POINTS:
        raise PipelineError(f"only {len(points)} points: too few to fit a skeleton "
                            f"(at least {MIN_POINTS} are needed)")
    bad = ~np.all(np.isfinite(points), axis=1)
    if np.any(bad):
        raise PipelineError(f"{int(bad.sum())} points have NaN or infinite coordinates "
                            f"(first: point {int(np.argmax(bad))})")
    extent = np.ptp(points, axis=0)
    if np.sort(extent)[0] < 1e-3 * max(extent.max(), 1e-12):
        raise PipelineError("the points lie on a line or a plane: a body has volume")
    return points
