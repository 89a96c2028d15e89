"""Silhouettes of a triangle mesh through calibrated cameras, rasterised with numpy + OpenCV.

A pixel is set when its centre lies inside a projected triangle (point sampling, like a
GPU without anti-aliasing), so the mask is exact for the mesh as drawn in the distorted
image. OpenCV's fillPoly cannot be used on a batch of triangles: it fills with the
even-odd rule, so overlapping triangles (front and back of a limb) cancel out. The
coverage test is instead vectorised over (triangle, image row) pairs, each giving a run
of pixel centres, which is cheap because at training resolutions most triangles span a
row or two; the runs are summed into the mask with one cumulative sum per row. Of a
closed, consistently oriented mesh only the faces turned towards the camera are drawn:
they cover exactly the same pixels.

Colour frames (:meth:`RasterRenderer.render_rgb`) come from the same runs: a z-buffer
picks the nearest triangle at each pixel, flat Lambert-shaded with a light beside the
camera, composited over a background through the mask.

Geometry that the distortion model cannot project (behind the camera, or beyond the
radius where the radial polynomial folds back and would throw far-away points into the
image) is clipped away in camera space first. Triangles whose edges the lens visibly
bends are subdivided until the straight chords are within ``max_chord_error`` pixels of
the curved edges.
"""

from __future__ import annotations

import numpy as np

from ..cameras import Camera, radial_validity_limit
from ..core import PipelineError

NEAR = 1e-3  # metres in front of the optical centre
_PAIRS_PER_CHUNK = 4_000_000
_EDGE_TOL = 1e-9  # pixels: a centre on an edge counts as inside


def triangulate(faces) -> np.ndarray:
    """(F, 3) triangles from (F, 3) triangles or (F, 4) quads (split along 0-2)."""
    faces = np.asarray(faces)
    if faces.ndim != 2 or faces.shape[1] not in (3, 4):
        raise PipelineError(f"faces must be an (F, 3) or (F, 4) index array, got shape {faces.shape}")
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
        border = np.array(
            [
                [-0.5, -0.5],
                [w - 0.5, -0.5],
                [-0.5, h - 0.5],
                [w - 0.5, h - 0.5],
                [w / 2, -0.5],
                [w / 2, h - 0.5],
                [-0.5, h / 2],
                [w - 0.5, h / 2],
            ]
        )
        xy = camera.undistort_pixels(border)
        lo, hi = xy.min(axis=0), xy.max(axis=0)
        span = hi - lo
        # Edges are bent where pixels are drawn: over the image, with a little margin.
        self.bend = _distortion_bend(camera, lo - 0.05 * span, hi + 0.05 * span)
        # Generous box around the image so that people inside the view never need
        # clipping, but no further out than the lens model stays one-to-one.
        limit = radial_validity_limit(camera.dist) / np.sqrt(2) if camera.has_distortion else np.inf
        lo = np.maximum(lo - 0.25 * span, -limit)
        hi = np.minimum(hi + 0.25 * span, limit)
        lo = np.minimum(lo, xy.min(axis=0) - 0.01 * span)
        hi = np.maximum(hi, xy.max(axis=0) + 0.01 * span)
        # Inward normals n·p >= 0 of the frustum planes in camera coordinates.
        self.planes = np.array(
            [
                [0.0, 0.0, 1.0, -NEAR],
                [1.0, 0.0, -lo[0], 0.0],
                [-1.0, 0.0, hi[0], 0.0],
                [0.0, 1.0, -lo[1], 0.0],
                [0.0, -1.0, hi[1], 0.0],
            ]
        )

    def outcodes(self, cam_points, box=None):
        """Bit k of each point's code is set when it lies outside frustum plane k; None
        when every point is inside (the common case, kept cheap).

        ``box`` (camera-space corners of the points' bounding box) limits the test to the
        planes that the box crosses: the frustum's half-spaces are convex, so a plane that
        holds all eight corners holds every point.
        """
        planes = np.arange(len(self.planes))
        if box is not None:
            planes = np.nonzero((box @ self.planes[:, :3].T + self.planes[:, 3] < 0).any(axis=0))[0]
            if planes.size == 0:
                return None
        codes = np.zeros(len(cam_points), np.int64)
        for k in planes:
            outside = cam_points @ self.planes[k, :3] + self.planes[k, 3] < 0
            codes[outside] |= 1 << int(k)
        return codes if codes.any() else None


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


def _clip_triangles(tris, planes):
    """Clip camera-space triangles (T, 3, 3) to the frustum; returns (T', 3, 3) and the
    index of the input triangle each output piece comes from.

    Sutherland–Hodgman against one plane n·p + d >= 0 at a time, vectorised over the
    triangles: each polygon is a row of up to 3 + (planes) vertex slots.
    """
    tris = np.asarray(tris, dtype=float).reshape(-1, 3, 3)
    n = len(tris)
    if n == 0:
        return np.zeros((0, 3, 3)), np.zeros(0, np.int64)
    slots = 3 + len(planes)
    poly = np.zeros((n, slots, 3))
    poly[:, :3] = tris
    count = np.full(n, 3)
    rows = np.arange(n)[:, None]
    for plane in planes:
        dist = poly @ plane[:3] + plane[3]
        i = np.arange(slots)[None, :]
        valid = i < count[:, None]
        j = np.where(i + 1 < count[:, None], i + 1, 0)
        pj, dj = poly[rows, j], dist[rows, j]
        inside_i, inside_j = dist >= 0, dj >= 0
        gap = dist - dj
        s = dist / np.where(gap != 0, gap, 1.0)  # only used where the edge crosses
        crossing = poly + s[..., None] * (pj - poly)
        # Per edge i: the start vertex if inside, then the crossing point if it crosses.
        candidates = np.stack([poly, crossing], axis=2).reshape(n, 2 * slots, 3)
        keep = np.stack([valid & inside_i, valid & (inside_i != inside_j)], axis=2).reshape(n, -1)
        position = np.cumsum(keep, axis=1) - 1
        poly = np.zeros((n, slots, 3))
        r, c = np.nonzero(keep)
        poly[r, position[r, c]] = candidates[r, c]
        count = keep.sum(axis=1)
    # Fans of the convex pieces: (0, k, k + 1).
    pieces, source = [], []
    for k in range(1, slots - 1):
        has = np.nonzero(count > k + 1)[0]
        if has.size:
            pieces.append(poly[has][:, [0, k, k + 1]])
            source.append(has)
    if not pieces:
        return np.zeros((0, 3, 3)), np.zeros(0, np.int64)
    source = np.concatenate(source)
    order = np.argsort(source, kind="stable")
    return np.concatenate(pieces)[order], source[order]


def _subdivide_curved(camera, tris3, tris2, ids, max_chord_error, max_levels=8):
    """Split triangles whose projected edges are bent by the lens more than allowed.

    Returns (tris2, tris3, ids) of the pieces, or None when no triangle needs splitting.
    """
    done3, done2, done_ids = [], [], []
    for level in range(max_levels):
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
        bow = np.abs(chord[..., 0] * offset[..., 1] - chord[..., 1] * offset[..., 0]) / np.maximum(length[long], 1e-12)
        split = np.zeros(len(tris3), bool)
        split[np.nonzero(long)[0]] = bow.max(axis=1) > max_chord_error
        if not split.any():
            if level == 0:
                return None
            done3.append(tris3)
            done2.append(tris2)
            done_ids.append(ids)
            tris3, tris2, ids = tris3[:0], tris2[:0], ids[:0]
            break
        done3.append(tris3[~split])
        done2.append(tris2[~split])
        done_ids.append(ids[~split])
        m3 = np.zeros((len(tris3), 3, 3))
        m2 = np.zeros((len(tris3), 3, 2))
        m3[long], m2[long] = mid3, mid2
        t3, m3 = tris3[split], m3[split]
        t2, m2 = tris2[split], m2[split]
        ids = np.tile(ids[split], 4)
        # Corners 0,1,2 and edge midpoints m0 (0-1), m1 (1-2), m2 (2-0).
        tris3 = np.concatenate(
            [
                np.stack([t3[:, 0], m3[:, 0], m3[:, 2]], 1),
                np.stack([m3[:, 0], t3[:, 1], m3[:, 1]], 1),
                np.stack([m3[:, 2], m3[:, 1], t3[:, 2]], 1),
                np.stack([m3[:, 0], m3[:, 1], m3[:, 2]], 1),
            ]
        )
        tris2 = np.concatenate(
            [
                np.stack([t2[:, 0], m2[:, 0], m2[:, 2]], 1),
                np.stack([m2[:, 0], t2[:, 1], m2[:, 1]], 1),
                np.stack([m2[:, 2], m2[:, 1], t2[:, 2]], 1),
                np.stack([m2[:, 0], m2[:, 1], m2[:, 2]], 1),
            ]
        )
    done3.append(tris3)
    done2.append(tris2)
    done_ids.append(ids)
    return np.concatenate(done2), np.concatenate(done3), np.concatenate(done_ids)


def fill_triangles(tris2, size, mask=None) -> np.ndarray:
    """Set every pixel whose centre lies in (or on the edge of) a 2-D triangle.

    ``tris2`` is (T, 3, 2) in pixel coordinates with pixel centres at integers; returns a
    (H, W) uint8 mask of 0/255.
    """
    tris2 = np.asarray(tris2, dtype=float).reshape(-1, 3, 2)
    return _fill(np.ascontiguousarray(tris2[..., 0].T), np.ascontiguousarray(tris2[..., 1].T), size, mask)


def _fill(xs, ys, size, mask=None, facing: int = 0) -> np.ndarray:
    """:func:`fill_triangles` on corner coordinates laid out as (3, T) rows (faster)."""
    width, height = size
    if mask is None:
        mask = np.zeros((height, width), np.uint8)
    rows, c0, c1, _ = _spans(xs, ys, size, facing)
    if rows.size:
        mask[_span_coverage(rows, c0, c1, size) > 0] = 255
    return mask


def _spans(xs, ys, size, facing: int = 0):
    """Runs of pixel centres inside each triangle, one per (triangle, image row).

    ``facing`` +1 or -1 keeps only the triangles whose signed image area has that sign
    (0: all of them; triangles of zero area never hold a run).

    Returns (row, first column, last column, triangle index) arrays. A row through a
    triangle is cut by its longest edge in y and by one of the two others, and the
    closed interval between the cuts holds exactly the centres inside or on the
    triangle: the same point sampling as a per-pixel edge test, with one test per row
    instead of per pixel (at training resolutions a triangle spans a row or two). An
    edge is cut with a formula symmetric in its endpoints, so the two triangles sharing
    it get bitwise the same x and no centre on it is lost between them.
    """
    width, height = size
    xs = np.asarray(xs, dtype=float)
    ys = np.asarray(ys, dtype=float)
    empty = np.zeros(0, np.int64)
    if xs.shape[1] == 0:
        return empty, empty, empty, empty
    # Pixel-centre bounding boxes; most small triangles hold none and leave here.
    x0 = np.ceil(np.minimum(np.minimum(xs[0], xs[1]), xs[2]) - _EDGE_TOL)
    x1 = np.floor(np.maximum(np.maximum(xs[0], xs[1]), xs[2]) + _EDGE_TOL)
    y0 = np.ceil(np.minimum(np.minimum(ys[0], ys[1]), ys[2]))
    y1 = np.floor(np.maximum(np.maximum(ys[0], ys[1]), ys[2]))
    np.maximum(y0, 0, out=y0)
    np.minimum(y1, height - 1, out=y1)
    np.maximum(x0, 0, out=x0)
    np.minimum(x1, width - 1, out=x1)
    area = (xs[1] - xs[0]) * (ys[2] - ys[0]) - (xs[2] - xs[0]) * (ys[1] - ys[0])
    drawn = area != 0 if facing == 0 else area * facing > 0
    keep = np.nonzero((x1 >= x0) & (y1 >= y0) & drawn)[0]
    if keep.size == 0:
        return empty, empty, empty, empty
    # Corners sorted by y: top (t), middle (m), bottom (b).
    xk, yk = xs[:, keep], ys[:, keep]
    order = np.argsort(yk, axis=0, kind="stable")
    xk = np.take_along_axis(xk, order, axis=0)
    yk = np.take_along_axis(yk, order, axis=0)
    first = y0[keep].astype(np.int64)
    n_rows = y1[keep].astype(np.int64) - first + 1
    out = [[], [], [], []]
    cuts = np.searchsorted(np.cumsum(n_rows), np.arange(_PAIRS_PER_CHUNK, n_rows.sum(), _PAIRS_PER_CHUNK))
    for part in np.split(np.arange(len(keep)), cuts):
        c = n_rows[part]
        total = int(c.sum())
        if total == 0:
            continue
        tri = np.repeat(part, c)
        row = first[tri] + (np.arange(total) - np.repeat(np.cumsum(c) - c, c))
        py = row.astype(float)
        xt, xm, xb = xk[0, tri], xk[1, tri], xk[2, tri]
        yt, ym, yb = yk[0, tri], yk[1, tri], yk[2, tri]
        # The short edge the row crosses: top-middle above the middle corner (or when
        # the bottom edge is horizontal), middle-bottom below it.
        upper = (py < ym) | (ym == yb)
        xa, ya = np.where(upper, xt, xm), np.where(upper, yt, ym)
        xc, yc = np.where(upper, xm, xb), np.where(upper, ym, yb)
        x_long = (xt * (yb - py) + xb * (py - yt)) / (yb - yt)
        x_short = (xa * (yc - py) + xc * (py - ya)) / (yc - ya)
        lo = np.maximum(np.ceil(np.minimum(x_long, x_short) - _EDGE_TOL), 0)
        hi = np.minimum(np.floor(np.maximum(x_long, x_short) + _EDGE_TOL), width - 1)
        ok = np.nonzero(hi >= lo)[0]
        out[0].append(row[ok])
        out[1].append(lo[ok].astype(np.int64))
        out[2].append(hi[ok].astype(np.int64))
        out[3].append(keep[tri[ok]])
    if not out[0]:
        return empty, empty, empty, empty
    return tuple(np.concatenate(parts) for parts in out)


def _span_coverage(rows, c0, c1, size) -> np.ndarray:
    """(H, W) number of runs covering each pixel: +1 at a run's start, -1 past its end,
    summed along the row."""
    width, height = size
    stride = width + 1
    index = np.concatenate([rows * stride + c0, rows * stride + c1 + 1])
    weight = np.concatenate([np.ones(len(rows)), -np.ones(len(rows))])
    diff = np.bincount(index, weight, minlength=height * stride).reshape(height, stride)
    return np.cumsum(diff[:, :width], axis=1)


# --- shading of the colour frames ---------------------------------------------------------

# Towards the light in camera coordinates (x right, y down, z forward): a lamp beside the
# lens, a little left of and above it, so that surfaces facing the camera are lit and
# the body's relief still shows.
LIGHT_FROM_CAMERA = np.array([-0.35, -0.5, -1.0]) / np.linalg.norm([-0.35, -0.5, -1.0])
AMBIENT = 0.3
DEFAULT_COLOUR = (150, 128, 112)  # RGB of an actor given no colours: a muted clothes tone
BACKGROUND_COLOUR = (128, 128, 128)


def face_colours(faces, vertex_colours=None, n_vertices=None) -> np.ndarray:
    """(F, 3) float base colour of every triangle: the mean of its corners' colours, or
    :data:`DEFAULT_COLOUR` when ``vertex_colours`` is None."""
    faces = np.asarray(faces)
    if vertex_colours is None:
        return np.broadcast_to(np.asarray(DEFAULT_COLOUR, float), (len(faces), 3))
    colours = np.asarray(vertex_colours, dtype=float)
    if colours.ndim != 2 or colours.shape[1] != 3 or (n_vertices is not None and len(colours) != n_vertices):
        raise PipelineError(f"vertex colours must be a (V, 3) array with one row per vertex, got shape {colours.shape}")
    return colours[faces].mean(axis=1)


def shade_faces(vertices, faces, camera: Camera, base_colours) -> np.ndarray:
    """(F, 3) uint8 Lambert-shaded colour of every triangle as ``camera`` sees it.

    Flat shading per triangle, two-sided (the inside of the mesh shows through its
    openings), lit from :data:`LIGHT_FROM_CAMERA` plus an ambient term.
    """
    v = np.asarray(vertices, dtype=float)
    normal = np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])
    length = np.linalg.norm(normal, axis=1)
    light = camera.R.T @ LIGHT_FROM_CAMERA  # in world coordinates
    cosine = np.abs(normal @ light) / np.maximum(length, 1e-300)
    intensity = AMBIENT + (1.0 - AMBIENT) * np.where(length > 0, cosine, 0.0)
    return np.clip(np.rint(base_colours * intensity[:, None]), 0, 255).astype(np.uint8)


def check_backgrounds(backgrounds, cameras) -> list[np.ndarray]:
    """One (H, W, 3) uint8 background per camera (None: plain grey)."""
    if backgrounds is None:
        return [np.full((c.height, c.width, 3), BACKGROUND_COLOUR, np.uint8) for c in cameras]
    backgrounds = list(backgrounds)
    if len(backgrounds) != len(cameras):
        raise PipelineError(f"{len(backgrounds)} backgrounds for {len(cameras)} cameras")
    out = []
    for cam, image in zip(cameras, backgrounds):
        image = np.asarray(image)
        if image.shape != (cam.height, cam.width, 3) or image.dtype != np.uint8:
            raise PipelineError(
                f"background of camera {cam.name!r} must be a "
                f"({cam.height}, {cam.width}, 3) uint8 image, got "
                f"{image.shape} {image.dtype}"
            )
        out.append(image)
    return out


def nearest_triangle(xs, ys, zs, rows, c0, c1, tri, size) -> np.ndarray:
    """(H, W) index of the nearest triangle at every pixel (-1: none), from the runs of
    :func:`_spans`: a z-buffer on the depth interpolated (as 1/z, which is affine in a
    pinhole image) at each pixel centre."""
    width, height = size
    owner = np.full(height * width, -1, np.int64)
    if len(rows) == 0:
        return owner.reshape(height, width)
    n = c1 - c0 + 1
    t = np.repeat(tri, n)
    px = (np.repeat(c0, n) + (np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n))).astype(float)
    py = np.repeat(rows, n).astype(float)
    x0, y0 = xs[0, t], ys[0, t]
    ex1, ey1 = xs[1, t] - x0, ys[1, t] - y0
    ex2, ey2 = xs[2, t] - x0, ys[2, t] - y0
    area = ex1 * ey2 - ex2 * ey1
    dx, dy = px - x0, py - y0
    l1 = np.clip((dx * ey2 - ex2 * dy) / area, 0.0, 1.0)
    l2 = np.clip((ex1 * dy - dx * ey1) / area, 0.0, 1.0)
    l0 = np.clip(1.0 - l1 - l2, 0.0, 1.0)
    inverse_depth = l0 / zs[0, t] + l1 / zs[1, t] + l2 / zs[2, t]
    pixel = py.astype(np.int64) * width + px.astype(np.int64)
    nearest = np.zeros(height * width)
    np.maximum.at(nearest, pixel, inverse_depth)
    win = inverse_depth >= nearest[pixel]
    owner[pixel[win]] = t[win]
    return owner.reshape(height, width)


class RasterRenderer:
    """Binary silhouettes of a mesh in every camera, at ``scale`` × the calibrated size.

    ``render(vertices, faces)`` takes world-space vertices (V, 3) and triangles (F, 3)
    (quads are split) and returns one (H, W) uint8 mask (0/255) per camera, in camera
    order. ``render_rgb(vertices, faces, backgrounds)`` also returns shaded colour frames
    composited over the backgrounds, with exactly the same masks. Usable as a context
    manager for symmetry with :class:`BpyRenderer`.
    """

    def __init__(self, cameras, scale: float = 1.0, max_chord_error: float = 0.05):
        cameras = list(cameras)
        if not cameras:
            raise PipelineError("no cameras to render with")
        self.scale = scale
        self.max_chord_error = max_chord_error
        self.cameras = [c.scaled(scale) for c in cameras]
        self._raster = [_CameraRaster(c) for c in self.cameras]
        self._topology = (None, 0)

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
        box, facing = _corners(vertices), self._facing(vertices, faces)
        return [self._render_one(r, vertices, faces, box, facing) for r in self._raster]

    def render_camera(self, index: int, vertices, faces) -> np.ndarray:
        vertices, faces = check_mesh(vertices, faces)
        return self._render_one(self._raster[index], vertices, faces, _corners(vertices), self._facing(vertices, faces))

    def _facing(self, vertices, faces) -> int:
        """Sign of the image area of triangles that face the camera, or 0 when back faces
        must be drawn too (cached for the last topology).

        Every line of sight through a closed, consistently oriented surface crosses it
        going in and coming out, so its front faces alone cover exactly the silhouette
        (self-intersections included), and the nearest surface is a front face unless
        skinning turned part of the mesh inside out. Half the triangles are skipped.
        """
        last, sign = self._topology
        if last is not None and np.array_equal(last, faces):
            return sign
        sign = 0
        if is_closed_and_oriented(faces):
            v0, v1, v2 = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
            volume = np.einsum("ij,ij->", v0, np.cross(v1, v2))
            # With x right, y down, z forward, a triangle whose normal (b-a)x(c-a) points
            # at the camera has a negative image area.
            sign = -int(np.sign(volume))
        self._topology = (faces.copy(), sign)
        return sign

    def render_rgb(self, vertices, faces, backgrounds=None, vertex_colours=None):
        """(masks, images): the masks of :meth:`render` and (H, W, 3) uint8 colour frames
        of the flat-shaded mesh (nearest surface wins) over the per-camera backgrounds.
        ``vertex_colours`` (V, 3) gives the mesh its colours (default: one clothes tone)."""
        vertices, faces = check_mesh(vertices, faces)
        backgrounds = check_backgrounds(backgrounds, self.cameras)
        base = face_colours(faces, vertex_colours, len(vertices))
        box, facing = _corners(vertices), self._facing(vertices, faces)
        masks, images = [], []
        for raster, background in zip(self._raster, backgrounds):
            cam = raster.camera
            xs, ys, zs, ids, clipped = self._triangles(raster, vertices, faces, box, depth=True)
            rows, c0, c1, tri = _spans(xs, ys, cam.size, 0 if clipped else facing)
            mask = np.zeros((cam.height, cam.width), np.uint8)
            if rows.size:
                mask[_span_coverage(rows, c0, c1, cam.size) > 0] = 255
            owner = nearest_triangle(xs, ys, zs, rows, c0, c1, tri, cam.size)
            covered = owner >= 0
            image = background.copy()
            image[covered] = shade_faces(vertices, faces, cam, base)[ids[owner[covered]]]
            masks.append(mask)
            images.append(image)
        return masks, images

    def _render_one(self, raster: _CameraRaster, vertices, faces, box, facing=0) -> np.ndarray:
        xs, ys, clipped = self._triangles(raster, vertices, faces, box)
        # A surface cut open by the frustum is no longer closed: draw both sides then.
        return _fill(xs, ys, raster.camera.size, facing=0 if clipped else facing)

    def _triangles(self, raster: _CameraRaster, vertices, faces, box, depth=False):
        """Corner pixel coordinates (3, T) of the triangles as drawn in the distorted
        image (clipped to the frustum, split where the lens bends their edges); with
        ``depth`` also their camera-space depths (3, T) and source face indices (T,);
        last whether any geometry was clipped away."""
        cam = raster.camera
        p = cam.to_camera(vertices)
        codes = raster.outcodes(p, cam.to_camera(box))
        if codes is not None:
            c = codes[faces]
            culled = (c[:, 0] & c[:, 1] & c[:, 2]) != 0
            partial = ~culled & ((c[:, 0] | c[:, 1] | c[:, 2]) != 0)
            whole_ids = np.nonzero(~culled & ~partial)[0]
            whole = faces[whole_ids]
            partial_ids = np.nonzero(partial)[0]
            clipped, source = _clip_triangles(p[faces[partial_ids]], raster.planes)
            clipped_ids = partial_ids[source]
        else:
            whole, whole_ids, clipped = faces, None, None
        uv = cam.project_camera_points(p)
        corners = np.ascontiguousarray(whole.T)
        xs, ys = uv[:, 0][corners], uv[:, 1][corners]
        zs = p[:, 2][corners] if depth else None
        ids = None
        if depth:
            ids = np.arange(len(faces)) if whole_ids is None else whole_ids
        if clipped is not None and len(clipped):
            uv_clipped = cam.project_camera_points(clipped)
            xs = np.concatenate([xs, uv_clipped[..., 0].T], axis=1)
            ys = np.concatenate([ys, uv_clipped[..., 1].T], axis=1)
            if depth:
                zs = np.concatenate([zs, clipped[..., 2].T], axis=1)
                ids = np.concatenate([ids, clipped_ids])
        if cam.has_distortion:
            # Only triangles long enough for the lens to bow their edges by more than the
            # tolerance need the exact check (see _distortion_bend).
            bend, sigma = raster.bend
            longest = sigma * np.sqrt(8 * self.max_chord_error / bend) if bend > 0 else np.inf
            extent = np.maximum(np.ptp(xs, axis=0), np.ptp(ys, axis=0))
            big = np.nonzero(extent * np.sqrt(2) > longest)[0]
            pieces = None
            if big.size:
                n_whole = len(whole)
                tris3 = p[whole[big[big < n_whole]]]
                if clipped is not None and len(clipped):
                    tris3 = np.concatenate([tris3, clipped[big[big >= n_whole] - n_whole]])
                tris2 = np.stack([xs[:, big].T, ys[:, big].T], axis=-1)
                pieces = _subdivide_curved(cam, tris3, tris2, big, self.max_chord_error)
            if pieces is not None:
                tris2, tris3, source = pieces
                small = np.ones(xs.shape[1], bool)
                small[big] = False
                xs = np.concatenate([xs[:, small], tris2[..., 0].T], axis=1)
                ys = np.concatenate([ys[:, small], tris2[..., 1].T], axis=1)
                if depth:
                    zs = np.concatenate([zs[:, small], tris3[..., 2].T], axis=1)
                    ids = np.concatenate([ids[small], ids[source]])
        xs, ys = np.ascontiguousarray(xs), np.ascontiguousarray(ys)
        clipped_any = codes is not None
        if depth:
            return xs, ys, zs, ids, clipped_any
        return xs, ys, clipped_any


def is_closed_and_oriented(faces) -> bool:
    """True when every edge of the triangles is shared by exactly two of them, traversed
    in opposite directions (a closed, consistently oriented surface)."""
    faces = np.asarray(faces, dtype=np.int64)
    if len(faces) == 0:
        return False
    n = int(faces.max()) + 1
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key = directed[:, 0] * n + directed[:, 1]
    reverse = directed[:, 1] * n + directed[:, 0]
    key_sorted = np.sort(key)
    if np.any(key_sorted[1:] == key_sorted[:-1]) or np.any(directed[:, 0] == directed[:, 1]):
        return False  # an edge used twice in one direction, or a degenerate face
    # Each directed edge must have its reverse.
    found = np.searchsorted(key_sorted, reverse)
    found = np.minimum(found, len(key_sorted) - 1)
    return bool(np.all(key_sorted[found] == reverse))


def _corners(vertices) -> np.ndarray:
    """The 8 corners of the axis-aligned bounding box of ``vertices``."""
    # Column by column: numpy reduces a (V, 3) array along axis 0 several times slower.
    lo = np.array([vertices[:, k].min() for k in range(3)])
    hi = np.array([vertices[:, k].max() for k in range(3)])
    return np.array([[(lo, hi)[i][0], (lo, hi)[j][1], (lo, hi)[k][2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
