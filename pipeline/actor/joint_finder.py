"""Joint centres of an actor standing roughly upright (T- or A-pose), in the canonical
body frame, from the shape of the surface alone (a real scan carries no landmarks).

* Legs and trunk come from horizontal cross-sections: the two leg sections are tracked
  upwards until they merge at the crotch; the ankle is where the section starts to grow
  into the foot; the neck is the narrowest section below the head and its base where the
  section doubles into the shoulders.
* Arms are traced from the fingertip inwards with cross-sections perpendicular to the
  arm's own centre line, so a T-pose and an A-pose are handled alike.
* Joints that cross-sections do not show (hip centre, knee along a straight leg, skull
  base) use proportions between measured landmarks, so non-uniform scaling and longer
  limbs carry over.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..core import PipelineError
from .body_frame import components_2d, slab_components

LANDMARKS = (
    "lhip",
    "lknee",
    "lankle",
    "rhip",
    "rknee",
    "rankle",
    "lshoulder",
    "lelbow",
    "lwrist",
    "rshoulder",
    "relbow",
    "rwrist",
    "neck",
    "head",
)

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
    labels, count = components_2d(uv, cell)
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
            self._cache[key] = slab_components(points, np.array([0.0, 1.0, 0.0]), key * H, 0.012 * H, 0.012 * H)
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
            raise PipelineError(f"the body is only {H:.2f} m tall; the fitter needs a full-size actor in metres")
        self.height_ = H
        self._tree = cKDTree(points)
        joints, chains = {}, {}
        legs = self._legs(points)
        crotch = legs["crotch"]
        mid_x = 0.5 * (legs["l"]["crotch_xz"][0] + legs["r"]["crotch_xz"][0])
        neck, head, crown, neck_info = self._neck_head(points, mid_x)
        trunk = neck[1] - crotch
        if trunk < 0.15 * H:
            raise PipelineError(
                "could not separate the trunk: the neck base is found barely above "
                "the crotch; is the actor standing upright?"
            )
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
                raise PipelineError("the legs are crossed or the facing direction is wrong; pass --front")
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
        self.info_ = {
            "height_m": H,
            "crotch_m": crotch,
            "neck_width_m": neck_info["width"],
            "chest_half_width_m": float(chest_half),
            "bend_deg": {side: chains[f"{side}arm"]["bend_deg"] for side in "lr"},
        }
        return self

    # ----------------------------------------------------------------- legs
    def _legs(self, points):
        H = self.height_
        step = self.slice_step
        start = 0.12
        q, labels, count = self._horizontal(points, start)
        parts = sorted((q[labels == k] for k in range(count)), key=len, reverse=True)
        if len(parts) < 2 or len(parts[1]) < 0.3 * len(parts[0]):
            raise PipelineError(
                "could not find two separate legs above the feet; the actor must "
                "stand with the feet apart, upright (see --up)"
            )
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
                dists = [
                    np.hypot(c[0] - prev[s][0], c[2] - prev[s][1]) if sizes[k] >= 0.3 * size[s] else np.inf
                    for k, c in enumerate(cents)
                ]
                k = int(np.argmin(dists)) if dists else -1
                if k >= 0 and dists[k] <= reach:
                    chosen[s] = k
            if len(chosen) < 2:
                misses += 1
                if misses > 4:
                    side = "left" if "l" not in chosen else "right"
                    raise PipelineError(
                        f"lost the {side} leg at {h * H:.2f} m while tracing it "
                        "upwards (is the actor upright, see --up?)"
                    )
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
            raise PipelineError("the legs never join into a trunk (no crotch found); is the actor upright (see --up)?")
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
        column = points[
            (np.abs(points[:, 0] - mid_x) < 0.01 * H)
            & (np.abs(points[:, 2] - mid_z) < 0.08 * H)
            & (points[:, 1] > crotch - 0.05 * H)
            & (points[:, 1] < crotch + 0.1 * H)
        ]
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
        near = points[
            (points[:, 1] < ankle_y + 0.01 * H) & (np.hypot(points[:, 0] - axz[0], points[:, 2] - axz[1]) < 0.2 * H)
        ]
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
            raise PipelineError(
                f"the {'left' if sign > 0 else 'right'} arm does not reach out from "
                "the body; the fitter needs a T- or A-pose with the arms away from it"
            )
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
            raise PipelineError(
                f"could not trace the {'left' if sign > 0 else 'right'} arm from the hand to the shoulder"
            )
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
            r1 = self._line_residual(centres[k_wrist : k + 1])
            r2 = self._line_residual(centres[k:end])
            if r1 + r2 < best[0]:
                best = (r1 + r2, k)
        k_elbow = best[1]
        o1, d1 = _fit_line(centres[k_wrist : k_elbow + 1])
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
        return {
            "tip": tip,
            "wrist": wrist,
            "elbow": elbow,
            "shoulder": shoulder,
            "bend_deg": bend,
            "centres": centres,
            "radii": radii,
        }

    @staticmethod
    def _line_residual(points):
        if len(points) < 2:
            return 0.0
        c = points - points.mean(axis=0)
        s = np.linalg.svd(c, compute_uv=False)
        return float(np.sum(s[1:] ** 2))
