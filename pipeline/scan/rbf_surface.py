"""A watertight actor mesh from a scanned point cloud: the RBF implicit surface of §4.2.

The surface is the zero set of S(x) = p(x) + Σ γ_i ψ(|x − x_i|) (eq. 5) with the
biharmonic ψ(r) = r and a linear p, fitted through the scan points (f = 0) and through
points pushed ± d along the normals (f = ± d) by solving system (6) with the
orthogonality conditions (7). Dense solving is O(N³), so, as FastRBF does, the fit is
made fast by reducing the centres and by splitting the work:

* the scan is cleaned (statistical outliers, tiny detached clusters), normals come from
  PCA of the k nearest neighbours and are oriented consistently by propagation along a
  minimum spanning tree (Hoppe et al. 1992), each connected piece pointing outwards by
  the divergence theorem (Σ n·(x − c) ∝ 3 × volume > 0);
* the points are averaged in small voxels (separately per normal direction, so the two
  sides of a finger never merge) - centre reduction that also averages away noise - and
  each centre is moved onto a least-squares quadric of the scan around it;
* a *global* RBF on a greedy subset of centres (FastRBF's greedy loop: fit, evaluate the
  residual at every constraint, add the worst) gives the body's shape, closes holes the
  scanner never saw (soles, the top of the head) and, with constraints on an enclosing
  box, keeps the far field positive;
* a partition of unity of *local* RBFs, each eq. (5)-(7) on the centres within its
  sphere, adds the detail the global fit misses; Wendland weights blend them and the
  blend fades out away from the data.

The zero level set is extracted with marching cubes on a regular grid; only its largest
connected component is kept, oriented outwards, and checked closed by edge counting.
The fitting error of eq. (9) is measured at the scan points and their off-surface
points, the evaluation error of eq. (10) between S and the sampled grid.
"""

from __future__ import annotations

import contextlib
import time

import numpy as np
from scipy import linalg, ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components, minimum_spanning_tree
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist

from ..core import PipelineError

MIN_FIT_POINTS = 50
# A tiny diagonal term keeps (6) solvable when two centres (nearly) coincide; the noise
# itself is averaged away by the centre reduction, not by smoothing the interpolant.
_JITTER = 1e-6
_DOP_DIRECTIONS = np.array([d for d in np.ndindex(3, 3, 3) if d > (1, 1, 1)], float) - 1.0
_DOP_DIRECTIONS /= np.linalg.norm(_DOP_DIRECTIONS, axis=1, keepdims=True)


def _single_thread_blas():
    try:
        # deferred: optional or slow-loading: only this step needs it
        from threadpoolctl import threadpool_limits
    except ImportError:  # optional: only a speed-up
        return contextlib.nullcontext()
    return threadpool_limits(1)


# --------------------------------------------------------------------------- point cleaning


def remove_outliers(points, k: int = 16, ratio: float = 3.0, plane_ratio: float = 2.5, min_cluster: float = 0.002):
    """Boolean mask of points to keep.

    A point is an outlier when its mean distance to its k nearest neighbours is more than
    ``ratio`` times the median one, when it lies more than ``plane_ratio`` spacings off
    the plane through those neighbours, or when it belongs to a cluster (neighbours closer
    than 4 × the typical spacing) holding less than ``min_cluster`` of the points. The
    test is a ratio, not a deviation: a scan's density legitimately varies a few times
    (grazing views), while stray returns sit far from everything.
    """
    points = np.asarray(points, float)
    n = len(points)
    k = min(k, n - 1)
    tree = cKDTree(points)
    dist, idx = tree.query(points, k + 1, workers=-1)
    mean = dist[:, 1:].mean(axis=1)
    keep = mean <= ratio * np.median(mean)
    spacing = np.median(dist[:, 1])
    # Off the surface yet close to it: far from the plane through its neighbours.
    nbrs = points[idx[:, 1:]]
    centroid = nbrs.mean(axis=1)
    centred = nbrs - centroid[:, None]
    _, vecs = np.linalg.eigh(np.einsum("nki,nkj->nij", centred, centred))
    height = np.abs(np.einsum("ij,ij->i", vecs[:, :, 0], points - centroid))
    keep &= height <= max(plane_ratio * spacing, 5.0 * np.median(height))
    rows = np.repeat(np.arange(n), k)
    cols = idx[:, 1:].ravel()
    close = (dist[:, 1:].ravel() <= 4.0 * spacing) & keep[rows] & keep[cols]
    graph = coo_matrix((np.ones(close.sum()), (rows[close], cols[close])), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    sizes = np.bincount(labels[keep], minlength=labels.max() + 1)
    keep &= sizes[labels] >= max(10, min_cluster * keep.sum())
    return keep


def estimate_normals(points, k: int = 16):
    """Unit normals (unoriented) from PCA of each point's k nearest neighbours."""
    points = np.asarray(points, float)
    k = min(k, len(points) - 1)
    _, idx = cKDTree(points).query(points, k + 1, workers=-1)
    nbrs = points[idx]
    centred = nbrs - nbrs.mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", centred, centred)
    _, vecs = np.linalg.eigh(cov)
    return vecs[:, :, 0], idx


def orient_normals(points, normals, neighbours):
    """Flip normals to a consistent outward orientation.

    Propagates along the minimum spanning tree of the neighbour graph, weighting an edge
    by how much the normals disagree and how far the edge leaves the tangent planes (so
    the tree does not jump between two close, facing sheets such as the inner thighs).
    Each connected piece is then turned outwards by the sign of Σ n·(x − c).
    """
    points = np.asarray(points, float)
    normals = np.array(normals, float)
    n = len(points)
    rows = np.repeat(np.arange(n), neighbours.shape[1] - 1)
    cols = neighbours[:, 1:].ravel()
    edge = points[cols] - points[rows]
    length = np.linalg.norm(edge, axis=1)
    good = length > 0
    rows, cols, edge, length = rows[good], cols[good], edge[good], length[good]
    unit = edge / length[:, None]
    ni, nj = normals[rows], normals[cols]
    weight = (
        1.0
        - np.abs(np.einsum("ij,ij->i", ni, nj))
        + 0.5 * (np.abs(np.einsum("ij,ij->i", ni, unit)) + np.abs(np.einsum("ij,ij->i", nj, unit)))
        + 1e-6
    )
    graph = coo_matrix((weight, (rows, cols)), shape=(n, n)).tocsr()
    graph = graph.maximum(graph.T)
    tree = minimum_spanning_tree(graph)
    n_parts, labels = connected_components(tree, directed=False)
    # One breadth-first pass from a virtual node joined to the first point of every part.
    roots = np.unique(labels, return_index=True)[1]
    tree = tree.tocoo()
    joined = coo_matrix(
        (
            np.concatenate([tree.data, np.ones(len(roots))]),
            (np.concatenate([tree.row, np.full(len(roots), n)]), np.concatenate([tree.col, roots])),
        ),
        shape=(n + 1, n + 1),
    ).tocsr()
    _, pred = breadth_first_order(joined, n, directed=False)
    parent = pred[:n].copy()
    parent[parent >= n] = np.nonzero(parent >= n)[0]
    parent[parent < 0] = np.nonzero(parent < 0)[0]
    # sign of each point relative to its part's root = product of edge flips along the
    # path; pointer doubling computes all the products at once.
    flip = np.where(np.einsum("ij,ij->i", normals, normals[parent]) < 0, -1.0, 1.0)
    ancestor = parent.copy()
    while not np.all(ancestor[ancestor] == ancestor):
        flip = flip * flip[ancestor]
        ancestor = ancestor[ancestor]
    normals *= flip[:, None]
    centre = points.mean(axis=0)
    for part in range(n_parts):
        members = labels == part
        vote = np.einsum("ij,ij->", normals[members], points[members] - centre)
        if vote < 0:
            normals[members] *= -1.0
    return normals


# --------------------------------------------------------------------------- RBF algebra


def _solve_rbf(centres, values, jitter):
    """Solve system (6): [[A + εI, P], [Pᵀ, 0]] [γ; c] = [f; 0] for ψ(r) = r, linear p."""
    n = len(centres)
    system = np.zeros((n + 4, n + 4))
    system[:n, :n] = cdist(centres, centres)
    system[np.arange(n), np.arange(n)] += jitter
    system[:n, n] = 1.0
    system[:n, n + 1 :] = centres
    system[n, :n] = 1.0
    system[n + 1 :, :n] = centres.T
    rhs = np.concatenate([values, np.zeros(4)])
    try:
        solution = linalg.solve(system, rhs, assume_a="sym", check_finite=False)
    except (linalg.LinAlgError, ValueError):
        solution = linalg.lstsq(system, rhs, check_finite=False)[0]
    if not np.all(np.isfinite(solution)):
        solution = linalg.lstsq(system, rhs, check_finite=False)[0]
    return solution[:n], solution[n:]


def _eval_rbf(x, centres, gamma, poly, chunk: int = 4096):
    out = np.empty(len(x))
    for start in range(0, len(x), chunk):
        q = x[start : start + chunk]
        out[start : start + chunk] = cdist(q, centres) @ gamma + poly[0] + q @ poly[1:]
    return out


def _wendland(r):
    r = np.clip(r, 0.0, 1.0)
    return (1.0 - r) ** 4 * (4.0 * r + 1.0)


def _voxel_reduce(points, normals, size, extra=None):
    """Average points and normals per voxel and normal direction (centre reduction)."""
    voxel = np.floor((points - points.min(axis=0)) / size).astype(np.int64)
    axis = np.argmax(np.abs(normals), axis=1)
    facing = axis * 2 + (normals[np.arange(len(normals)), axis] > 0)
    dims = voxel.max(axis=0) + 1
    key = ((voxel[:, 0] * dims[1] + voxel[:, 1]) * dims[2] + voxel[:, 2]) * 6 + facing
    _, group, counts = np.unique(key, return_inverse=True, return_counts=True)
    m = len(counts)

    def mean(values):
        return np.stack([np.bincount(group, values[:, j], m) for j in range(values.shape[1])], axis=1) / counts[:, None]

    p = mean(points)
    nrm = mean(normals)
    length = np.linalg.norm(nrm, axis=1)
    ok = length > 0.3  # normals that cancel out mean an unreliable cluster
    nrm = nrm[ok] / length[ok, None]
    out = [p[ok], nrm]
    if extra is not None:
        out.append(np.bincount(group, extra, m)[ok] / counts[ok])
    return out


def _project_to_quadrics(centres, normals, points, point_normals, tree, radius, k: int = 48):
    """Move each centre onto a weighted quadric fitted to the scan points around it.

    Interpolating voxel means keeps a fraction of the scan noise as small bumps; a local
    least-squares height field h(u, v) = a + b u + c v + d u² + e uv + f v² in the centre's
    tangent frame averages over several voxels without flattening curved parts. Points
    facing away (the other side of a finger) take no part.
    """
    k = min(k, len(points))
    dist, idx = tree.query(centres, k, workers=-1)
    helper = np.where(np.abs(normals[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
    t1 = np.cross(normals, helper)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(normals, t1)
    rel = points[idx] - centres[:, None]
    u = np.einsum("nkj,nj->nk", rel, t1)
    v = np.einsum("nkj,nj->nk", rel, t2)
    h = np.einsum("nkj,nj->nk", rel, normals)
    facing = np.einsum("nkj,nj->nk", point_normals[idx], normals) > 0.5
    w = np.exp(-(u**2 + v**2) / radius**2) * facing * (dist < 3 * radius)
    basis = np.stack([np.ones_like(u), u, v, u * u, u * v, v * v], axis=-1)
    lhs = np.einsum("nk,nki,nkj->nij", w, basis, basis)
    rhs = np.einsum("nk,nki,nk->ni", w, basis, h)
    lhs[:, np.arange(6), np.arange(6)] += 1e-9 * radius**4
    ok = (facing.sum(axis=1) >= 12) & (np.linalg.cond(lhs) < 1e12)
    coef = np.zeros((len(centres), 6))
    coef[ok] = np.linalg.solve(lhs[ok], rhs[ok][..., None])[..., 0]
    ok &= np.abs(coef[:, 0]) < radius  # a fit far from its centre is not trusted
    coef[~ok] = 0.0
    moved = centres + coef[:, :1] * normals
    tilted = normals - coef[:, 1:2] * t1 - coef[:, 2:3] * t2
    tilted /= np.linalg.norm(tilted, axis=1, keepdims=True)
    return moved, tilted


def _off_surface_offsets(points, normals, offset, tree):
    """Per point, the largest d ≤ offset such that p ± d n is still nearest to p (Carr et al.)."""
    d = np.full(len(points), offset)
    for _ in range(4):
        bad = np.zeros(len(points), dtype=bool)
        for sign in (1.0, -1.0):
            q = points + sign * d[:, None] * normals
            dist, _ = tree.query(q, workers=-1)
            bad |= dist < 0.9 * d
        if not np.any(bad):
            break
        d[bad] *= 0.5
    return d


# --------------------------------------------------------------------------- the estimator


class RBFSurface:
    """Implicit surface of a point cloud (fit), sampled to a closed triangle mesh (mesh).

    Scales are relative to the scan's point spacing ``s`` (median nearest-neighbour
    distance after cleaning) so that the same settings work for any units and density:
    ``reduction`` × s is the centre-reduction voxel, ``offset`` × s the off-surface
    distance, ``cell`` × s the partition-of-unity cell, ``grid`` × s the marching-cubes
    step (never finer than 1/``max_grid`` of the largest extent).
    """

    def __init__(
        self,
        k_neighbours: int = 16,
        outlier_ratio: float = 3.0,
        reduction: float = 3.0,
        offset: float = 3.0,
        cell: float = 8.0,
        cell_overlap: float = 1.4,
        global_centres: int = 1500,
        max_global_centres: int = 3000,
        greedy_rounds: int = 1,
        refine: bool = True,
        grid: float = 1.6,
        max_grid: int = 400,
        error_samples: int = 20000,
        seed: int = 0,
        verbose: bool = False,
    ):
        self.k_neighbours = k_neighbours
        self.outlier_ratio = outlier_ratio
        self.reduction = reduction
        self.offset = offset
        self.cell = cell
        self.cell_overlap = cell_overlap
        self.global_centres = global_centres
        self.max_global_centres = max_global_centres
        self.greedy_rounds = greedy_rounds
        self.refine = refine
        self.grid = grid
        self.max_grid = max_grid
        self.error_samples = error_samples
        self.seed = seed
        self.verbose = verbose

    # ---- progress
    def _log(self, message):
        if self.verbose:
            elapsed = time.perf_counter() - self._t0
            print(f"[{elapsed:6.1f}s] {message}", flush=True)

    # ---- fitting
    def fit(self, points, normals=None):
        """Fit S to the scan ``points`` (n, 3); ``normals`` (n, 3) if known and oriented outwards."""
        # Threaded BLAS on a shared two-core machine can be ten times slower than one thread.
        with _single_thread_blas():
            return self._fit(points, normals)

    def _fit(self, points, normals):
        self._t0 = time.perf_counter()
        points = np.asarray(points, float)
        if points.ndim != 2 or points.shape[1] != 3:
            raise PipelineError(f"points must be an (n, 3) array, got shape {points.shape}")
        if not np.all(np.isfinite(points)):
            raise PipelineError("points contain NaN or infinite coordinates")
        if len(points) < MIN_FIT_POINTS:
            raise PipelineError(f"only {len(points)} points; at least {MIN_FIT_POINTS} are needed to fit a surface")
        lo, hi = points.min(axis=0), points.max(axis=0)
        self.centre_ = 0.5 * (lo + hi)
        self.scale_ = float(np.max(hi - lo))
        if self.scale_ <= 0:
            raise PipelineError("all points coincide")
        x = (points - self.centre_) / self.scale_

        keep = remove_outliers(x, self.k_neighbours, self.outlier_ratio)
        self.n_input_ = len(x)
        self.n_removed_ = int((~keep).sum())
        x = x[keep]
        if len(x) < MIN_FIT_POINTS:
            raise PipelineError(f"only {len(x)} points remain after removing outliers")
        self._log(f"{self.n_input_} points, {self.n_removed_} outliers removed")
        given = None
        if normals is not None:
            given = np.asarray(normals, float)
            if given.shape != points.shape or not np.all(np.isfinite(given)):
                raise PipelineError(f"normals must be a finite {points.shape} array like the points")
            given = given[keep]
        x, given = self._thin(x, given)

        if given is None:
            nrm, neighbours = estimate_normals(x, self.k_neighbours)
            nrm = orient_normals(x, nrm, neighbours[:, : min(11, neighbours.shape[1])])
            self._log("normals estimated (PCA) and oriented (spanning tree)")
        else:
            nrm = given / np.maximum(np.linalg.norm(given, axis=1, keepdims=True), 1e-300)
            if np.einsum("ij,ij->", nrm, x - x.mean(axis=0)) < 0:
                nrm = -nrm  # consistently inward: a convention, not an error
        tree = cKDTree(x)
        spacing = float(np.median(tree.query(x, 2, workers=-1)[0][:, 1]))
        self.spacing_ = spacing * self.scale_
        # Where the scanner saw nothing (soles, the top of the head) the fit is free to
        # bulge; nothing may reach beyond the data's 26-sided bounding polytope.
        self.cap_directions_ = _DOP_DIRECTIONS
        extent = x @ _DOP_DIRECTIONS.T
        self.cap_low_ = extent.min(axis=0) - spacing
        self.cap_high_ = extent.max(axis=0) + spacing
        self.points_ = x * self.scale_ + self.centre_
        self.normals_ = nrm

        # Centre reduction: averaged points and normals, off-surface distances per centre.
        offsets = _off_surface_offsets(x, nrm, self.offset * spacing, tree)
        red_p, red_n, red_d = _voxel_reduce(x, nrm, self.reduction * spacing, offsets)
        if self.refine:
            red_p, red_n = _project_to_quadrics(red_p, red_n, x, nrm, tree, self.reduction * spacing)
        self._log(f"spacing {self.spacing_:.4g}, {len(red_p)} reduced centres")
        self._fit_global(x, red_p, red_n, red_d, spacing)
        self._fit_local(red_p, red_n, red_d, spacing)

        # Fitting error (eq. 9) at scan points (f = 0) and their off-surface points (f = ±d),
        # on a random sample when the scan is large.
        rng = np.random.default_rng(self.seed)
        sample = np.sort(rng.permutation(len(x))[: self.error_samples])
        xs, ds, ns = x[sample], offsets[sample], nrm[sample]
        on = self._evaluate_scaled(xs)
        off = self._evaluate_scaled(np.vstack([xs + ds[:, None] * ns, xs - ds[:, None] * ns]))
        target = np.concatenate([ds, -ds])
        errors = np.concatenate([np.abs(on), np.abs(off - target)]) * self.scale_
        self.fit_error_max_ = float(errors.max())
        self.fit_error_rms_ = float(np.sqrt(np.mean(errors**2)))
        self.surface_error_mean_ = float(np.mean(np.abs(on)) * self.scale_)
        self._x_on = x
        self._x_sample = xs
        self._s_sample = on
        self._log(
            f"fitting error (eq. 9) at {len(sample)} scan points and their off-surface "
            f"points: max {self.fit_error_max_:.4g}, rms "
            f"{self.fit_error_rms_:.4g}, mean |S| at scan points {self.surface_error_mean_:.4g}"
        )
        return self

    def _thin(self, x, normals):
        """Average a scan far denser than the finest grid allowed down to that grid's scale.

        The costs grow with the density while the mesh cannot show more detail than the
        grid step (at least 1/max_grid of the extent), so extra points only cost time.
        """
        finest = 1.0 / (self.max_grid * self.grid)  # scaled units: the extent is 1
        spacing = float(np.median(cKDTree(x).query(x, 2, workers=-1)[0][:, 1]))
        if spacing >= 0.7 * finest:
            return x, normals
        voxel = np.floor((x - x.min(axis=0)) / finest).astype(np.int64)
        _, group, counts = np.unique(voxel, axis=0, return_inverse=True, return_counts=True)
        group = group.ravel()

        def mean(values):
            return np.stack([np.bincount(group, values[:, j], len(counts)) for j in range(3)], axis=1) / counts[:, None]

        thinned = mean(x)
        self._log(
            f"{len(x)} points averaged to {len(thinned)} (spacing {spacing * self.scale_:.3g} "
            f"is finer than the grid can show)"
        )
        if normals is None:
            return thinned, None
        averaged = mean(normals)
        ok = np.linalg.norm(averaged, axis=1) > 1e-6
        return thinned[ok], averaged[ok]

    def _fit_global(self, x, red_p, red_n, red_d, spacing):
        lo, hi = x.min(axis=0), x.max(axis=0)
        margin = 0.25 * (hi - lo) + 10 * spacing
        box_lo, box_hi = lo - margin, hi + margin
        # Far-field constraints on an enclosing box: f = distance to the data (outside).
        g = np.linspace(0.0, 1.0, 6)
        grid = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
        grid = grid[np.any((grid == 0) | (grid == 1), axis=1)]
        far = box_lo + grid * (box_hi - box_lo)
        far_f = cKDTree(red_p).query(far, workers=-1)[0]

        pool_x = np.vstack([red_p, red_p + red_d[:, None] * red_n, red_p - red_d[:, None] * red_n])
        pool_f = np.concatenate([np.zeros(len(red_p)), red_d, -red_d])
        n_red = len(red_p)
        rng = np.random.default_rng(self.seed)
        # Initial centres: one reduced point per coarse voxel, with its two off-surface points.
        area = len(red_p) * (self.reduction * spacing) ** 2
        size = np.sqrt(area / max(self.global_centres / 3, 1))
        voxel = np.floor((red_p - lo) / size).astype(np.int64)
        _, first = np.unique(voxel, axis=0, return_index=True)
        chosen = np.concatenate([first, first + n_red, first + 2 * n_red])
        for round_ in range(self.greedy_rounds + 1):
            centres = np.vstack([pool_x[chosen], far])
            values = np.concatenate([pool_f[chosen], far_f])
            gamma, poly = _solve_rbf(centres, values, _JITTER * spacing)
            residual = np.full(len(pool_x), -1.0)
            check = rng.permutation(len(pool_x))[: 2 * self.error_samples]
            residual[check] = np.abs(_eval_rbf(pool_x[check], centres, gamma, poly) - pool_f[check])
            self._log(
                f"global RBF: {len(centres)} centres, residual at {len(check)} constraints: "
                f"max {residual.max() * self.scale_:.4g}, "
                f"mean {residual[check].mean() * self.scale_:.4g}"
            )
            room = self.max_global_centres - len(centres)
            if round_ == self.greedy_rounds or room <= 0 or residual.max() < spacing:
                break
            residual[chosen] = -1.0
            add = np.argsort(residual)[::-1][: min(room, len(chosen) // 2)]
            add = add[residual[add] > spacing]
            if len(add) == 0:
                break
            chosen = np.concatenate([chosen, add])
        self.global_centres_ = centres
        self.global_gamma_ = gamma
        self.global_poly_ = poly
        # The global part is used through its samples on a coarse grid (trilinear), a fast
        # evaluation that the local fits then correct, since they fit residuals against it.
        step = 0.5 * size
        self.coarse_origin_ = box_lo
        self.coarse_step_ = step
        shape = np.ceil((box_hi - box_lo) / step).astype(int) + 1
        axes = [box_lo[i] + step * np.arange(shape[i]) for i in range(3)]
        nodes = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        self.coarse_values_ = _eval_rbf(nodes, centres, gamma, poly).reshape(shape)
        self._log(f"global RBF sampled on a {shape[0]}x{shape[1]}x{shape[2]} grid")

    def _global_scaled(self, x):
        coords = ((x - self.coarse_origin_) / self.coarse_step_).T
        return ndimage.map_coordinates(self.coarse_values_, coords, order=1, mode="nearest")

    def _fit_local(self, red_p, red_n, red_d, spacing):
        size = self.cell * spacing
        radius = self.cell_overlap * size
        lo = red_p.min(axis=0)
        cells = np.unique(np.floor((red_p - lo) / size).astype(np.int64), axis=0)
        centres = lo + (cells + 0.5) * size
        tree = cKDTree(red_p)
        members = tree.query_ball_point(centres, radius, workers=-1)
        red_g = self._global_scaled(red_p)
        out_p = red_p + red_d[:, None] * red_n
        in_p = red_p - red_d[:, None] * red_n
        out_r = red_d - self._global_scaled(out_p)
        in_r = -red_d - self._global_scaled(in_p)
        fits = []
        for centre, idx in zip(centres, members):
            if len(idx) < 10:
                continue
            idx = np.asarray(idx)
            c = np.vstack([red_p[idx], out_p[idx], in_p[idx]])
            f = np.concatenate([-red_g[idx], out_r[idx], in_r[idx]])
            gamma, poly = _solve_rbf(c, f, _JITTER * spacing)
            fits.append((centre, c, gamma, poly))
        self.cell_radius_ = radius
        self.cells_ = fits
        self.cell_centres_ = np.array([f[0] for f in fits]).reshape(-1, 3)
        self._log(f"partition of unity: {len(fits)} local RBFs (mean {np.mean([len(f[1]) for f in fits]):.0f} centres)")

    # ---- evaluation
    def _evaluate_scaled(self, x):
        value = self._global_scaled(x)
        num = np.zeros(len(x))
        den = np.zeros(len(x))
        tree = cKDTree(x)
        for centre, c, gamma, poly in self.cells_:
            idx = tree.query_ball_point(centre, self.cell_radius_)
            if not idx:
                continue
            idx = np.asarray(idx)
            q = x[idx]
            w = _wendland(np.linalg.norm(q - centre, axis=1) / self.cell_radius_)
            num[idx] += w * _eval_rbf(q, c, gamma, poly)
            den[idx] += w
        return np.maximum(value + num / np.maximum(den, self._weight_floor), self._cap_scaled(x))

    def _cap_scaled(self, x):
        """Positive outside the bounding polytope (a lower bound of the distance to it)."""
        out = np.full(len(x), -np.inf)
        for d, lo, hi in zip(self.cap_directions_, self.cap_low_, self.cap_high_):
            t = x @ d
            out = np.maximum(out, np.maximum(t - hi, lo - t))
        return out

    _weight_floor = 0.05

    def evaluate(self, points):
        """S at ``points`` (n, 3) in the input units: < 0 inside, > 0 outside."""
        x = (np.asarray(points, float) - self.centre_) / self.scale_
        return self._evaluate_scaled(x) * self.scale_

    # ---- extraction
    def sample_grid(self, spacing=None):
        """S on a regular grid: (values, origin, step) in input units."""
        x_on = self._x_on
        step = self.grid * self.spacing_ / self.scale_ if spacing is None else spacing / self.scale_
        lo, hi = x_on.min(axis=0), x_on.max(axis=0)
        step = max(step, float(np.max(hi - lo)) / self.max_grid)
        pad = 3 * step + self.offset * self.spacing_ / self.scale_
        origin = lo - pad
        shape = np.ceil((hi + pad - origin) / step).astype(int) + 1
        axes = [origin[i] + step * np.arange(shape[i]) for i in range(3)]
        values = self._sample_global(axes, shape)
        # Local corrections only near the data: beyond the band the global part rules.
        # The zero set stays within about the off-surface distance of the data.
        width = max(2.5 * step, 1.5 * self.offset * self.spacing_ / self.scale_)
        band = self._band(x_on, origin, step, shape, width)
        num = np.zeros(shape)
        den = np.zeros(shape)
        r_cells = int(np.ceil(self.cell_radius_ / step))
        for centre, c, gamma, poly in self.cells_:
            ijk = np.round((centre - origin) / step).astype(int)
            lo_i = np.maximum(ijk - r_cells, 0)
            hi_i = np.minimum(ijk + r_cells + 1, shape)
            sub = band[lo_i[0] : hi_i[0], lo_i[1] : hi_i[1], lo_i[2] : hi_i[2]]
            local = np.argwhere(sub)
            if len(local) == 0:
                continue
            q = origin + (local + lo_i) * step
            r = np.linalg.norm(q - centre, axis=1) / self.cell_radius_
            inside = r < 1.0
            local, q, r = local[inside], q[inside], r[inside]
            w = _wendland(r)
            gi = tuple((local + lo_i).T)
            num[gi] += w * _eval_rbf(q, c, gamma, poly)
            den[gi] += w
        values += num / np.maximum(den, self._weight_floor)
        for i in range(shape[0]):
            plane = np.stack(np.meshgrid(axes[0][i : i + 1], axes[1], axes[2], indexing="ij"), -1)
            values[i] = np.maximum(values[i], self._cap_scaled(plane.reshape(-1, 3)).reshape(values[i].shape))
        values[values == 0] = 1e-12  # no grid value exactly on the level: no degenerate triangles
        # The grid's outer layer is outside by definition, so every extracted surface closes.
        for axis in range(3):
            idx = [slice(None)] * 3
            for end in (0, -1):
                idx[axis] = end
                values[tuple(idx)] = np.abs(values[tuple(idx)]) + step
        self._log(f"S sampled on a {shape[0]}x{shape[1]}x{shape[2]} grid (step {step * self.scale_:.4g})")
        return values * self.scale_, origin * self.scale_ + self.centre_, step * self.scale_

    def _sample_global(self, axes, shape):
        ci = [(a - self.coarse_origin_[i]) / self.coarse_step_ for i, a in enumerate(axes)]
        out = np.empty(tuple(shape))
        gx, gy = np.meshgrid(ci[1], ci[2], indexing="ij")
        for i, cx in enumerate(ci[0]):
            coords = np.stack([np.full(gx.shape, cx), gx, gy])
            out[i] = ndimage.map_coordinates(self.coarse_values_, coords, order=1, mode="nearest")
        return out

    @staticmethod
    def _band(x, origin, step, shape, width):
        # Distance to the data on a grid twice as coarse is plenty to pick the band.
        coarse = 2 * step
        cshape = np.ceil(np.array(shape) / 2).astype(int) + 1
        occupied = np.zeros(cshape, dtype=bool)
        idx = np.clip(np.round((x - origin) / coarse).astype(int), 0, cshape - 1)
        occupied[tuple(idx.T)] = True
        dist = ndimage.distance_transform_edt(~occupied) * coarse
        near = dist <= width + coarse
        # fine index i lies nearest to coarse index round(i / 2) = (i + 1) // 2
        full = near.repeat(2, 0).repeat(2, 1).repeat(2, 2)
        return full[1 : shape[0] + 1, 1 : shape[1] + 1, 1 : shape[2] + 1]

    def mesh(self, spacing=None):
        """Closed, outward-oriented triangle mesh of the zero set: (vertices, faces)."""
        # deferred: optional or slow-loading: only this step needs it
        from skimage.measure import marching_cubes

        with _single_thread_blas():
            values, origin, step = self.sample_grid(spacing)
        verts, faces, _, _ = marching_cubes(values, level=0.0, spacing=(step, step, step), allow_degenerate=False)
        verts = verts + origin
        faces = faces.astype(np.int64)
        verts, faces = largest_component(verts, faces)
        if signed_volume(verts, faces) < 0:
            faces = faces[:, ::-1].copy()
        # Evaluation error (eq. 10): S at the scan points against the sampled grid.
        coords = ((self._x_sample * self.scale_ + self.centre_ - origin) / step).T
        sampled = ndimage.map_coordinates(values, coords, order=1, mode="nearest")
        self.evaluation_error_max_ = float(np.max(np.abs(self._s_sample * self.scale_ - sampled)))
        self.evaluation_error_mean_ = float(np.mean(np.abs(self._s_sample * self.scale_ - sampled)))
        self.watertight_ = is_watertight(faces)
        self._log(
            f"marching cubes: {len(verts)} vertices, {len(faces)} triangles, watertight "
            f"{self.watertight_}; evaluation error (eq. 10): max "
            f"{self.evaluation_error_max_:.4g}, mean {self.evaluation_error_mean_:.4g}"
        )
        return verts, faces


# --------------------------------------------------------------------------- mesh checks


def largest_component(vertices, faces):
    """Keep only the connected piece with the most triangles; drop unused vertices."""
    n = len(vertices)
    if len(faces) == 0:
        raise PipelineError("the implicit surface has no zero crossing: nothing to extract")
    edges = np.vstack([faces[:, [0, 1]], faces[:, [1, 2]]])
    graph = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    face_label = labels[faces[:, 0]]
    best = np.argmax(np.bincount(face_label))
    faces = faces[face_label == best]
    used = np.unique(faces)
    remap = np.full(n, -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return vertices[used], remap[faces]


def signed_volume(vertices, faces):
    tri = vertices[faces]
    return float(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0)


def is_watertight(faces) -> bool:
    """Every edge is used by exactly two triangles, once in each direction."""
    faces = np.asarray(faces, dtype=np.int64)
    if len(faces) == 0:
        return False
    directed = np.vstack([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    if np.any(directed[:, 0] == directed[:, 1]):
        return False
    n = int(faces.max()) + 1
    key = directed[:, 0] * n + directed[:, 1]
    if len(np.unique(key)) != len(key):
        return False  # an edge used twice in the same direction: inconsistent or non-manifold
    reverse = directed[:, 1] * n + directed[:, 0]
    return bool(np.all(np.isin(reverse, key)))


def reconstruct_mesh(points, normals=None, grid_spacing=None, verbose=False, **params):
    """Scan points (n, 3) → closed triangle mesh (vertices, faces) via :class:`RBFSurface`."""
    surface = RBFSurface(verbose=verbose, **params).fit(points, normals)
    return surface.mesh(grid_spacing)
