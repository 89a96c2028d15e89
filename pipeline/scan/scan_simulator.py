"""A terrestrial laser scan of a mesh, as in the report's §4.1 (Riegl scanner, front + back).

Each scanner position produces a range image: one ray per pixel of a regular grid on the
scanner's image plane, and only the first surface each ray meets is recorded (occlusion
is exact). The rays are not traced one by one: the triangles are rasterised into an
id/depth buffer per view with numpy (every candidate pixel of every triangle at once),
and the winning triangle's plane gives the exact hit on the ray. Range noise is Gaussian
along the ray, a small fraction of points are outliers (wrong ranges and stray returns),
and no normals are written - a scanner does not measure them.

Meshes are taken to be in metres. The up axis and the facing direction are detected from
the shape unless given: a standing actor is deepest nowhere - the front axis is the one
of smallest extent - and its surface spreads evenly along the up axis (legs, torso)
while along the span axis it is concentrated in the torso with thin arms.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core import PipelineError

VIEW_AZIMUTHS = {"front": 0.0, "left": 90.0, "back": 180.0, "right": 270.0}
_AXES = {"X": 0, "Y": 1, "Z": 2}
_MAX_CANDIDATES = 3_000_000  # candidate pixels per rasterisation chunk (memory bound)


@dataclass
class Scan:
    points: np.ndarray  # (n, 3)
    view: np.ndarray  # (n,) index of the scanner that saw each point
    scanners: np.ndarray  # (v, 3) scanner positions
    up: np.ndarray
    front: np.ndarray
    pitch: float  # angular step (tangent units) of the range images
    n_outliers: int


def parse_axis(text: str) -> np.ndarray:
    """``"+Y"``, ``"-z"``, ``"Z"`` → unit vector."""
    text = text.strip().upper()
    sign = -1.0 if text.startswith("-") else 1.0
    name = text.lstrip("+-")
    if name not in _AXES:
        raise PipelineError(f"bad axis {text!r}: expected one of +X -X +Y -Y +Z -Z")
    out = np.zeros(3)
    out[_AXES[name]] = sign
    return out


def axis_name(vector) -> str:
    i = int(np.argmax(np.abs(vector)))
    return ("+" if vector[i] > 0 else "-") + "XYZ"[i]


def parse_views(text) -> list[float]:
    """Comma-separated view names (front, back, left, right) or azimuths in degrees."""
    items = text.split(",") if isinstance(text, str) else list(text)
    out = []
    for item in items:
        item = str(item).strip().lower()
        if not item:
            continue
        if item in VIEW_AZIMUTHS:
            out.append(VIEW_AZIMUTHS[item])
        else:
            try:
                out.append(float(item))
            except ValueError:
                raise PipelineError(
                    f"bad view {item!r}: use front, back, left, right or an azimuth in degrees about the up axis"
                ) from None
    if not out:
        raise PipelineError("no scanner views given")
    return out


def _triangle_areas(vertices, faces):
    tri = vertices[faces]
    return 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)


def detect_up_front(vertices, faces) -> tuple[np.ndarray, np.ndarray]:
    """Guess the up axis and the facing axis of a standing actor (axis-aligned)."""
    vertices = np.asarray(vertices, float)
    extent = np.ptp(vertices, axis=0)
    front_axis = int(np.argmin(extent))
    others = [a for a in range(3) if a != front_axis]
    areas = _triangle_areas(vertices, faces)
    centres = vertices[faces].mean(axis=1)
    weights = areas / max(areas.sum(), 1e-300)
    mean = weights @ centres
    spread = np.sqrt(weights @ (centres - mean) ** 2) / np.maximum(extent, 1e-12)
    up_axis = max(others, key=lambda a: spread[a])
    middle = 0.5 * (vertices.min(axis=0) + vertices.max(axis=0))
    up = np.zeros(3)
    up[up_axis] = 1.0 if mean[up_axis] >= middle[up_axis] else -1.0  # torso and head are heavy
    front = np.zeros(3)
    front[front_axis] = 1.0  # the sign is a naming question only: front and back both get scanned
    return up, front


def _view_frames(up, front, azimuths, centre, distance, height_point):
    """Scanner origins and camera rows (right, up, forward) for each azimuth."""
    side = np.cross(up, front)  # rotating front by +90 deg about up
    frames = []
    for az in np.radians(azimuths):
        outward = np.cos(az) * front + np.sin(az) * side
        origin = height_point + distance * outward
        forward = centre - origin
        forward /= np.linalg.norm(forward)
        right = np.cross(forward, up)
        if np.linalg.norm(right) < 1e-9:
            raise PipelineError("a scanner looks straight along the up axis")
        right /= np.linalg.norm(right)
        cam_up = np.cross(right, forward)
        frames.append((origin, np.stack([right, cam_up, forward])))
    return frames


def range_image(triangles, origin, rotation, pitch, window):
    """First hit of every ray of a range image.

    ``triangles`` (T, 3, 3) world coordinates; ``rotation`` rows are the image right, up
    and forward axes; rays go through (u, v, 1) in camera coordinates with u, v on the
    grid ``window = (u0, v0, width, height)`` of step ``pitch``. Returns
    ``(pixels (k,), depth (k,), triangle (k,))`` for the pixels that hit something, where
    depth is the forward coordinate of the hit.
    """
    u0, v0, width, height = window
    cam = (triangles - origin) @ rotation.T
    z = cam[..., 2]
    ok = np.all(z > 1e-9, axis=1)
    cam, z = cam[ok], z[ok]
    ids = np.nonzero(ok)[0]
    px = (cam[..., 0] / z - u0) / pitch
    py = (cam[..., 1] / z - v0) / pitch
    x_lo = np.clip(np.ceil(px.min(axis=1)), 0, width).astype(np.int64)
    x_hi = np.clip(np.floor(px.max(axis=1)), -1, width - 1).astype(np.int64)
    y_lo = np.clip(np.ceil(py.min(axis=1)), 0, height).astype(np.int64)
    y_hi = np.clip(np.floor(py.max(axis=1)), -1, height - 1).astype(np.int64)
    w = x_hi - x_lo + 1
    h = y_hi - y_lo + 1
    keep = (w > 0) & (h > 0)
    area2 = (px[:, 1] - px[:, 0]) * (py[:, 2] - py[:, 0]) - (px[:, 2] - px[:, 0]) * (py[:, 1] - py[:, 0])
    keep &= np.abs(area2) > 1e-12
    normal = np.cross(cam[:, 1] - cam[:, 0], cam[:, 2] - cam[:, 0])
    plane = np.einsum("ij,ij->i", normal, cam[:, 0])
    sel = np.nonzero(keep)[0]
    best_depth = np.full(width * height, np.inf)
    best_tri = np.full(width * height, -1, dtype=np.int64)
    counts = (w[sel] * h[sel]).astype(np.int64)
    bounds = np.searchsorted(np.cumsum(counts), np.arange(1, counts.sum() // _MAX_CANDIDATES + 1) * _MAX_CANDIDATES)
    for chunk in np.split(np.arange(len(sel)), bounds):
        if len(chunk) == 0:
            continue
        t = sel[chunk]
        n = counts[chunk]
        tri = np.repeat(t, n)
        local = np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)
        cx = x_lo[tri] + local % w[tri]
        cy = y_lo[tri] + local // w[tri]
        # Edge functions in pixel space, normalised by the signed area, so both windings pass.
        ax, ay = px[tri, 0], py[tri, 0]
        bx, by = px[tri, 1], py[tri, 1]
        qx, qy = px[tri, 2], py[tri, 2]
        inv = 1.0 / area2[tri]
        l1 = ((cx - ax) * (qy - ay) - (qx - ax) * (cy - ay)) * inv
        l2 = ((bx - ax) * (cy - ay) - (cx - ax) * (by - ay)) * inv
        inside = (l1 >= -1e-9) & (l2 >= -1e-9) & (l1 + l2 <= 1 + 1e-9)
        tri, cx, cy = tri[inside], cx[inside], cy[inside]
        du = u0 + cx * pitch
        dv = v0 + cy * pitch
        denom = normal[tri, 0] * du + normal[tri, 1] * dv + normal[tri, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = plane[tri] / denom
        good = np.isfinite(depth) & (depth > 0)
        pix = (cy * width + cx)[good]
        depth, tri = depth[good], tri[good]
        order = np.lexsort((depth, pix))
        pix, depth, tri = pix[order], depth[order], tri[order]
        first = np.ones(len(pix), dtype=bool)
        first[1:] = pix[1:] != pix[:-1]
        pix, depth, tri = pix[first], depth[first], tri[first]
        better = depth < best_depth[pix]
        best_depth[pix[better]] = depth[better]
        best_tri[pix[better]] = tri[better]
    hit = np.nonzero(best_tri >= 0)[0]
    return hit, best_depth[hit], ids[best_tri[hit]]


def simulate_scan(
    vertices,
    faces,
    views=("front", "back"),
    up=None,
    front=None,
    n_points: int = 100_000,
    noise_mm: float = 2.0,
    outliers: float = 0.001,
    distance: float | None = None,
    height: float = 0.9,
    seed: int = 0,
    pitch: float | None = None,
) -> Scan:
    """Simulate a multi-view laser scan of a triangle mesh (metres).

    ``n_points`` sets the angular resolution (about that many surface points over all
    views); ``distance`` is the scanner's horizontal distance from the actor's centre
    (default 1.5 × its height) and ``height`` the scanner height as a fraction of the
    actor's height above its lowest point.
    """
    vertices = np.asarray(vertices, float)
    faces = np.asarray(faces, np.int64)
    if len(faces) == 0:
        raise PipelineError("the mesh has no faces to scan")
    if up is None or front is None:
        auto_up, auto_front = detect_up_front(vertices, faces)
        up = auto_up if up is None else up
        front = auto_front if front is None else front
    up = np.asarray(up, float) / np.linalg.norm(up)
    front = np.asarray(front, float)
    front = front - (front @ up) * up
    if np.linalg.norm(front) < 1e-9:
        raise PipelineError("the front axis must differ from the up axis")
    front /= np.linalg.norm(front)
    azimuths = parse_views(views)
    rng = np.random.default_rng(seed)

    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    centre = 0.5 * (lo + hi)
    heights = vertices @ up
    actor_height = float(np.ptp(heights))
    if actor_height <= 0:
        raise PipelineError("the mesh is flat along the up axis")
    distance = 1.5 * actor_height if distance is None else float(distance)
    height_point = centre + (heights.min() + height * actor_height - centre @ up) * up
    triangles = vertices[faces]
    frames = _view_frames(up, front, azimuths, centre, distance, height_point)

    windows = []
    for origin, rot in frames:
        cam = (vertices - origin) @ rot.T
        if np.any(cam[:, 2] <= 1e-6):
            raise PipelineError(f"scanner at distance {distance:g} is inside or behind the mesh; use a larger distance")
        u, v = cam[:, 0] / cam[:, 2], cam[:, 1] / cam[:, 2]
        windows.append((u.min(), u.max(), v.min(), v.max()))

    def window_for(i, step):
        u_min, u_max, v_min, v_max = windows[i]
        return (u_min - step, v_min - step, int((u_max - u_min) / step) + 3, int((v_max - v_min) / step) + 3)

    if pitch is None:
        # A coarse range image measures how much of each view the actor covers; the
        # final step is set so the views together give about n_points hits.
        covered = 0.0
        for i, (origin, rot) in enumerate(frames):
            u_min, u_max, v_min, v_max = windows[i]
            coarse = max(u_max - u_min, v_max - v_min) / 160.0
            hits, _, _ = range_image(triangles, origin, rot, coarse, window_for(i, coarse))
            covered += len(hits) * coarse**2
        pitch = float(np.sqrt(covered / max(n_points, 1)))

    sigma = noise_mm / 1000.0
    diag = float(np.linalg.norm(hi - lo))
    all_points, all_views = [], []
    n_out_total = 0
    for i, (origin, rot) in enumerate(frames):
        window = window_for(i, pitch)
        pix, depth, _ = range_image(triangles, origin, rot, pitch, window)
        width = window[2]
        d_cam = np.column_stack(
            [window[0] + (pix % width) * pitch, window[1] + (pix // width) * pitch, np.ones(len(pix))]
        )
        length = np.linalg.norm(d_cam, axis=1)
        ray = (d_cam / length[:, None]) @ rot  # unit rays in world coordinates
        rng_range = depth * length + rng.normal(0.0, sigma, len(pix)) if sigma > 0 else depth * length
        n_out = int(round(outliers * len(pix)))
        n_wrong = n_out - n_out // 2
        if n_wrong:
            # Wrong ranges: a return from somewhere else along the same ray.
            which = rng.choice(len(pix), n_wrong, replace=False)
            offset = rng.uniform(0.03, 0.3, n_wrong) * diag * rng.choice([-1.0, 1.0], n_wrong)
            rng_range[which] = np.maximum(rng_range[which] + offset, 0.2 * distance)
        points = origin + rng_range[:, None] * ray
        stray = n_out // 2
        if stray:
            # Stray returns: dust, mixed pixels - anywhere near the actor.
            margin = 0.1 * (hi - lo)
            points = np.vstack([points, rng.uniform(lo - margin, hi + margin, (stray, 3))])
        n_out_total += n_out
        all_points.append(points)
        all_views.append(np.full(len(points), i, dtype=np.int64))
    points = np.vstack(all_points)
    view = np.concatenate(all_views)
    return Scan(points, view, np.array([o for o, _ in frames]), up, front, pitch, n_out_total)
