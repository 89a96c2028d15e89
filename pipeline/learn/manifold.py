"""PCA, LLE, the LLE kernel and the common (aligned) manifold of images and poses.

The report's §5–§6 (after Saul & Roweis 2003, Ham, Lee & Saul 2004/2005):

* PCA (eq. 11–12): centred data, eigenvectors of the covariance, keep the components
  whose variance is not negligible.
* LLE (eq. 21–24): each point is rebuilt from its k neighbours with weights summing to
  one; with W holding those weights row-wise, M = (I − W)ᵀ(I − W) (the report writes the
  transpose because it stores weights column-wise). The embedding is the bottom
  eigenvectors of M after the constant one (eigenvalue 0).
* The LLE kernel (eq. 25–26): K = M† is a centred Gram matrix whose top eigenvectors
  are M's bottom ones; the KPCA projections are those unit eigenvectors scaled by √λ_K,
  with λ_K = 1 / λ_M.
* The common manifold (eq. 27–32): LLE matrices of two point sets in which some points
  correspond are added on the shared points (:func:`align_graphs`), so that one bottom
  eigenvector problem gives corresponding points a single coordinate.

Everything here is plain arrays in, arrays out; the pose estimator builds on it.
"""

from __future__ import annotations

import warnings

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import LinearOperator, eigsh, lobpcg, splu
from sklearn.neighbors import NearestNeighbors
from threadpoolctl import threadpool_limits

from ..core import PipelineError

_CHUNK = 2048


# --------------------------------------------------------------------------- PCA


class LinearPCA:
    """PCA (eq. 11–12) keeping the components with non-negligible variance.

    ``max_components`` caps D; of those, components whose eigenvalue is below
    ``rel_tol × λ₁`` are dropped (the report keeps λ > 0; in floating point "0" means
    "negligible next to the largest"). The eigenproblem is solved on the smaller of the
    N × N Gram matrix and the P × P covariance by randomised subspace iteration, which is
    exact to rounding for the leading components and 10–30× faster than a full
    eigendecomposition at N = 5000, P = 14400.
    """

    def __init__(self, max_components: int = 200, rel_tol: float = 1e-6, n_iter: int = 4, random_state: int = 0):
        self.max_components = max_components
        self.rel_tol = rel_tol
        self.n_iter = n_iter
        self.random_state = random_state

    def fit(self, data):
        data = np.asarray(data)
        if data.ndim != 2 or data.shape[0] < 2:
            raise PipelineError(f"PCA needs a (samples, features) array with 2+ samples, got {data.shape}")
        work = data.astype(np.float32, copy=False)
        mean = work.mean(axis=0, dtype=np.float64)
        centred = work - mean.astype(np.float32)
        n, p = centred.shape
        m = int(min(self.max_components, n - 1, p))
        if n <= p:
            gram = (centred @ centred.T).astype(np.float64)
        else:
            gram = (centred.T @ centred).astype(np.float64)
        values, vectors = _top_eigenpairs(gram, m, self.n_iter, self.random_state)
        keep = values > max(values[0], 0.0) * self.rel_tol if m else np.zeros(0, bool)
        values, vectors = values[keep], vectors[:, keep]
        if n <= p:
            components = (centred.T @ vectors.astype(np.float32)) / np.sqrt(values).astype(np.float32)
            components = components.T
        else:
            components = vectors.T.astype(np.float32)
        self.mean_ = mean.astype(np.float32)
        self.components_ = np.ascontiguousarray(components, dtype=np.float32)  # (D, P)
        self.explained_variance_ = values / n  # eigenvalues of C (eq. 11)
        self.total_variance_ = float(np.einsum("ij,ij->", centred, centred, dtype=np.float64) / n)
        self.n_components_ = int(values.size)
        return self

    def transform(self, data) -> np.ndarray:
        data = np.asarray(data, dtype=np.float32)
        if data.ndim != 2 or data.shape[1] != self.mean_.size:
            raise PipelineError(f"expected feature vectors of length {self.mean_.size}, got shape {data.shape}")
        return ((data - self.mean_) @ self.components_.T).astype(np.float64)

    def fit_transform(self, data) -> np.ndarray:
        return self.fit(data).transform(data)


def _top_eigenpairs(sym, m, n_iter, seed):
    """Largest m eigenpairs of a symmetric PSD matrix, descending."""
    size = sym.shape[0]
    if m <= 0:
        return np.zeros(0), np.zeros((size, 0))
    if m + 20 >= size // 2:
        values, vectors = np.linalg.eigh(sym)
        return values[::-1][:m], vectors[:, ::-1][:, :m]
    rng = np.random.default_rng(seed)
    basis = rng.standard_normal((size, m + 20))
    for _ in range(max(1, n_iter)):
        basis, _ = np.linalg.qr(sym @ basis)
    small = basis.T @ sym @ basis
    values, vectors = np.linalg.eigh((small + small.T) / 2)
    order = np.argsort(values)[::-1][:m]
    return values[order], basis @ vectors[:, order]


# --------------------------------------------------------------------------- LLE weights


def nearest_neighbors(reference, queries, k: int, exclude_self: bool = False):
    """Indices (Q, k) and distances of the k nearest reference points of each query.

    With ``exclude_self`` the queries are the reference points themselves and each
    point's own index is removed (even when duplicates tie with it at distance 0).
    """
    reference = np.asarray(reference, dtype=float)
    queries = np.asarray(queries, dtype=float)
    n_ref = reference.shape[0]
    kk = k + 1 if exclude_self else k
    if kk > n_ref:
        raise PipelineError(f"{k} neighbours requested but only {n_ref - exclude_self} points are available")
    if reference.shape[1] > 16:
        idx, dist = _brute_knn(reference, queries, kk)
    else:
        dist, idx = NearestNeighbors(n_neighbors=kk).fit(reference).kneighbors(queries)
    if not exclude_self:
        return idx, dist
    own = np.arange(queries.shape[0])[:, None]
    is_self = idx == own
    # Drop the query itself where found, otherwise the farthest of the k + 1.
    drop = np.where(is_self.any(axis=1), is_self.argmax(axis=1), kk - 1)
    keep = np.ones_like(idx, dtype=bool)
    keep[np.arange(idx.shape[0]), drop] = False
    return idx[keep].reshape(-1, k), dist[keep].reshape(-1, k)


def _brute_knn(reference, queries, k):
    """Exact k nearest neighbours by one GEMM per chunk (several times faster than
    scikit-learn's brute force at D ≈ 200); distances recomputed from the differences."""
    ref_sq = np.einsum("ij,ij->i", reference, reference)
    idx = np.empty((queries.shape[0], k), dtype=np.intp)
    dist = np.empty((queries.shape[0], k))
    rows = max(1, (1 << 24) // max(reference.shape[0], 1))
    for start in range(0, queries.shape[0], rows):
        q = queries[start : start + rows]
        d2 = ref_sq[None, :] - 2.0 * (q @ reference.T)
        part = (
            np.argpartition(d2, k - 1, axis=1)[:, :k]
            if k < reference.shape[0]
            else np.broadcast_to(np.arange(reference.shape[0]), (q.shape[0], k))
        )
        exact = np.linalg.norm(reference[part] - q[:, None, :], axis=2)
        order = np.argsort(exact, axis=1, kind="stable")
        idx[start : start + rows] = np.take_along_axis(part, order, axis=1)
        dist[start : start + rows] = np.take_along_axis(exact, order, axis=1)
    return idx, dist


def reconstruction_weights(points, reference, neighbors, reg: float = 1e-3):
    """LLE weights (eq. 21): rebuild each point from its neighbours, weights summing to 1.

    ``neighbors`` (Q, k) indexes ``reference``. The local Gram matrix is regularised by
    ``reg × trace`` (as scikit-learn does), which is needed whenever k exceeds the local
    dimension. Returns the weights (Q, k) and the relative residual
    |x − Σ w x_j| / (RMS distance to the neighbours), a scale-free off-manifold measure.
    """
    points = np.asarray(points, dtype=float)
    reference = np.asarray(reference, dtype=float)
    neighbors = np.asarray(neighbors)
    q, k = neighbors.shape
    weights = np.empty((q, k))
    residual = np.empty(q)
    ones = np.ones(k)
    for start in range(0, q, _CHUNK):
        sl = slice(start, start + _CHUNK)
        diff = reference[neighbors[sl]] - points[sl, None, :]  # (c, k, D)
        gram = np.einsum("ckd,cld->ckl", diff, diff)
        trace = np.trace(gram, axis1=1, axis2=2)
        scale = np.where(trace > 0, reg * trace, reg)
        gram[:, np.arange(k), np.arange(k)] += scale[:, None]
        # thousands of k × k systems, each far too small to share: with BLAS threads on a
        # loaded machine this one call took 11 s instead of 0.01 s (k 40, 1,000 frames)
        with threadpool_limits(1, user_api="blas"):
            w = np.linalg.solve(gram, np.broadcast_to(ones, (gram.shape[0], k))[..., None])[..., 0]
        w /= w.sum(axis=1, keepdims=True)
        weights[sl] = w
        recon = np.einsum("ck,ckd->cd", w, diff)  # Σ w x_j − x
        rms = np.sqrt(np.maximum(trace / k, 1e-300))
        residual[sl] = np.linalg.norm(recon, axis=1) / rms
    return weights, residual


def weight_matrix(neighbors, weights, n_columns: int) -> sp.csr_matrix:
    rows = np.repeat(np.arange(neighbors.shape[0]), neighbors.shape[1])
    return sp.csr_matrix((weights.ravel(), (rows, neighbors.ravel())), shape=(neighbors.shape[0], n_columns))


def lle_matrix(points, k: int, reg: float = 1e-3):
    """M = (I − W)ᵀ(I − W) of a point set (sparse), with the neighbour indices and weights."""
    points = np.asarray(points, dtype=float)
    idx, _ = nearest_neighbors(points, points, k, exclude_self=True)
    weights, _ = reconstruction_weights(points, points, idx, reg)
    w = weight_matrix(idx, weights, points.shape[0])
    i_minus_w = sp.identity(points.shape[0], format="csr") - w
    m = (i_minus_w.T @ i_minus_w).tocsr()
    return m, idx, weights


# --------------------------------------------------------------------------- embedding


def bottom_eigenvectors(m, d: int, random_state: int = 0):
    """The d + 1 smallest eigenpairs of a symmetric PSD sparse matrix, ascending.

    Shift-invert Lanczos about a small negative shift (M itself is singular: M·1 = 0),
    falling back to LOBPCG if the factorisation fails. Dense for small problems.
    """
    n = m.shape[0]
    want = d + 1
    if want >= n:
        raise PipelineError(f"embedding dimension {d} needs more than {n} points")
    if n <= 1500:
        values, vectors = np.linalg.eigh(m.toarray() if sp.issparse(m) else m)
        return values[:want], vectors[:, :want]
    m = sp.csc_matrix(m)
    diag_mean = float(m.diagonal().mean())
    shift = -1e-6 * diag_mean if diag_mean > 0 else -1e-9
    v0 = np.random.default_rng(random_state).uniform(-1, 1, n)
    try:
        # M − σI is symmetric positive definite: a symmetric fill-reducing ordering without
        # pivoting factors it ~25% faster than eigsh's default (COLAMD, partial pivoting).
        shifted = sp.csc_matrix(m - shift * sp.identity(n, format="csc"))
        lu = splu(shifted, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True})
        inverse = LinearOperator((n, n), matvec=lu.solve, dtype=float)
        values, vectors = eigsh(m, k=want, sigma=shift, which="LM", v0=v0, tol=1e-10, OPinv=inverse)
    except (RuntimeError, ValueError) as exc:  # singular factor or no convergence
        warnings.warn(f"shift-invert eigensolver failed ({exc}); using LOBPCG", stacklevel=2)
        x0 = np.random.default_rng(random_state).standard_normal((n, want))
        values, vectors = lobpcg(m, x0, largest=False, tol=1e-8, maxiter=2000)
    order = np.argsort(values)
    return values[order], vectors[:, order]


def embedding_from_eigenpairs(values, vectors, scaling: str = "kpca", floor: float = 1e-12):
    """Drop the constant eigenvector and return the coordinates (N, d) and λ_M (d,).

    ``scaling="kpca"`` multiplies each coordinate by √λ_K = 1/√λ_M (eq. 26), i.e. the
    kernel-PCA projections onto K = M†; ``"none"`` keeps the unit eigenvectors (LLE).
    """
    values = np.asarray(values)[1:]
    coords = np.asarray(vectors)[:, 1:]
    if scaling == "kpca":
        return coords / np.sqrt(np.maximum(values, floor * max(values.max(), floor))), values
    if scaling == "none":
        return coords * np.sqrt(coords.shape[0]), values
    raise PipelineError(f"unknown embedding scaling {scaling!r} (use 'kpca' or 'none')")


def lle_embedding(points, k: int, d: int, reg: float = 1e-3, scaling: str = "none"):
    m, _, _ = lle_matrix(points, k, reg)
    values, vectors = bottom_eigenvectors(m, d)
    return embedding_from_eigenpairs(values, vectors, scaling)[0]


def lle_kernel(m, rtol: float = 1e-10) -> np.ndarray:
    """K = M† (eq. 25), dense: only for small problems and tests.

    Eigenvalues below ``rtol × λ_max`` count as zero; M's null vector (the constant, eq.
    24) is only zero to rounding, and inverting that rounding would swamp K.
    """
    dense = m.toarray() if sp.issparse(m) else np.asarray(m)
    values, vectors = np.linalg.eigh((dense + dense.T) / 2)
    keep = values > rtol * values.max()
    return (vectors[:, keep] / values[keep]) @ vectors[:, keep].T


# --------------------------------------------------------------------------- alignment


def align_graphs(m_a, nodes_a, m_b, nodes_b, n_nodes: int, weight_b: float = 1.0) -> sp.csr_matrix:
    """M^Y = Pₐᵀ Mᵃ Pₐ + w · P_bᵀ M^b P_b: eq. 30/32 for any correspondence.

    ``nodes_a[i]`` is the common-manifold node of point i of set a (likewise b); points of
    the two sets that correspond share a node, so their blocks add (the M_nn^X + M_nn^E
    block of eq. 32) and every other block is copied. The report's eq. 32 is the case
    nodes_b = [0..n+s), nodes_a = [0..n) ∪ [n+s..n+s+m).
    """
    blocks = []
    for mat, nodes, scale in ((m_a, nodes_a, 1.0), (m_b, nodes_b, weight_b)):
        coo = sp.coo_matrix(mat)
        nodes = np.asarray(nodes)
        if nodes.shape != (mat.shape[0],):
            raise PipelineError(f"{mat.shape[0]} points but {nodes.shape} node indices")
        blocks.append(sp.coo_matrix((scale * coo.data, (nodes[coo.row], nodes[coo.col])), shape=(n_nodes, n_nodes)))
    return (blocks[0] + blocks[1]).tocsr()


def common_embedding(
    m_a,
    nodes_a,
    m_b,
    nodes_b,
    n_nodes: int,
    d: int,
    weight_b: float = 1.0,
    scaling: str = "kpca",
    random_state: int = 0,
):
    """Coordinates (n_nodes, d) of the common manifold and the eigenvalues λ_M used."""
    m_y = align_graphs(m_a, nodes_a, m_b, nodes_b, n_nodes, weight_b)
    values, vectors = bottom_eigenvectors(m_y, d, random_state)
    return embedding_from_eigenpairs(values, vectors, scaling)
