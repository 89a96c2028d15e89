"""Silhouettes of a triangle mesh through calibrated cameras, rasterised with numpy + OpenCV.

A pixel is set when its centre lies inside a projected triangle (point sampling, like a
GPU without anti-aliasing), so the mask is exact for the mesh as drawn in the distorted
image. OpenCV's fillPoly cannot be used on a batch of triangles: it fills with the
even-odd rule, so overlapping triangles (front and back of a limb) cancel out. The
coverage test is instead vectorised over (triangle, candidate pixel) pairs, which is
cheap because at training resolutions most triangles cover zero or one pixel centre.

Geometry that the distortion model cannot project (behind the camera, or beyond the
radius where the radial polynomial folds back and would throw far-away points into the
image) is clipped away in camera space first. Triangles whose edges the lens visibly
bends are subdivided until the straight chords are within ``max_chord_error`` pixels of
the curved edges.
"""

from __future__ import annotations

import numpy as np

from .camera import Camera, radial_validity_limit
from .errors import PipelineError

NEAR = 1e-3  # metres in front of the optical centre
_PAIRS_PER_CHUNK = 4_000_000


def triangulate(faces) -> np.ndarray:
    """(F, 3) triangles from (F, 3) triangles or (F, 4) quads (split along 0-2)."""
    faces = np.asarray(faces)
    if faces.ndim != 2 or faces.shape[1] not in (3, 4):
        raise PipelineError(f"faces must be an (F, 3) or (F, 4) index array, got shape "
                            f"{faces.shape}")
    faces = faces.astype(np.int64, copy=False)
    if faces.shape[1] == 4:
        faces = np.concatenate([faces[:, [0, 1, 2]], faces[:, [0, 2, 3]]])
    return faces


def check_mesh(vertices, faces):
    """Validated (float (V, 3) vertices, int (F, 3) triangles)."""
    vertices = np.asarray(vertices, dtype=float)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise PipelineError(f"vertices must be a (V, 3) array, got shape {vertices.shape}")
    if not np.all(np.isfinite(vertices)):
        raise PipelineError("vertices contain NaN or infinite values")
    faces = triangulate(faces)
    if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise PipelineError(f"face indices must be in [0, {len(vertices) - 1}]")
    return vertices, faces


class _CameraRaster:
    """Per-camera constants: the clipping frustum and the distortion validity."""

    def __init__(self, camera: Camera):
        self.camera = camera
        w, h = camera.size
        border = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [-0.5, h - 0.5], [w - 0.5, h - 0.5],
                           [w / 2, -0.5], [w / 2, h - 0.5], [-0.5, h / 2], [w - 0.5, h / 2]])
        xy = camera.undistort_pixels(border)
        lo, hi = xy.min(axis=0), xy.max(axis=0)
        span = hi - lo
        # Edges are bent where pixels are drawn: over the image, with a little margin.
        self.bend = _distortion_bend(camera, lo - 0.05 * span, hi + 0.05 * span)
        # Generous box around the image so that people inside the view never need
        # clipping, but no further out than the lens model stays one-to-one.
        limit = radial_validity_limit(camera.dist) / np.sqrt(2) if camera.has_distortion \
            else np.inf
        lo = np.maximum(lo - 0.25 * span, -limit)
        hi = np.minimum(hi + 0.25 * span, limit)
        lo = np.minimum(lo, xy.min(axis=0) - 0.01 * span)
        hi = np.maximum(hi, xy.max(axis=0) + 0.01 * span)
        # Inward normals n·p >= 0 of the frustum planes in camera coordinates.
        self.planes = np.array([
            [0.0, 0.0, 1.0, -NEAR],
            [1.0, 0.0, -lo[0], 0.0], [-1.0, 0.0, hi[0], 0.0],
            [0.0, 1.0, -lo[1], 0.0], [0.0, -1.0, hi[1], 0.0],
        ])

    def outcodes(self, cam_points):
        """Bit k of each point's code is set when it lies outside frustum plane k; None
        when every point is inside (the common case, kept cheap)."""
        outside = cam_points @ self.planes[:, :3].T + self.planes[:, 3] < 0
        if not outside.any():
            return None
        bits = (1 << np.arange(len(self.planes))).astype(np.int64)
        return (outside * bits).sum(axis=1)


def _distortion_bend(camera, lo, hi, n=33):
    """(M, σ) of the lens map from pinhole pixels to distorted pixels over a box.

    M bounds the second directional derivative and σ is the smallest singular value of the
    Jacobian, so a straight edge of distorted length L bows by at most (L/σ)² M / 8.
    """
    if not camera.has_distortion:
        return 0.0, 1.0
    fx, fy = camera.K[0, 0], camera.K[1, 1]
    x, y = np.meshgrid(np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n))
    hx, hy = (hi[0] - lo[0]) / (n - 1), (hi[1] - lo[1]) / (n - 1)
    pts = np.stack([x, y, np.ones_like(x)], -1)
    f = camera.project_camera_points(pts)  # (n, n, 2)
    # Derivatives with respect to pinhole pixels u = fx x + cx, v = fy y + cy.
    du, dv = hx * fx, hy * fy
    f_u = (f[1:-1, 2:] - f[1:-1, :-2]) / (2 * du)
    f_v = (f[2:, 1:-1] - f[:-2, 1:-1]) / (2 * dv)
    f_uu = (f[1:-1, 2:] - 2 * f[1:-1, 1:-1] + f[1:-1, :-2]) / du**2
    f_vv = (f[2:, 1:-1] - 2 * f[1:-1, 1:-1] + f[:-2, 1:-1]) / dv**2
    f_uv = (f[2:, 2:] - f[2:, :-2] - f[:-2, 2:] + f[:-2, :-2]) / (4 * du * dv)
    norm = lambda a: np.linalg.norm(a, axis=-1)  # noqa: E731
    bend = float(np.max(norm(f_uu) + 2 * norm(f_uv) + norm(f_vv)))
    jac = np.stack([f_u, f_v], axis=-1)
    sigma = float(np.min(np.linalg.svd(jac, compute_uv=False)))
    return bend, max(sigma, 1e-6)


def _clip_polygon(poly, planes):
    """Sutherland–Hodgman clipping of one convex polygon (n, 3) against n·p + d >= 0."""
    for plane in planes:
        if len(poly) == 0:
            break
        dist = poly @ plane[:3] + plane[3]
        out = []
        for i in range(len(poly)):
            j = (i + 1) % len(poly)
            if dist[i] >= 0:
                out.append(poly[i])
            if (dist[i] >= 0) != (dist[j] >= 0):
                s = dist[i] / (dist[i] - dist[j])
                out.append(poly[i] + s * (poly[j] - poly[i]))
        poly = np.array(out).reshape(-1, 3)
    return poly


def _clip_triangles(tris, planes):
    """Clip camera-space triangles (T, 3, 3) to the frustum; returns (T', 3, 3)."""
    out = []
    for tri in tris:
        poly = _clip_polygon(tri, planes)
        for k in range(1, len(poly) - 1):
            out.append(poly[[0, k, k + 1]])
    return np.array(out).reshape(-1, 3, 3)


def _subdivide_curved(camera, tris3, tris2, max_chord_error, max_levels=8):
    """Split triangles whose projected edges are bent by the lens more than allowed."""
    done3, done2 = [], []
    for _ in range(max_levels):
        if len(tris3) == 0:
            break
        edge = tris2[:, [1, 2, 0]] - tris2
        length = np.linalg.norm(edge, axis=2)
        # A chord shorter than a pixel cannot bow by more than a small fraction of one.
        long = length.max(axis=1) > 1.0
        mid3 = 0.5 * (tris3[long] + tris3[long][:, [1, 2, 0]])
        mid2 = camera.project_camera_points(mid3)
        chord = edge[long]
        offset = mid2 - tris2[long]
        bow = np.abs(chord[..., 0] * offset[..., 1] - chord[..., 1] * offset[..., 0]) / \
            np.maximum(length[long], 1e-12)
        split = np.zeros(len(tris3), bool)
        split[np.nonzero(long)[0]] = bow.max(axis=1) > max_chord_error
        done3.append(tris3[~split])
        done2.append(tris2[~split])
        if not split.any():
            tris2 = tris2[:0]
            break
        m3 = np.zeros((len(tris3), 3, 3))
        m2 = np.zeros((len(tris3), 3, 2))
        m3[long], m2[long] = mid3, mid2
        t3, m3 = tris3[split], m3[split]
        t2, m2 = tris2[split], m2[split]
        # Corners 0,1,2 and edge midpoints m0 (0-1), m1 (1-2), m2 (2-0).
        tris3 = np.concatenate([
            np.stack([t3[:, 0], m3[:, 0], m3[:, 2]], 1), np.stack([m3[:, 0], t3[:, 1], m3[:, 1]], 1),
            np.stack([m3[:, 2], m3[:, 1], t3[:, 2]], 1), np.stack([m3[:, 0], m3[:, 1], m3[:, 2]], 1)])
        tris2 = np.concatenate([
            np.stack([t2[:, 0], m2[:, 0], m2[:, 2]], 1), np.stack([m2[:, 0], t2[:, 1], m2[:, 1]], 1),
            np.stack([m2[:, 2], m2[:, 1], t2[:, 2]], 1), np.stack([m2[:, 0], m2[:, 1], m2[:, 2]], 1)])
    done2.append(tris2)
    return np.concatenate(done2)


def fill_triangles(tris2, size, mask=None) -> np.ndarray:
    """Set every pixel whose centre lies in (or on the edge of) a 2-D triangle.

    ``tris2`` is (T, 3, 2) in pixel coordinates with pixel centres at integers; returns a
    (H, W) uint8 mask of 0/255.
    """
    tris2 = np.asarray(tris2, dtype=float).reshape(-1, 3, 2)
    return _fill(np.ascontiguousarray(tris2[..., 0].T), np.ascontiguousarray(tris2[..., 1].T),
                 size, mask)


def _fill(xs, ys, size, mask=None) -> np.ndarray:
    """:func:`fill_triangles` on corner coordinates laid out as (3, T) rows (faster)."""
    width, height = size
    if mask is None:
        mask = np.zeros((height, width), np.uint8)
    if xs.shape[1] == 0:
        return mask
    # Pixel-centre bounding boxes; most small triangles hold none and leave here.
    x0 = np.ceil(np.minimum(np.minimum(xs[0], xs[1]), xs[2]))
    x1 = np.floor(np.maximum(np.maximum(xs[0], xs[1]), xs[2]))
    y0 = np.ceil(np.minimum(np.minimum(ys[0], ys[1]), ys[2]))
    y1 = np.floor(np.maximum(np.maximum(ys[0], ys[1]), ys[2]))
    np.maximum(x0, 0, out=x0)
    np.maximum(y0, 0, out=y0)
    np.minimum(x1, width - 1, out=x1)
    np.minimum(y1, height - 1, out=y1)
    keep = np.nonzero((x1 >= x0) & (y1 >= y0))[0]
    if keep.size == 0:
        return mask
    xs, ys = xs[:, keep], ys[:, keep]
    x0, y0 = x0[keep].astype(np.int64), y0[keep].astype(np.int64)
    nx = x1[keep].astype(np.int64) - x0 + 1
    count = nx * (y1[keep].astype(np.int64) - y0 + 1)
    area = (xs[1] - xs[0]) * (ys[2] - ys[0]) - (xs[2] - xs[0]) * (ys[1] - ys[0])
    sign = np.sign(area)
    count[area == 0] = 0
    # Bounded memory for big triangles at full resolution: a few million pairs at a time.
    cuts = np.searchsorted(np.cumsum(count), np.arange(_PAIRS_PER_CHUNK, count.sum(),
                                                       _PAIRS_PER_CHUNK))
    for part in np.split(np.arange(len(keep)), cuts):
        c = count[part]
        total = int(c.sum())
        if total == 0:
            continue
        tri = np.repeat(part, c)
        local = np.arange(total) - np.repeat(np.cumsum(c) - c, c)
        n = nx[tri]
        px = x0[tri] + local % n
        py = y0[tri] + local // n
        inside = np.ones(total, bool)
        s = sign[tri]
        xt, yt = xs[:, tri], ys[:, tri]
        for a, b in ((0, 1), (1, 2), (2, 0)):
            ex, ey = xt[b] - xt[a], yt[b] - yt[a]
            edge = ex * (py - yt[a]) - ey * (px - xt[a])
            # Tolerance scaled to the edge so that a centre on a shared edge is never lost.
            inside &= s * edge >= -1e-9 * (np.abs(ex) + np.abs(ey))
        mask[py[inside], px[inside]] = 255
    return mask


class RasterRenderer:
    """Binary silhouettes of a mesh in every camera, at ``scale`` × the calibrated size.

    ``render(vertices, faces)`` takes world-space vertices (V, 3) and triangles (F, 3)
    (quads are split) and returns one (H, W) uint8 mask (0/255) per camera, in camera
    order. Usable as a context manager for symmetry with :class:`BpyRenderer`.
    """

    def __init__(self, cameras, scale: float = 1.0, max_chord_error: float = 0.05):
        cameras = list(cameras)
        if not cameras:
            raise PipelineError("no cameras to render with")
        self.scale = scale
        self.max_chord_error = max_chord_error
        self.cameras = [c.scaled(scale) for c in cameras]
        self._raster = [_CameraRaster(c) for c in self.cameras]

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self):
        pass

    @property
    def sizes(self):
        return [c.size for c in self.cameras]

    def render(self, vertices, faces) -> list[np.ndarray]:
        vertices, faces = check_mesh(vertices, faces)
        return [self._render_one(r, vertices, faces) for r in self._raster]

    def render_camera(self, index: int, vertices, faces) -> np.ndarray:
        vertices, faces = check_mesh(vertices, faces)
        return self._render_one(self._raster[index], vertices, faces)

    def _render_one(self, raster: _CameraRaster, vertices, faces) -> np.ndarray:
        cam = raster.camera
        p = cam.to_camera(vertices)
        codes = raster.outcodes(p)
        if codes is not None:
            c = codes[faces]
            culled = (c[:, 0] & c[:, 1] & c[:, 2]) != 0
            partial = ~culled & ((c[:, 0] | c[:, 1] | c[:, 2]) != 0)
            whole = faces[~culled & ~partial]
            clipped = _clip_triangles(p[faces[partial]], raster.planes)
        else:
            whole, clipped = faces, None
        uv = cam.project_camera_points(p)
        corners = np.ascontiguousarray(whole.T)
        xs, ys = uv[:, 0][corners], uv[:, 1][corners]
        if clipped is not None and len(clipped):
            uv_clipped = cam.project_camera_points(clipped)
            xs = np.concatenate([xs, uv_clipped[..., 0].T], axis=1)
            ys = np.concatenate([ys, uv_clipped[..., 1].T], axis=1)
        if cam.has_distortion:
            # Only triangles long enough for the lens to bow their edges by more than the
            # tolerance need the exact check (see _distortion_bend).
            bend, sigma = raster.bend
            longest = sigma * np.sqrt(8 * self.max_chord_error / bend) if bend > 0 else np.inf
            extent = np.maximum(np.ptp(xs, axis=0), np.ptp(ys, axis=0))
            big = np.nonzero(extent * np.sqrt(2) > longest)[0]
            if big.size:
                tris3 = p[whole[big[big < len(whole)]]]
                if clipped is not None and len(clipped):
                    tris3 = np.concatenate([tris3, clipped[big[big >= len(whole)] - len(whole)]])
                tris2 = np.stack([xs[:, big].T, ys[:, big].T], axis=-1)
                tris2 = _subdivide_curved(cam, tris3, tris2, self.max_chord_error)
                small = np.ones(xs.shape[1], bool)
                small[big] = False
                xs = np.concatenate([xs[:, small], tris2[..., 0].T], axis=1)
                ys = np.concatenate([ys[:, small], tris2[..., 1].T], axis=1)
        return _fill(np.ascontiguousarray(xs), np.ascontiguousarray(ys), cam.size)
