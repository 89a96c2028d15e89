import numpy as np
import pytest
import scipy.sparse as sp

from pipeline.core.errors import PipelineError
from pipeline.learn import manifold as mf


def _swiss_roll(n, rng):
    t = 1.5 * np.pi * (1 + 2 * rng.uniform(size=n))
    h = 10 * rng.uniform(size=n)
    points = np.stack([t * np.cos(t), h, t * np.sin(t)], axis=1)
    return points, np.stack([t, h], axis=1)


def test_pca_matches_svd_and_drops_negligible_components():
    rng = np.random.default_rng(0)
    latent = rng.standard_normal((300, 5)) * [5, 4, 3, 2, 1]
    data = latent @ rng.standard_normal((5, 80)) + 3.0  # rank 5 after centring
    pca = mf.LinearPCA(max_components=40, rel_tol=1e-6).fit(data)
    assert pca.n_components_ == 5
    centred = data - data.mean(axis=0)
    s = np.linalg.svd(centred, compute_uv=False)
    np.testing.assert_allclose(pca.explained_variance_, s[:5] ** 2 / 300, rtol=1e-3)
    x = pca.transform(data)
    # projections keep the distances of the (rank-5) data
    np.testing.assert_allclose(np.linalg.norm(x[0] - x[1]), np.linalg.norm(data[0] - data[1]), rtol=1e-3)
    # the covariance-side branch (N > P) gives the same spectrum
    tall = mf.LinearPCA(max_components=40).fit(np.vstack([data] * 2))
    np.testing.assert_allclose(tall.explained_variance_, pca.explained_variance_, rtol=1e-3)


def test_reconstruction_weights_are_affine_and_exact_in_the_hull():
    rng = np.random.default_rng(1)
    ref = rng.standard_normal((3, 2))
    w_true = np.array([0.2, 0.5, 0.3])
    point = (w_true @ ref)[None]
    w, residual = mf.reconstruction_weights(point, ref, np.array([[0, 1, 2]]), reg=1e-9)
    np.testing.assert_allclose(w[0], w_true, atol=1e-6)
    assert residual[0] < 1e-6
    # k > local dimension: regularisation keeps the solve well posed, weights still sum to 1
    ref = rng.standard_normal((30, 2))
    idx, _ = mf.nearest_neighbors(ref, ref, 10, exclude_self=True)
    w, _ = mf.reconstruction_weights(ref, ref, idx)
    np.testing.assert_allclose(w.sum(axis=1), 1.0)
    assert not np.any(idx == np.arange(30)[:, None])


def test_exclude_self_with_duplicates():
    points = np.array([[0.0], [0.0], [1.0], [2.0]])
    idx, dist = mf.nearest_neighbors(points, points, 2, exclude_self=True)
    assert not np.any(idx == np.arange(4)[:, None])
    assert idx[0, 0] == 1 and dist[0, 0] == 0.0


def test_lle_matrix_and_kernel_eigen_relation():
    rng = np.random.default_rng(7)
    points, _ = _swiss_roll(300, rng)
    m, _, _ = mf.lle_matrix(points, k=10)
    dense = m.toarray()
    np.testing.assert_allclose(dense, dense.T, atol=1e-10)
    np.testing.assert_allclose(dense @ np.ones(300), 0, atol=1e-8)  # eq. 24: e is in M's null space
    k = mf.lle_kernel(m)  # eq. 25
    scale = np.abs(k).max()
    np.testing.assert_allclose(k @ np.ones(300) / scale, 0, atol=1e-5)  # K is centred
    assert np.linalg.eigvalsh(k).min() > -1e-8 * scale  # and PSD
    values, vectors = mf.bottom_eigenvectors(m, d=3)
    coords, lam_m = mf.embedding_from_eigenpairs(values, vectors, scaling="kpca")
    kv, kvec = np.linalg.eigh(k)
    lam_k, alpha = kv[::-1][:3], kvec[:, ::-1][:, :3]
    np.testing.assert_allclose(lam_k, 1.0 / lam_m, rtol=1e-6)  # λ_K = 1 / λ_M
    # eq. 26: normalise α so the feature-space component has unit length, then the KPCA
    # projections K α equal the unit LLE eigenvectors scaled by √λ_K.
    alpha_n = alpha / np.sqrt(lam_k)
    np.testing.assert_allclose(np.einsum("in,ij,jn->n", alpha_n, k, alpha_n), 1.0, rtol=1e-8)
    projections = k @ alpha_n
    signs = np.sign(np.sum(projections * coords, axis=0))
    np.testing.assert_allclose(projections, coords * signs, atol=1e-6 * np.abs(coords).max())


def test_sparse_and_dense_eigensolvers_agree():
    rng = np.random.default_rng(3)
    points, _ = _swiss_roll(1700, rng)
    m, _, _ = mf.lle_matrix(points, k=12)
    sparse_values, sparse_vectors = mf.bottom_eigenvectors(m, d=2)  # shift-invert path (n > 1500)
    dense_values, dense_vectors = np.linalg.eigh(m.toarray())
    np.testing.assert_allclose(sparse_values, dense_values[:3], rtol=1e-5, atol=1e-12)
    # same subspace of the two embedding vectors
    overlap = np.linalg.svd(sparse_vectors[:, 1:].T @ dense_vectors[:, 1:3], compute_uv=False)
    assert overlap.min() > 0.999


def test_align_graphs_is_eq_32():
    rng = np.random.default_rng(4)
    n, s, m_new = 4, 3, 2

    def psd(size):
        a = rng.standard_normal((size, size))
        return a @ a.T

    m_x, m_e = psd(n + m_new), psd(n + s)
    nodes_x = np.r_[np.arange(n), n + s + np.arange(m_new)]
    got = mf.align_graphs(
        sp.csr_matrix(m_x), nodes_x, sp.csr_matrix(m_e), np.arange(n + s), n + s + m_new, weight_b=2.0
    ).toarray()
    nn, ns, ss = slice(0, n), slice(n, n + s), slice(n + s, None)
    want = np.zeros((n + s + m_new,) * 2)
    want[nn, nn] = m_x[:n, :n] + 2 * m_e[:n, :n]
    want[nn, ns], want[ns, nn], want[ns, ns] = 2 * m_e[:n, n:], 2 * m_e[n:, :n], 2 * m_e[n:, n:]
    want[nn, ss], want[ss, nn], want[ss, ss] = m_x[:n, n:], m_x[n:, :n], m_x[n:, n:]
    np.testing.assert_allclose(got, want)
    with pytest.raises(PipelineError):
        mf.align_graphs(sp.csr_matrix(m_x), np.arange(3), sp.csr_matrix(m_e), np.arange(n + s), 9)


def test_alignment_recovers_unknown_correspondences():
    """Swiss roll 'images' vs their (t, h) parameters: 30% of the pairs are given, the
    rest must be matched by the common embedding alone."""
    rng = np.random.default_rng(5)
    n = 600
    roll, latent = _swiss_roll(n, rng)
    params = latent * [1.0, 0.5]  # a second, differently scaled "view" of the same manifold
    n_pair = 180
    perm = rng.permutation(n)
    roll, latent, params = roll[perm], latent[perm], params[perm]
    m_a, _, _ = mf.lle_matrix(roll, k=10)
    m_b, _, _ = mf.lle_matrix(params, k=10)
    n_only = n - n_pair
    # nodes: paired points, then roll-only points, then params-only points
    nodes_a = np.arange(n)
    nodes_b = np.r_[np.arange(n_pair), n + np.arange(n_only)]
    coords, _ = mf.common_embedding(m_a, nodes_a, m_b, nodes_b, n + n_only, d=2, weight_b=1.0)
    a_only, b_only = coords[n_pair:n], coords[n:]
    idx, _ = mf.nearest_neighbors(b_only, a_only, 1)
    latent_err = np.linalg.norm(latent[n_pair:] - latent[n_pair:][idx[:, 0]], axis=1)
    spacing = np.median(mf.nearest_neighbors(latent, latent, 1, exclude_self=True)[1])
    chance = np.median(np.linalg.norm(latent[n_pair:] - latent[n_pair:][rng.permutation(n_only)], axis=1))
    assert np.median(latent_err) < 3 * spacing
    assert np.median(latent_err) < 0.1 * chance
    # and for many points the nearest one is exactly the unknown partner
    assert np.mean(idx[:, 0] == np.arange(n_only)) > 0.8


def test_brute_force_neighbours_match_scikit_learn():
    from sklearn.neighbors import NearestNeighbors

    rng = np.random.default_rng(6)
    ref, queries = rng.standard_normal((500, 40)), rng.standard_normal((70, 40))
    idx, dist = mf.nearest_neighbors(ref, queries, 7)  # D > 16: the GEMM path
    want_dist, want_idx = NearestNeighbors(n_neighbors=7).fit(ref).kneighbors(queries)
    np.testing.assert_array_equal(idx, want_idx)
    np.testing.assert_allclose(dist, want_dist, rtol=1e-10)
    own, _ = mf.nearest_neighbors(ref, ref, 5, exclude_self=True)
    assert not np.any(own == np.arange(500)[:, None])
