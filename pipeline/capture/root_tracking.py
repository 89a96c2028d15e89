"""Where the body is: the root translation that cropping throws away (report, footnote 12).

The silhouettes are cropped to their bounding boxes before the pose is estimated, so the
pose comes without a position. The position is recovered from where the silhouettes sit
in the calibrated views, in two steps:

1. **Centroid triangulation** (no pose needed): the ray through each view's silhouette
   centroid (undistorted by the camera model) passes near the body's centre; the point
   closest to all rays in the least-squares sense is a first estimate. With three or more
   views, every pair proposes a point and the one most views agree with wins (RANSAC over
   pairs, exhaustive since rigs are small), so one bad view cannot drag it away.
2. **Pose-aware refinement**: with the estimated pose, the body's surface points relative
   to the root are known; the root translation t (three unknowns) is solved by
   Gauss-Newton so that the bounding boxes of the projected points match the observed
   silhouettes' boxes in every good view (optionally their centroids too). Box sides that
   touch the image border are left out (the person is cut off there). Residuals are
   scaled by depth / focal length, i.e. measured in metres, so near and far cameras
   count alike; with three or more views, a view whose residual stays far above the
   others' is dropped (leave-one-out).

Positions are the calibration world's (Z-up metres). :func:`world_to_asf_root` turns them
into the AMC root translation through the fixed mapping world (x, y, z) = ASF (x, −z, y)
× the skeleton's scale (docs/conventions.md), the inverse of what the renderer uses to place the
actor.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import ConvexHull

from ..cameras import Camera
from ..core import ASF_TO_WORLD, PipelineError

# Views with these flags have no usable silhouette at all.
UNUSABLE_FLAGS = ("missing", "unreadable", "empty", "too_large", "segmentation_failed")

BOX_SIDES = ("left", "top", "right", "bottom")


# --- what a silhouette tells -------------------------------------------------------------------


@dataclass
class SilhouetteObservation:
    """Centroid (u, v) and box (left, top, right, bottom) in pixel-edge coordinates, and
    which of the box's sides are trustworthy (not on the image border)."""

    centroid: np.ndarray
    box: np.ndarray
    valid_sides: np.ndarray  # (4,) bool
    area: int

    @property
    def clipped(self) -> bool:
        return not bool(np.all(self.valid_sides))


def observe_mask(mask) -> SilhouetteObservation | None:
    """Centroid and bounding box of a mask (nonzero = person), None when it is empty.

    The box is given at pixel edges (first column − 0.5 … last column + 0.5), which is
    where the projected outline of the body lies on average.
    """
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise PipelineError(f"a silhouette mask must be 2-D, got shape {mask.shape}")
    ys, xs = np.nonzero(mask)
    if xs.size == 0:
        return None
    height, width = mask.shape
    left, right, top, bottom = xs.min(), xs.max(), ys.min(), ys.max()
    box = np.array([left - 0.5, top - 0.5, right + 0.5, bottom + 0.5])
    valid = np.array([left > 0, top > 0, right < width - 1, bottom < height - 1])
    return SilhouetteObservation(np.array([xs.mean(), ys.mean()]), box, valid, int(xs.size))


def observations_from_points(cameras, points) -> dict:
    """What exact silhouettes of a point set would show: projected centroid and box per
    camera (used for synthetic data and to describe a body's extent)."""
    out = {}
    for cam in cameras:
        uv = cam.project(points)
        box = np.concatenate([uv.min(axis=0), uv.max(axis=0)])
        valid = np.array([box[0] > -0.5, box[1] > -0.5, box[2] < cam.width - 0.5, box[3] < cam.height - 0.5])
        out[cam.name] = SilhouetteObservation(uv.mean(axis=0), box, valid, len(uv))
    return out


# --- step 1: rays through the centroids ------------------------------------------------------


def closest_point_to_rays(origins, directions, weights=None) -> np.ndarray:
    """The point minimising Σ w_i · dist(point, ray_i)², rays given by origin and direction."""
    origins = np.asarray(origins, dtype=float).reshape(-1, 3)
    d = np.asarray(directions, dtype=float).reshape(-1, 3)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    w = np.ones(len(d)) if weights is None else np.asarray(weights, dtype=float)
    proj = np.eye(3) - d[:, :, None] * d[:, None, :]  # (V, 3, 3) removes the ray direction
    A = np.einsum("v,vij->ij", w, proj)
    b = np.einsum("v,vij,vj->i", w, proj, origins)
    if np.linalg.cond(A) > 1e10:
        raise PipelineError("the rays are (nearly) parallel: their closest point is undefined")
    return np.linalg.solve(A, b)


def ray_distances(point, origins, directions) -> np.ndarray:
    """Distance from ``point`` to each ray."""
    d = np.asarray(directions, dtype=float)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    v = np.asarray(point, dtype=float) - np.asarray(origins, dtype=float)
    return np.linalg.norm(v - np.sum(v * d, axis=-1, keepdims=True) * d, axis=-1)


@dataclass
class Triangulation:
    point: np.ndarray
    inliers: list[str]
    distances: dict  # camera → distance of the point from its centroid ray (m)


def triangulate_centroids(cameras, centroids: dict, inlier_distance: float = 0.15) -> Triangulation | None:
    """Least-squares point of the centroid rays of the views in ``centroids`` ({name: (u, v)}).

    With ≥ 3 views every pair proposes a point; the proposal within ``inlier_distance``
    (metres) of the most rays wins and is refitted on those rays. None if < 2 views.
    """
    by_name = {c.name: c for c in cameras}
    names = [n for n in centroids if centroids[n] is not None]
    if len(names) < 2:
        return None
    origins, dirs = [], []
    for n in names:
        o, d = by_name[n].rays(np.asarray(centroids[n], dtype=float))
        origins.append(o)
        dirs.append(d)
    origins, dirs = np.array(origins), np.array(dirs)
    chosen = np.arange(len(names))
    if len(names) >= 3:
        best = None
        for i, j in itertools.combinations(range(len(names)), 2):
            try:
                p = closest_point_to_rays(origins[[i, j]], dirs[[i, j]])
            except PipelineError:
                continue
            dist = ray_distances(p, origins, dirs)
            inl = np.nonzero(dist < inlier_distance)[0]
            score = (len(inl), -float(np.sum(np.minimum(dist, inlier_distance) ** 2)))
            if best is None or score > best[0]:
                best = (score, inl)
        if best is not None and len(best[1]) >= 2:
            chosen = best[1]
    try:
        point = closest_point_to_rays(origins[chosen], dirs[chosen])
    except PipelineError:
        return None
    dist = ray_distances(point, origins, dirs)
    return Triangulation(point, [names[k] for k in chosen], {n: float(dist[k]) for k, n in enumerate(names)})


# --- step 2: the root translation that explains the silhouettes -----------------------------


@dataclass
class RootFit:
    position: np.ndarray  # root, world metres
    residuals: dict  # camera → RMS residual of its box/centroid (metres)
    used: list[str]
    dropped: list[str] = field(default_factory=list)
    iterations: int = 0


def _convex_subset(points: np.ndarray, limit: int = 100) -> np.ndarray:
    """The points that can be box extremes: the hull vertices of a set larger than
    ``limit`` (a hull of a thousand points costs less than projecting them all at every
    iteration of every view)."""
    if len(points) <= limit:
        return points

    try:
        return points[ConvexHull(points).vertices]
    except Exception:  # flat or degenerate clouds: keep everything
        return points


class _CameraStack:
    """Cameras projecting together: each camera's rotation, translation, intrinsics and
    distortion stacked, so one call projects a point set in all of them (the per-call cost
    of numpy on a hundred points is what a per-camera loop pays)."""

    def __init__(self, cameras):
        self.names = [c.name for c in cameras]
        self.R = np.stack([c.R for c in cameras])
        self.t = np.stack([c.t for c in cameras])
        self.focal = np.stack([[c.K[0, 0], c.K[1, 1]] for c in cameras])
        self.centre = np.stack([[c.K[0, 2], c.K[1, 2]] for c in cameras])
        k = np.zeros((len(cameras), 12))
        for i, c in enumerate(cameras):
            k[i, : c.dist.size] = c.dist
        self.k = [k[:, i, None] for i in range(12)]
        # the rational and thin-prism terms are zero in most calibrations: skipped then
        self.rational, self.prism = bool(np.any(k[:, 5:8])), bool(np.any(k[:, 8:]))
        self.Rt = np.ascontiguousarray(self.R.transpose(0, 2, 1))

    @staticmethod
    def supports(cameras) -> bool:
        return all(c.dist.size != 14 for c in cameras)  # the tilted sensor: cv2 only

    def to_camera(self, points) -> np.ndarray:
        """(C, M, 3) camera coordinates of world points (M, 3) shared or (C, M, 3) per camera."""
        return np.matmul(np.asarray(points, dtype=float), self.Rt) + self.t[:, None, :]

    def project(self, points) -> np.ndarray:
        """(C, M, 2) pixels, as :meth:`pipeline.cameras.Camera.project` in each camera."""
        p = self.to_camera(points)
        z = p[..., 2]
        inv_z = np.divide(1.0, z, out=np.ones_like(z), where=z != 0)
        x, y = p[..., 0] * inv_z, p[..., 1] * inv_z
        k = self.k
        r2 = x * x + y * y
        r4 = r2 * r2
        a1 = 2 * x * y
        a2 = r2 + 2 * x * x
        a3 = r2 + 2 * y * y
        cdist = 1 + k[0] * r2 + k[1] * r4 + k[4] * (r4 * r2)
        if self.rational:
            cdist = cdist / (1 + k[5] * r2 + k[6] * r4 + k[7] * (r4 * r2))
        xd = x * cdist + k[2] * a1 + k[3] * a2
        yd = y * cdist + k[2] * a3 + k[3] * a1
        if self.prism:
            xd += k[8] * r2 + k[9] * r4
            yd += k[10] * r2 + k[11] * r4
        out = np.empty(p.shape[:-1] + (2,))
        out[..., 0] = xd * self.focal[:, 0, None] + self.centre[:, 0, None]
        out[..., 1] = yd * self.focal[:, 1, None] + self.centre[:, 1, None]
        return out


class RootRefiner:
    """Gauss-Newton on the root translation so projected body points match silhouettes.

    ``use``: "box" (bounding boxes; right for dense surface points such as mesh vertices),
    "centroid" (mean of projected points against the silhouette centroid; exact only
    when the observations are themselves centroids of projected points) or "both".
    ``stacked``: every view's residuals from one projection of the points in all cameras
    (:class:`_CameraStack`; the same equations, rounded differently), for the box only.
    """

    def __init__(
        self,
        use: str = "box",
        outlier_residual: float = 0.05,
        max_iterations: int = 30,
        tolerance: float = 1e-7,
        step: float = 1e-4,
        stacked: bool = False,
    ):
        if use not in ("box", "centroid", "both"):
            raise PipelineError(f"unknown refinement target {use!r}: box, centroid or both")
        self.use = use
        self.outlier_residual = outlier_residual
        self.max_iterations = max_iterations
        self.tolerance = tolerance
        self.step = step
        self.stacked = stacked

    def _stacked_residuals(self, stack: _CameraStack, obs, pts: np.ndarray, t, centre):
        """{camera: (residual vector, Jacobian)} of every camera of ``stack``, as
        :meth:`_residuals` gives them for the box, from two projections in all cameras."""
        depth = stack.to_camera((centre + t)[None])[:, 0, 2]
        if np.any(depth <= 0):
            raise PipelineError(f"camera {stack.names[int(np.argmin(depth))]!r}: the body is behind the camera")
        metres_per_px = depth[:, None] / stack.focal  # (C, 2)
        world = pts + t
        uv = stack.project(world)  # (C, N, 2)
        # (C, 4): the points at the left, top, right and bottom of each view
        idx = np.stack([uv[..., 0].argmin(1), uv[..., 1].argmin(1), uv[..., 0].argmax(1), uv[..., 1].argmax(1)], 1)
        h = self.step
        offsets = np.concatenate([np.eye(3) * h, -np.eye(3) * h])
        moved = stack.project((world[idx][:, :, None, :] + offsets).reshape(len(idx), -1, 3)).reshape(-1, 4, 6, 2)
        comp = np.array([0, 1, 0, 1])
        sides = np.arange(4)
        moved = np.where(comp[None, :, None] == 0, moved[..., 0], moved[..., 1])  # (C, 4, 6): the side's coordinate
        grad = (moved[..., :3] - moved[..., 3:]) / (2 * h)  # (C, 4, 3)
        extreme = np.take_along_axis(uv, idx[..., None], axis=1)[:, sides, comp]  # (C, 4)
        scale = metres_per_px[:, comp]
        out = {}
        for c, name in enumerate(stack.names):
            o = obs[name]
            keep = o.valid_sides
            out[name] = ((extreme[c] - o.box) * scale[c])[keep], (grad[c] * scale[c][:, None])[keep]
        return out

    def _solve_stacked(self, stack, cams, obs, pts, t0, centre, first=None):
        """:meth:`_solve` from :meth:`_stacked_residuals`; one SVD per step (the rank
        lstsq finds, to its own relative tolerance), and a converged solve reports the
        residuals before its last step, less than ``tolerance`` from the answer. ``first``:
        the stacked residuals at ``t0`` if already known (every leave-one-out trial starts
        from the same point)."""
        t = np.asarray(t0, dtype=float).copy()
        iterations, converged = 0, False
        for iterations in range(1, self.max_iterations + 1):
            if iterations == 1 and first is not None:
                parts = first
            else:
                parts = self._stacked_residuals(stack, obs, pts, t, centre)
            r = np.concatenate([parts[c.name][0] for c in cams])
            J = np.concatenate([parts[c.name][1] for c in cams])
            delta, _, rank, singular = np.linalg.lstsq(J, -r, rcond=None)
            if len(r) < 3 or rank < 3 or singular[-1] <= 1e-9:
                raise PipelineError(
                    f"too few silhouette constraints to place the body ({len(r)} usable box sides/centroid coordinates)"
                )
            t += delta
            if np.linalg.norm(delta) < self.tolerance:
                converged = True
                break
        if not converged:
            parts = self._stacked_residuals(stack, obs, pts, t, centre)
        residuals = {}
        for c in cams:
            r = parts[c.name][0]
            residuals[c.name] = float(np.sqrt(np.mean(r**2))) if r.size else 0.0
        return t, residuals, iterations

    def _residuals(self, cam: Camera, obs: SilhouetteObservation, pts: np.ndarray, t, centre_of_body):
        """Residual vector (metres) and its Jacobian (k, 3) for one view."""
        depth = float(cam.to_camera(centre_of_body + t)[2])
        if depth <= 0:
            raise PipelineError(f"camera {cam.name!r}: the body is behind the camera")
        metres_per_px = depth / np.array([cam.K[0, 0], cam.K[1, 1]])
        rows_r, rows_j = [], []
        world = pts + t
        uv = cam.project(world)
        h = self.step
        offsets = np.concatenate([np.eye(3) * h, -np.eye(3) * h])
        if self.use in ("box", "both"):
            idx = [np.argmin(uv[:, 0]), np.argmin(uv[:, 1]), np.argmax(uv[:, 0]), np.argmax(uv[:, 1])]
            # the four extremes' central differences in one projection
            moved_all = cam.project((world[idx][:, None, :] + offsets[None]).reshape(-1, 3)).reshape(4, 6, 2)
            for side, (k, comp) in enumerate(zip(idx, (0, 1, 0, 1))):
                if not obs.valid_sides[side]:
                    continue
                moved = moved_all[side, :, comp]
                grad = (moved[:3] - moved[3:]) / (2 * h)
                scale = metres_per_px[comp]
                rows_r.append((uv[k, comp] - obs.box[side]) * scale)
                rows_j.append(grad * scale)
        if self.use in ("centroid", "both") and not obs.clipped:
            mean = uv.mean(axis=0)
            # The mean's Jacobian, from the projection's at the points' mean (exact for
            # an affine camera, close for a body far from the lens).
            centre = world.mean(axis=0)
            moved = cam.project(centre + offsets)
            grad = (moved[:3] - moved[3:]) / (2 * h)  # (3, 2)
            for comp in (0, 1):
                scale = metres_per_px[comp]
                rows_r.append((mean[comp] - obs.centroid[comp]) * scale)
                rows_j.append(grad[:, comp] * scale)
        if not rows_r:
            return np.zeros(0), np.zeros((0, 3))
        return np.array(rows_r), np.array(rows_j)

    def _solve(self, cams, obs, pts, t0, centre, stack=None, first=None):
        """Gauss-Newton from ``t0``: (position, RMS residual per camera, iterations); with
        ``stack`` (a :class:`_CameraStack`), :meth:`_solve_stacked`."""
        if stack is not None:
            return self._solve_stacked(stack, cams, obs, pts, t0, centre, first)
        t = np.asarray(t0, dtype=float).copy()
        iterations = 0
        for iterations in range(1, self.max_iterations + 1):
            parts = [self._residuals(c, obs[c.name], pts, t, centre) for c in cams]
            r = np.concatenate([p[0] for p in parts])
            J = np.concatenate([p[1] for p in parts])
            if len(r) < 3 or np.linalg.matrix_rank(J, tol=1e-9) < 3:
                raise PipelineError(
                    f"too few silhouette constraints to place the body ({len(r)} usable box sides/centroid coordinates)"
                )
            delta = np.linalg.lstsq(J, -r, rcond=None)[0]
            t += delta
            if np.linalg.norm(delta) < self.tolerance:
                break
        residuals = {}
        for c in cams:
            r, _ = self._residuals(c, obs[c.name], pts, t, centre)
            residuals[c.name] = float(np.sqrt(np.mean(r**2))) if r.size else 0.0
        return t, residuals, iterations

    def fit(self, cameras, observations: dict, body_points, initial) -> RootFit:
        """Root position given ``observations`` {camera: SilhouetteObservation or None} and
        ``body_points`` (N, 3): body surface points relative to the root, world axes."""
        pts = np.asarray(body_points, dtype=float).reshape(-1, 3)
        centre = pts.mean(axis=0)  # of the whole body: it sets each view's depth
        if self.use == "box":
            pts = _convex_subset(pts)
        cams = [c for c in cameras if observations.get(c.name) is not None]
        if not cams:
            raise PipelineError("no view with a silhouette to place the body")
        stack = _CameraStack(cams) if self.stacked and self.use == "box" and _CameraStack.supports(cams) else None
        t, residuals, iterations = self._solve(cams, observations, pts, initial, centre, stack)
        dropped = []
        # Leave-one-out while some view disagrees with the others and ≥ 2 would remain.
        while len(cams) >= 3 and max(residuals.values()) > self.outlier_residual:
            trials = []
            shared = None
            if stack is not None:
                try:
                    shared = self._stacked_residuals(stack, observations, pts, t, centre)
                except PipelineError:  # each trial then meets it, and is skipped, as before
                    shared = None
            for c in cams:
                rest = [k for k in cams if k is not c]
                try:
                    trial = self._solve(rest, observations, pts, t, centre, stack, shared)
                except PipelineError:
                    continue
                trials.append((max(trial[1].values()), c, rest, trial))
            if not trials:
                break
            worst_rest, c, rest, trial = min(trials, key=lambda x: x[0])
            if worst_rest >= max(residuals.values()) * 0.5:
                break  # dropping one view does not make the others agree: no single outlier
            cams = rest
            t, residuals, iterations = trial
            dropped.append(c.name)
        all_residuals = dict(residuals)
        for name in dropped:
            cam = next(c for c in cameras if c.name == name)
            r, _ = self._residuals(cam, observations[name], pts, t, centre)
            all_residuals[name] = float(np.sqrt(np.mean(r**2))) if r.size else 0.0
        return RootFit(t, all_residuals, [c.name for c in cams], dropped, iterations)


# --- the whole take --------------------------------------------------------------------------


@dataclass
class RootTrack:
    frames: np.ndarray  # (F,) frame numbers
    positions: np.ndarray  # (F, 3) world metres; NaN where the body could not be placed
    centres: np.ndarray  # (F, 3) triangulated silhouette centres (NaN if < 2 views)
    residuals: list  # per frame {camera: metres}
    used: list  # per frame [camera names]
    method: list  # per frame "refined", "triangulated" or "lost"

    def asf(self, skeleton_scale: float) -> np.ndarray:
        return world_to_asf_root(self.positions, skeleton_scale)


class RootTracker:
    """Root translation per frame from silhouettes (and, when given, the posed body).

    Without body points the result is the triangulated silhouette centre moved by
    ``centre_offset`` (world metres, root − centre; zero by default), which is the
    pose-free fallback. ``max_iterations`` and ``tolerance`` (metres) end each Gauss-Newton
    solve of :class:`RootRefiner`; ``stacked`` solves it in all cameras at once.
    """

    def __init__(
        self,
        use: str = "box",
        inlier_distance: float = 0.15,
        outlier_residual: float = 0.05,
        centre_offset=(0.0, 0.0, 0.0),
        max_iterations: int = 30,
        tolerance: float = 1e-7,
        stacked: bool = False,
    ):
        self.use = use
        self.max_iterations = max_iterations
        self.tolerance = tolerance
        self.stacked = stacked
        self.inlier_distance = inlier_distance
        self.outlier_residual = outlier_residual
        self.centre_offset = centre_offset

    def locate(self, cameras, masks: dict, body_points=None, frame: int = 0, quality=None, previous=None):
        """One frame: (position or None, centre or None, RootFit or None, method)."""
        cameras = list(cameras)
        obs = {}
        for cam in cameras:
            mask = masks.get(cam.name)
            if mask is None or (quality is not None and quality.has(frame, cam.name, *UNUSABLE_FLAGS)):
                continue
            o = observe_mask(mask)
            if o is not None:
                obs[cam.name] = o
        # The centroid of a cut-off silhouette is biased; use those views only if needed.
        whole = {n: o.centroid for n, o in obs.items() if not o.clipped}
        if len(whole) < 2:
            whole = {n: o.centroid for n, o in obs.items()}
        tri = triangulate_centroids(cameras, whole, self.inlier_distance)
        centre = None if tri is None else tri.point
        if body_points is None:
            if centre is None:
                return None, None, None, "lost"
            if quality is not None:
                for name, d in tri.distances.items():
                    if name not in tri.inliers:
                        quality.add(
                            frame, name, "outlier_view", f"silhouette centroid ray misses the others by {d:.2f} m"
                        )
            return centre + np.asarray(self.centre_offset, float), centre, None, "triangulated"
        pts = np.asarray(body_points, dtype=float).reshape(-1, 3)
        if centre is not None:
            initial = centre - pts.mean(axis=0)
        elif previous is not None and np.all(np.isfinite(previous)):
            initial = np.asarray(previous, dtype=float)
        else:
            return None, centre, None, "lost"
        # Every view with a silhouette takes part: centroid rays of a real body do not
        # meet exactly, so the refinement, not the triangulation, judges outliers.
        refiner = RootRefiner(
            self.use, self.outlier_residual, self.max_iterations, self.tolerance, stacked=self.stacked
        )
        try:
            fit = refiner.fit(cameras, obs, pts, initial)
        except PipelineError:
            if centre is None:
                return None, None, None, "lost"
            return initial, centre, None, "triangulated"
        if quality is not None:
            for name in fit.dropped:
                quality.add(
                    frame,
                    name,
                    "outlier_view",
                    f"silhouette box disagrees with the other views by {fit.residuals[name]:.3f} m",
                )
        return fit.position, centre, fit, "refined"

    def track(self, cameras, frames, body_points=None, quality=None) -> RootTrack:
        """``frames``: iterable of (frame_number, {camera: mask or None}); ``body_points``:
        None, one (N, 3) array for every frame, or a callable frame_number → (N, 3)."""
        numbers, positions, centres, residuals, used, methods = [], [], [], [], [], []
        previous = None
        for number, masks in frames:
            if callable(body_points):
                pts = body_points(number)
            else:
                pts = body_points
            pos, centre, fit, how = self.locate(cameras, masks, pts, number, quality, previous)
            numbers.append(number)
            positions.append(np.full(3, np.nan) if pos is None else pos)
            centres.append(np.full(3, np.nan) if centre is None else centre)
            residuals.append({} if fit is None else fit.residuals)
            used.append([] if fit is None else fit.used)
            methods.append(how)
            if pos is not None:
                previous = pos
        return RootTrack(
            np.asarray(numbers, dtype=int),
            np.array(positions).reshape(-1, 3),
            np.array(centres).reshape(-1, 3),
            residuals,
            used,
            methods,
        )


# --- world ↔ ASF ------------------------------------------------------------------------------


def world_to_asf_root(world_positions, skeleton_scale: float) -> np.ndarray:
    """World metres (Z-up) → AMC root translation in ASF length units (Y-up).

    ``skeleton_scale`` is :attr:`pipeline.motion.acclaim.Skeleton.scale` (ASF units → metres).
    ASF_TO_WORLD is a rotation, so its inverse is its transpose: asf = world @ ASF_TO_WORLD.
    """
    if not skeleton_scale > 0:
        raise PipelineError(f"skeleton scale must be positive, got {skeleton_scale}")
    return np.asarray(world_positions, dtype=float) @ ASF_TO_WORLD / skeleton_scale


def body_points_from_pose(pose, frame_index: int, samples_per_bone: int = 5) -> np.ndarray:
    """Points along every bone of an FK :class:`pipeline.motion.kinematics.Pose` frame, relative to
    the root, in world axes: a coarse stand-in for the body surface when no mesh is posed."""
    starts = pose.starts[frame_index]
    ends = pose.ends[frame_index]
    root = pose.starts[frame_index, 0]
    s = np.linspace(0.0, 1.0, samples_per_bone)[:, None, None]
    pts = (starts[None] + s * (ends - starts)[None]).reshape(-1, 3) - root
    return pts @ ASF_TO_WORLD.T
