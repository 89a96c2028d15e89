"""Silhouette features → pose: the report's common-manifold estimator and its baselines.

Every estimator has the same scikit-learn style interface::

    est = AlignedManifoldEstimator(k_lle=20, k_gen=5, mu=100, n_components=12)
    est.fit(images, poses, extra_poses=None)
    poses = est.predict(images)                        # (N, B, 3, 3) local rotations
    poses, quality = est.predict_with_quality(images)  # + off-manifold measures

``images`` are the concatenated feature vectors I of :mod:`.silhouette_features`
(N, P), or silhouette masks (N, V, H, W) / a list of V arrays (N, H_v, W_v), which are
turned into features with the estimator's ``size``/``margin``/``aspect`` so training and
capture always preprocess alike. ``poses`` are per-bone local rotation matrices
(N, B, 3, 3); the root's translation is not estimated here (the crops remove it).

Pose feature (``pose_feature``), used for the pose-side LLE graph and neighbour search
    The report uses Euler vectors; those wrap at ±180° and degenerate at gimbal lock, so
    two nearly equal poses can be far apart. We use flattened rotation matrices instead:
    ‖R − R'‖_F = 2√2 · sin(θ/2) is a smooth, wrap-free function of the angle θ between
    them. ``"world"`` (needs ``parents``) chains the local rotations to each bone's world
    rotation G_b = G_parent · L_b, so a rotation near the root, which moves everything
    below it and so most of the silhouette, counts in every descendant; ``"local"``
    treats every joint alike. ``bone_weights`` (e.g. bone lengths, zero for bones the
    cameras cannot see) scale each bone's block. Default: world when ``parents`` is given.

Combining poses
    Neighbour poses are always combined per bone as rotations
    (:func:`pipeline.core.rotations.weighted_rotation_mean`, chordal mean of the matrices projected
    to SO(3)), never by averaging Euler angles.

Quality
    ``distance_ratio`` = distance from a frame's PCA point to its nearest training image,
    divided by the median of the same distance over the training set (leave-one-out);
    ``residual_ratio`` likewise for the LLE reconstruction residual. A frame is
    ``off_manifold`` when distance_ratio > ``off_manifold_threshold``; in exact mode such
    frames are not put into the eigenproblem (they would form their own cluster and drag
    the embedding, docs/conventions.md) but placed with the out-of-sample (fast) mode.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from sklearn.base import BaseEstimator

from ..core import PipelineError, project_to_rotation, weighted_rotation_mean
from . import manifold as mf
from .silhouette_features import SilhouettePreprocessor

POSE_FEATURES = ("auto", "world", "local")
_PREDICT_CHUNK = 2048


# --------------------------------------------------------------------------- pose helpers


def world_rotations(local, parents) -> np.ndarray:
    """G_b = G_parent(b) · L_b along the hierarchy; parents[b] < b, −1 for a root."""
    local = np.asarray(local, dtype=float)
    parents = _check_parents(parents, local.shape[-3])
    world = np.empty_like(local)
    for b, p in enumerate(parents):
        world[..., b, :, :] = local[..., b, :, :] if p < 0 else world[..., p, :, :] @ local[..., b, :, :]
    return world


def _check_parents(parents, n_bones):
    parents = [int(p) for p in parents]
    if len(parents) != n_bones:
        raise PipelineError(f"parents lists {len(parents)} bones but the poses have {n_bones}")
    for b, p in enumerate(parents):
        if p >= b:
            raise PipelineError(f"parents[{b}] = {p}: a bone's parent must come before it")
    return parents


def pose_features(rotations, kind: str = "auto", parents=None, bone_weights=None) -> np.ndarray:
    """(N, B, 3, 3) local rotations → (N, 9B) pose feature (see the module docstring)."""
    rotations = np.asarray(rotations, dtype=float)
    n_bones = rotations.shape[1]
    if kind == "auto":
        kind = "world" if parents is not None else "local"
    if kind == "world":
        if parents is None:
            raise PipelineError("pose_feature='world' needs the bone hierarchy (parents)")
        mats = world_rotations(rotations, parents)
    elif kind == "local":
        mats = rotations
    else:
        raise PipelineError(f"unknown pose feature {kind!r}; use one of {POSE_FEATURES}")
    if bone_weights is not None:
        w = np.asarray(bone_weights, dtype=float)
        if w.shape != (n_bones,) or np.any(w < 0):
            raise PipelineError(f"bone_weights must be {n_bones} non-negative numbers")
        mats = mats * w[None, :, None, None]
    return mats.reshape(rotations.shape[0], -1)


def _check_poses(poses, name="poses"):
    poses = np.asarray(poses, dtype=float)
    if poses.ndim != 4 or poses.shape[2:] != (3, 3) or poses.shape[0] == 0:
        raise PipelineError(f"{name} must have shape (frames, bones, 3, 3), got {poses.shape}")
    if not np.all(np.isfinite(poses)):
        raise PipelineError(f"{name} contain NaN or infinite values")
    err = np.abs(np.einsum("nbij,nbkj->nbik", poses, poses) - np.eye(3)).max()
    if err > 1e-3:
        raise PipelineError(f"{name} are not rotation matrices (|R Rᵀ − I| up to {err:.3g})")
    return project_to_rotation(poses)


def combine_poses(rotations, neighbors, weights) -> np.ndarray:
    """Per-bone weighted rotation mean of the neighbours' poses: (Q, B, 3, 3)."""
    return weighted_rotation_mean(rotations[neighbors], np.asarray(weights).T, axis=1)


def neighbor_weights(points, reference, neighbors, kind: str, reg: float):
    if kind == "uniform":
        return np.full(neighbors.shape, 1.0 / neighbors.shape[1])
    if kind == "lle":
        return mf.reconstruction_weights(points, reference, neighbors, reg)[0]
    raise PipelineError(f"unknown neighbour weighting {kind!r}; use 'lle' or 'uniform'")


def oracle_poses(test_poses, train_poses, pose_feature="auto", parents=None, bone_weights=None):
    """For each test pose the nearest training pose in pose-feature space: (poses, indices).

    The error of this "estimate" is the coverage limit of a training set: no
    neighbour-based method can beat it by much.
    """
    test = pose_features(_check_poses(test_poses, "test poses"), pose_feature, parents, bone_weights)
    train_rot = _check_poses(train_poses, "training poses")
    train = pose_features(train_rot, pose_feature, parents, bone_weights)
    idx, _ = mf.nearest_neighbors(train, test, 1)
    return train_rot[idx[:, 0]], idx[:, 0]


# --------------------------------------------------------------------------- base class


class PoseEstimatorBase(BaseEstimator):
    """Preprocessing, PCA, quality statistics and persistence shared by all methods.

    Subclasses implement ``_fit_method(x, rotations, extra_rotations)``,
    ``_predict_method(x, mode)`` → (rotations, extra quality dict), ``_method_state()``
    and ``_load_method_state(arrays)``.
    """

    method = "base"

    @classmethod
    def parameter_names(cls) -> list[str]:
        """The constructor's parameter names (what ``make_estimator`` and ``train`` accept)."""
        return cls._get_param_names()

    # ---- input handling
    def preprocessor(self) -> SilhouettePreprocessor:
        """The silhouette preprocessing this estimator's features were made with."""
        return SilhouettePreprocessor(self.size, self.margin, self.aspect)

    def _features(self, images):
        """Feature matrix (N, P) float32 and empty-view flags (N, V) or None."""
        if callable(images):
            raise PipelineError("pass images (features or masks), not a function")
        is_features = isinstance(images, np.ndarray) and images.ndim == 2
        if is_features:
            features = np.asarray(images, dtype=np.float32)
            empty = None
        else:
            batch = self.preprocessor().transform(images)
            features, empty = batch.features, batch.empty
        if not np.all(np.isfinite(features)):
            raise PipelineError("image features contain NaN or infinite values")
        return features, empty

    # ---- fit / predict
    def fit(self, images, poses, extra_poses=None):
        features, _ = self._features(images)
        rotations = _check_poses(poses)
        if features.shape[0] != rotations.shape[0]:
            raise PipelineError(f"{features.shape[0]} images but {rotations.shape[0]} poses")
        extra = None
        if extra_poses is not None and len(extra_poses):
            extra = _check_poses(extra_poses, "extra poses")
            if extra.shape[1] != rotations.shape[1]:
                raise PipelineError(f"extra poses have {extra.shape[1]} bones, training poses {rotations.shape[1]}")
        if self.parents is not None:
            _check_parents(self.parents, rotations.shape[1])
        self.pca_ = mf.LinearPCA(self.pca_components, self.pca_tol, random_state=self.random_state).fit(features)
        x = self.pca_.transform(features)
        self.n_features_in_ = features.shape[1]
        self.n_bones_ = rotations.shape[1]
        self._fit_quality(x)
        self._fit_method(x, rotations, extra)
        return self

    def _fit_quality(self, x):
        k = int(min(max(self.k_quality, 1), x.shape[0] - 1))
        idx, dist = mf.nearest_neighbors(x, x, k, exclude_self=True)
        _, residual = mf.reconstruction_weights(x, x, idx, self.reg)
        self.quality_x_ = x
        self.quality_scale_ = np.array([max(np.median(dist[:, 0]), 1e-12), max(np.median(residual), 1e-12)])

    def _shared_k(self) -> int:
        """Neighbours among the training images the method itself needs (0: none), so
        that one search serves both the quality measures and the method."""
        return 0

    def training_neighbors(self, x):
        """Indices and distances of the nearest training images, enough for quality and method."""
        k = max(int(self.k_quality), 1, self._shared_k())
        return mf.nearest_neighbors(self.quality_x_, x, min(k, self.quality_x_.shape[0]))

    def quality(self, x, neighbors=None) -> dict:
        """Off-manifold measures of PCA points (see the module docstring)."""
        idx, dist = neighbors if neighbors is not None else self.training_neighbors(x)
        k = int(min(max(self.k_quality, 1), self.quality_x_.shape[0]))
        idx, dist = idx[:, :k], dist[:, :k]
        _, residual = mf.reconstruction_weights(x, self.quality_x_, idx, self.reg)
        ratio = dist[:, 0] / self.quality_scale_[0]
        return {
            "distance_ratio": ratio,
            "residual_ratio": residual / self.quality_scale_[1],
            "off_manifold": ratio > self.off_manifold_threshold,
        }

    def predict(self, images, mode=None) -> np.ndarray:
        return self.predict_with_quality(images, mode)[0]

    def predict_with_quality(self, images, mode=None):
        """Poses (N, B, 3, 3) and a dict of per-frame arrays: distance_ratio,
        residual_ratio, off_manifold, empty_views (N, V) and, for the aligned method,
        placed_exact, new_neighbor_fraction and take_distance_ratio."""
        x, empty = self._pca_points(images)
        neighbors = self.training_neighbors(x)
        quality = self.quality(x, neighbors)
        rotations, extra = self._predict_method(x, mode or getattr(self, "mode", "fast"), quality, neighbors)
        quality.update(extra)
        quality["empty_views"] = empty if empty is not None else np.zeros((x.shape[0], 0), bool)
        return rotations, quality

    def candidates(self, images, k: int) -> np.ndarray:
        """(N, k, B, 3, 3) local rotations of the k training poses nearest each frame where
        the method itself looks for them (PCA space, the LLE or KPCA embedding, the common
        manifold), nearest first: the retrieval's own alternatives to its combined answer,
        e.g. as extra starting poses for the silhouette refinement."""
        if int(k) < 1:
            raise PipelineError(f"the number of candidate poses must be 1 or more, got {k}")
        x, _ = self._pca_points(images)
        space, queries, rotations = self._candidate_space(x)
        idx, _ = mf.nearest_neighbors(space, queries, min(int(k), len(space)))
        return np.asarray(rotations)[idx]

    def _pca_points(self, images):
        """PCA coordinates (N, D) of images or features, and their empty-view flags."""
        self._check_fitted()
        features, empty = self._features(images)
        if features.shape[1] != self.n_features_in_:
            raise PipelineError(
                f"the model was trained on {self.n_features_in_} features per frame, "
                f"got {features.shape[1]} (different image size or number of views?)"
            )
        return self.pca_.transform(features), empty

    def _candidate_space(self, x):
        """(points the method searches, the frames placed among them, their poses)."""
        raise PipelineError(
            f"the {self.method} estimator keeps no training poses to offer as candidates (it regresses the pose)"
        )

    def _check_fitted(self):
        if not hasattr(self, "pca_"):
            raise PipelineError(f"the {self.method} estimator has not been fitted")

    def _predict_method(self, x, mode, quality, neighbors):  # pragma: no cover - abstract
        raise NotImplementedError

    def _pose_feature(self, rotations):
        return pose_features(rotations, self.pose_feature, self.parents, self.bone_weights)

    # ---- persistence (used by model_io)
    def get_state(self) -> dict:
        """All fitted arrays, for :func:`.model_io.save_model`."""
        self._check_fitted()
        state = {
            "pca_mean": self.pca_.mean_,
            "pca_components": self.pca_.components_,
            "pca_explained_variance": self.pca_.explained_variance_,
            "quality_x": self.quality_x_,
            "quality_scale": self.quality_scale_,
            "shape": np.array([self.n_features_in_, self.n_bones_]),
        }
        state.update({f"m_{k}": v for k, v in self._method_state().items()})
        return state

    def set_state(self, arrays) -> PoseEstimatorBase:
        pca = mf.LinearPCA(self.pca_components, self.pca_tol, random_state=self.random_state)
        pca.mean_ = np.asarray(arrays["pca_mean"], dtype=np.float32)
        pca.components_ = np.asarray(arrays["pca_components"], dtype=np.float32)
        pca.explained_variance_ = np.asarray(arrays["pca_explained_variance"])
        pca.n_components_ = pca.components_.shape[0]
        self.pca_ = pca
        self.quality_x_ = np.asarray(arrays["quality_x"])
        self.quality_scale_ = np.asarray(arrays["quality_scale"])
        self.n_features_in_, self.n_bones_ = (int(v) for v in arrays["shape"])
        self._load_method_state({k[2:]: arrays[k] for k in arrays if k.startswith("m_")})
        return self

    def summary(self) -> dict:
        """JSON-friendly facts about the fitted model (stored beside the arrays)."""
        self._check_fitted()
        pca = self.pca_
        return {
            "n_features": self.n_features_in_,
            "n_bones": self.n_bones_,
            "pca_components": pca.n_components_,
            "pca_variance_kept": float(pca.explained_variance_.sum() / pca.total_variance_)
            if hasattr(pca, "total_variance_")
            else None,
        }


COMMON_DOC = """
    Common parameters: ``size``, ``margin``, ``aspect`` (preprocessing when masks are
    given), ``pca_components`` (cap on D) and ``pca_tol`` (relative eigenvalue below which
    a component is negligible), ``pose_feature``/``parents``/``bone_weights`` (the pose
    feature), ``reg`` (LLE weight regularisation), ``k_quality`` (neighbours for the
    off-manifold residual), ``off_manifold_threshold`` and ``random_state``.
"""


def init_common(
    est,
    size,
    margin,
    aspect,
    pca_components,
    pca_tol,
    pose_feature,
    parents,
    bone_weights,
    reg,
    k_quality,
    off_manifold_threshold,
    random_state,
):
    est.size = size
    est.margin = margin
    est.aspect = aspect
    est.pca_components = pca_components
    est.pca_tol = pca_tol
    est.pose_feature = pose_feature
    est.parents = parents
    est.bone_weights = bone_weights
    est.reg = reg
    est.k_quality = k_quality
    est.off_manifold_threshold = off_manifold_threshold
    est.random_state = random_state


# --------------------------------------------------------------------------- aligned


class AlignedManifoldEstimator(PoseEstimatorBase):
    (
        """The report's method: common manifold of images and poses (eq. 27–32).

    Nodes of the common manifold: the n training frames that have both an image and a
    pose, then s pose-only points (``extra_poses``), then — in exact mode — the new
    frames. M^Y = M^X + mu · M^E on the shared nodes (``mu`` weights the pose graph; the
    prototype needed mu ≈ 100). ``n_components`` is the embedding dimension d;
    ``scaling`` "kpca" uses the KPCA projections of K = M^Y† (eq. 26), "none" the plain
    LLE eigenvectors.

    ``ratio`` (R = pose points with images / all pose points): None uses all the data
    given; otherwise R·(n+s) points keep their images — extra poses are subsampled to
    s = n(1−R)/R, and without extra poses a (1−R) share of the training frames lose
    their image and become pose-only points (the report's Fig. 17 experiment).

    ``weights``: how the poses of the k_gen nearest nodes make the estimate: "lle" (the
    report's: the weights that rebuild the frame's coordinate from theirs) or "uniform"
    (their plain rotation mean). In a high-dimensional embedding (the whole body's d = 96)
    the reconstruction weights fit the coordinate almost exactly, with large weights of
    both signs, and a wider uniform mean is the steadier estimate.

    ``mode``: "fast" places a new frame out of sample — its k_lle training images in
    PCA space rebuild it, and the same weights rebuild its common-manifold coordinate
    (Bengio et al. 2004); "exact" appends the frames to the image graph and re-solves
    the eigenproblem, ``exact_batch_size`` frames per solve. A batch takes every
    (N / batch)-th frame so that near-identical consecutive video frames do not end up
    as each other's neighbours. Off-manifold frames always go the fast way, and so do
    frames more than ``exact_max_new_neighbors`` of whose k_lle image neighbours would be
    other new frames (a cluster of their own: where the exact mode collapses). And when
    the frames of one ``predict`` call lie, as a whole, off the training manifold —
    median distance ratio above ``exact_max_median_ratio`` (in-distribution frames sit
    at ≈ 0.95) — every frame goes the fast way: on the synthetic arm a body only 10%
    thicker than the training one already doubles the exact mode's error while the fast
    mode loses 1°, so the exact mode is only for footage that looks like the renders
    (another body, segmentation noise: fast). Small batches are more faithful to the
    report's one-frame-per-solve (N + 1) problem and collapse less; large ones are
    faster.
    """
        + COMMON_DOC
    )

    method = "aligned"

    def __init__(
        self,
        k_lle=20,
        k_gen=5,
        ratio=None,
        n_components=12,
        mu=100.0,
        mode="fast",
        scaling="kpca",
        k_lle_pose=None,
        exact_batch_size=50,
        exact_max_new_neighbors=0.5,
        exact_max_median_ratio=1.1,
        weights="lle",
        size=60,
        margin=0.05,
        aspect="pad",
        pca_components=200,
        pca_tol=1e-6,
        pose_feature="auto",
        parents=None,
        bone_weights=None,
        reg=1e-3,
        k_quality=10,
        off_manifold_threshold=2.0,
        random_state=0,
    ):
        self.k_lle = k_lle
        self.k_gen = k_gen
        self.weights = weights
        self.ratio = ratio
        self.n_components = n_components
        self.mu = mu
        self.mode = mode
        self.scaling = scaling
        self.k_lle_pose = k_lle_pose
        self.exact_batch_size = exact_batch_size
        self.exact_max_new_neighbors = exact_max_new_neighbors
        self.exact_max_median_ratio = exact_max_median_ratio
        init_common(
            self,
            size,
            margin,
            aspect,
            pca_components,
            pca_tol,
            pose_feature,
            parents,
            bone_weights,
            reg,
            k_quality,
            off_manifold_threshold,
            random_state,
        )

    def _split_by_ratio(self, n, extra):
        """Which training frames keep their image, and which extra poses are used."""
        rng = np.random.default_rng(self.random_state)
        n_extra = 0 if extra is None else extra.shape[0]
        if self.ratio is None:
            return np.arange(n), np.arange(n), np.arange(n_extra)
        ratio = float(self.ratio)
        if not 0.0 < ratio <= 1.0:
            raise PipelineError(f"ratio must be in (0, 1], got {ratio}")
        if n_extra:
            want = int(round(n * (1.0 - ratio) / ratio))
            chosen = np.sort(rng.choice(n_extra, size=min(want, n_extra), replace=False))
            return np.arange(n), np.arange(n), chosen
        n_img = max(int(round(ratio * n)), self.k_lle + 2)
        with_image = np.sort(rng.choice(n, size=min(n_img, n), replace=False))
        without = np.setdiff1d(np.arange(n), with_image)
        return with_image, np.concatenate([with_image, without]), np.arange(0)

    def _fit_method(self, x, rotations, extra):
        with_image, order, chosen = self._split_by_ratio(x.shape[0], extra)
        node_rot = rotations[order]
        if chosen.size:
            node_rot = np.concatenate([node_rot, extra[chosen]])
        n_img, n_nodes = with_image.size, node_rot.shape[0]
        k_pose = int(self.k_lle_pose or self.k_lle)
        for k, what, count in ((self.k_lle, "image", n_img), (k_pose, "pose", n_nodes)):
            if k >= count:
                raise PipelineError(f"k_lle = {k} needs more than {count} {what} points")
        if self.mu <= 0:
            raise PipelineError(f"mu (pose graph weight) must be > 0, got {self.mu}")
        if self.weights not in ("lle", "uniform"):
            raise PipelineError(f"unknown neighbour weighting {self.weights!r}; use 'lle' or 'uniform'")
        self.x_img_ = x[with_image]
        m_x, _, _ = mf.lle_matrix(self.x_img_, self.k_lle, self.reg)
        m_e, _, _ = mf.lle_matrix(self._pose_feature(node_rot), k_pose, self.reg)
        self.m_pose_ = m_e.tocsr()
        self.image_nodes_ = np.arange(n_img)  # training images are the first n_img nodes
        self.embedding_, self.eigenvalues_ = mf.common_embedding(
            m_x,
            self.image_nodes_,
            self.m_pose_,
            np.arange(n_nodes),
            n_nodes,
            self.n_components,
            weight_b=self.mu,
            scaling=self.scaling,
            random_state=self.random_state,
        )
        self.node_rotations_ = node_rot
        self.ratio_ = n_img / n_nodes

    # ---- placement on the common manifold
    def _shared_k(self):
        return self.k_lle if self.x_img_.shape[0] == self.quality_x_.shape[0] else 0

    def place_fast(self, x, neighbors=None) -> np.ndarray:
        """Out-of-sample common-manifold coordinates of PCA points (Q, d)."""
        if neighbors is not None and self._shared_k():
            idx = neighbors[:, : self.k_lle]  # the training images are x_img_, in order
        else:
            idx, _ = mf.nearest_neighbors(self.x_img_, x, self.k_lle)
        w, _ = mf.reconstruction_weights(x, self.x_img_, idx, self.reg)
        return np.einsum("qk,qkd->qd", w, self.embedding_[self.image_nodes_[idx]])

    def place_exact(self, x):
        """Re-solve the eigenproblem with the frames appended (eq. 30/32).

        Returns the new frames' coordinates and the pose nodes' coordinates of that solve.
        """
        n_nodes = self.node_rotations_.shape[0]
        x_all = np.vstack([self.x_img_, x])
        m_x, _, _ = mf.lle_matrix(x_all, self.k_lle, self.reg)
        nodes_x = np.concatenate([self.image_nodes_, n_nodes + np.arange(x.shape[0])])
        coords, _ = mf.common_embedding(
            m_x,
            nodes_x,
            self.m_pose_,
            np.arange(n_nodes),
            n_nodes + x.shape[0],
            self.n_components,
            weight_b=self.mu,
            scaling=self.scaling,
            random_state=self.random_state,
        )
        return coords[n_nodes:], coords[:n_nodes]

    def _new_neighbor_fraction(self, x):
        if x.shape[0] < 2:
            return np.zeros(x.shape[0])
        n = self.x_img_.shape[0]
        both = np.vstack([self.x_img_, x])
        idx, _ = mf.nearest_neighbors(both, x, self.k_lle + 1)
        return (idx[:, 1:] >= n).mean(axis=1)

    def _poses_at(self, y, node_coords):
        idx, _ = mf.nearest_neighbors(node_coords, y, self.k_gen)
        w = neighbor_weights(y, node_coords, idx, self.weights, self.reg)
        return combine_poses(self.node_rotations_, idx, w)

    def _candidate_space(self, x):
        # every node, the pose-only ones too: a pose with no image is reached only here
        return self.embedding_, self.place_fast(x), self.node_rotations_

    def _predict_method(self, x, mode, quality, neighbors):
        if mode not in ("fast", "exact"):
            raise PipelineError(f"mode must be 'fast' or 'exact', got {mode!r}")
        out = np.empty((x.shape[0], self.n_bones_, 3, 3))
        exact = np.zeros(x.shape[0], bool)
        take_ratio = float(np.median(quality["distance_ratio"])) if x.shape[0] else 0.0
        if mode == "exact" and take_ratio <= self.exact_max_median_ratio:
            exact = ~quality["off_manifold"]
        fast_idx = np.flatnonzero(~exact)
        for start in range(0, fast_idx.size, _PREDICT_CHUNK):
            sel = fast_idx[start : start + _PREDICT_CHUNK]
            out[sel] = self._poses_at(self.place_fast(x[sel], neighbors[0][sel]), self.embedding_)
        exact_idx = np.flatnonzero(exact)
        new_fraction = np.zeros(x.shape[0])
        if exact_idx.size:
            n_batches = -(-exact_idx.size // max(1, int(self.exact_batch_size)))
            for b in range(n_batches):
                sel = exact_idx[b::n_batches]
                # A frame most of whose image neighbours would be other new frames forms a
                # cluster of its own in the joint graph; that is where exact placement
                # collapses, so such frames are placed out of sample instead.
                new_fraction[sel] = self._new_neighbor_fraction(x[sel])
                clustered = sel[new_fraction[sel] > self.exact_max_new_neighbors]
                exact[clustered] = False
                sel = np.setdiff1d(sel, clustered)
                if clustered.size:
                    out[clustered] = self._poses_at(
                        self.place_fast(x[clustered], neighbors[0][clustered]), self.embedding_
                    )
                if sel.size:
                    y, nodes = self.place_exact(x[sel])
                    out[sel] = self._poses_at(y, nodes)
        return out, {
            "placed_exact": exact,
            "new_neighbor_fraction": new_fraction,
            "take_distance_ratio": np.full(x.shape[0], take_ratio),
        }

    def _method_state(self):
        m = self.m_pose_
        return {
            "x_img": self.x_img_,
            "embedding": self.embedding_,
            "eigenvalues": self.eigenvalues_,
            "node_rotations": self.node_rotations_,
            "image_nodes": self.image_nodes_,
            "m_pose_data": m.data,
            "m_pose_indices": m.indices,
            "m_pose_indptr": m.indptr,
            "ratio": np.array([self.ratio_]),
        }

    def _load_method_state(self, a):
        self.x_img_ = np.asarray(a["x_img"])
        self.embedding_ = np.asarray(a["embedding"])
        self.eigenvalues_ = np.asarray(a["eigenvalues"])
        self.node_rotations_ = np.asarray(a["node_rotations"])
        self.image_nodes_ = np.asarray(a["image_nodes"])
        n = self.node_rotations_.shape[0]
        self.m_pose_ = sp.csr_matrix((a["m_pose_data"], a["m_pose_indices"], a["m_pose_indptr"]), shape=(n, n))
        self.ratio_ = float(a["ratio"][0])


# --------------------------------------------------------------------------- baselines


class PcaKnnEstimator(PoseEstimatorBase):
    (
        """Neighbours in PCA space; poses combined with LLE weights (``weights="lle"``) or
    uniformly. The report's §7 observation: this is already close to the manifold on one
    joint."""
        + COMMON_DOC
    )

    method = "pca-knn"

    def __init__(
        self,
        k_gen=5,
        weights="lle",
        size=60,
        margin=0.05,
        aspect="pad",
        pca_components=200,
        pca_tol=1e-6,
        pose_feature="auto",
        parents=None,
        bone_weights=None,
        reg=1e-3,
        k_quality=10,
        off_manifold_threshold=2.0,
        random_state=0,
    ):
        self.k_gen = k_gen
        self.weights = weights
        init_common(
            self,
            size,
            margin,
            aspect,
            pca_components,
            pca_tol,
            pose_feature,
            parents,
            bone_weights,
            reg,
            k_quality,
            off_manifold_threshold,
            random_state,
        )

    def _fit_method(self, x, rotations, extra):
        self.x_train_ = x
        self.rotations_ = rotations

    def _shared_k(self):
        return self.k_gen  # x_train_ is the quality set itself

    def _candidate_space(self, x):
        return self.x_train_, x, self.rotations_

    def _predict_method(self, x, mode, quality, neighbors):
        idx = neighbors[0][:, : self.k_gen]
        w = neighbor_weights(x, self.x_train_, idx, self.weights, self.reg)
        return combine_poses(self.rotations_, idx, w), {}

    def _method_state(self):
        return {"x_train": self.x_train_, "rotations": self.rotations_}

    def _load_method_state(self, a):
        self.x_train_ = np.asarray(a["x_train"])
        self.rotations_ = np.asarray(a["rotations"])


class LleKnnEstimator(PoseEstimatorBase):
    (
        """scikit-learn LocallyLinearEmbedding of the PCA points (no pose alignment), new
    points by LLE's own out-of-sample transform, then k_gen neighbours there."""
        + COMMON_DOC
    )

    method = "lle-knn"

    def __init__(
        self,
        k_lle=20,
        k_gen=5,
        n_components=12,
        weights="lle",
        size=60,
        margin=0.05,
        aspect="pad",
        pca_components=200,
        pca_tol=1e-6,
        pose_feature="auto",
        parents=None,
        bone_weights=None,
        reg=1e-3,
        k_quality=10,
        off_manifold_threshold=2.0,
        random_state=0,
    ):
        self.k_lle = k_lle
        self.k_gen = k_gen
        self.n_components = n_components
        self.weights = weights
        init_common(
            self,
            size,
            margin,
            aspect,
            pca_components,
            pca_tol,
            pose_feature,
            parents,
            bone_weights,
            reg,
            k_quality,
            off_manifold_threshold,
            random_state,
        )

    def _fit_method(self, x, rotations, extra):
        # deferred: scikit-learn's estimators load slowly and only this baseline uses them
        from sklearn.manifold import LocallyLinearEmbedding

        lle = LocallyLinearEmbedding(
            n_neighbors=self.k_lle,
            n_components=self.n_components,
            reg=self.reg,
            eigen_solver="arpack" if x.shape[0] > 1500 else "dense",
            random_state=self.random_state,
        )
        self.embedding_ = lle.fit_transform(x)
        self.x_train_ = x
        self.rotations_ = rotations

    def transform(self, x):
        """Same as ``LocallyLinearEmbedding.transform``: barycentre weights of the k_lle
        training neighbours applied to their embedding."""
        idx, _ = mf.nearest_neighbors(self.x_train_, x, self.k_lle)
        w, _ = mf.reconstruction_weights(x, self.x_train_, idx, self.reg)
        return np.einsum("qk,qkd->qd", w, self.embedding_[idx])

    def _candidate_space(self, x):
        return self.embedding_, self.transform(x), self.rotations_

    def _predict_method(self, x, mode, quality, neighbors):
        y = self.transform(x)
        idx, _ = mf.nearest_neighbors(self.embedding_, y, self.k_gen)
        w = neighbor_weights(y, self.embedding_, idx, self.weights, self.reg)
        return combine_poses(self.rotations_, idx, w), {}

    def _method_state(self):
        return {"x_train": self.x_train_, "embedding": self.embedding_, "rotations": self.rotations_}

    def _load_method_state(self, a):
        self.x_train_ = np.asarray(a["x_train"])
        self.embedding_ = np.asarray(a["embedding"])
        self.rotations_ = np.asarray(a["rotations"])


def _median_gamma(x, random_state):
    """RBF γ = 1 / median squared pairwise distance (of up to 1000 points)."""
    rng = np.random.default_rng(random_state)
    sample = x[rng.choice(x.shape[0], size=min(1000, x.shape[0]), replace=False)]
    sq = np.sum(sample**2, axis=1)
    d2 = np.maximum(sq[:, None] + sq[None, :] - 2 * sample @ sample.T, 0)
    med = np.median(d2[np.triu_indices(sample.shape[0], 1)])
    return 1.0 / max(med, 1e-12)


def _rbf(a, b, gamma):
    d2 = np.sum(a**2, 1)[:, None] + np.sum(b**2, 1)[None, :] - 2 * a @ b.T
    return np.exp(-gamma * np.maximum(d2, 0))


class RidgeEstimator(PoseEstimatorBase):
    (
        """Regression from PCA features to the flattened local rotation matrices, each bone's
    3×3 block projected back to SO(3) (in the spirit of Agarwal & Triggs 2006).

    ``kernel="linear"`` is ridge regression, ``"rbf"`` kernel ridge with γ from the
    median heuristic times ``gamma_scale``. ``alpha`` is relative to the data's mean
    eigenvalue (linear) or to the kernel's unit diagonal (rbf)."""
        + COMMON_DOC
    )

    method = "ridge"

    def __init__(
        self,
        alpha=1e-2,
        kernel="linear",
        gamma_scale=1.0,
        size=60,
        margin=0.05,
        aspect="pad",
        pca_components=200,
        pca_tol=1e-6,
        pose_feature="auto",
        parents=None,
        bone_weights=None,
        reg=1e-3,
        k_quality=10,
        off_manifold_threshold=2.0,
        random_state=0,
    ):
        self.alpha = alpha
        self.kernel = kernel
        self.gamma_scale = gamma_scale
        init_common(
            self,
            size,
            margin,
            aspect,
            pca_components,
            pca_tol,
            pose_feature,
            parents,
            bone_weights,
            reg,
            k_quality,
            off_manifold_threshold,
            random_state,
        )

    def _fit_method(self, x, rotations, extra):
        target = rotations.reshape(rotations.shape[0], -1)
        self.target_mean_ = target.mean(axis=0)
        centred = target - self.target_mean_
        if self.kernel == "linear":
            self.x_mean_ = x.mean(axis=0)
            xc = x - self.x_mean_
            scale = max(float(np.mean(np.sum(xc**2, axis=0))), 1e-12)
            gram = xc.T @ xc + self.alpha * scale * np.eye(x.shape[1])
            self.coef_ = np.linalg.solve(gram, xc.T @ centred)
        elif self.kernel == "rbf":
            self.gamma_ = self.gamma_scale * _median_gamma(x, self.random_state)
            k = _rbf(x, x, self.gamma_)
            k[np.diag_indices_from(k)] += self.alpha
            self.dual_coef_ = np.linalg.solve(k, centred)
            self.x_train_ = x
        else:
            raise PipelineError(f"unknown ridge kernel {self.kernel!r}; use 'linear' or 'rbf'")

    def _predict_method(self, x, mode, quality, neighbors):
        if self.kernel == "linear":
            flat = (x - self.x_mean_) @ self.coef_
        else:
            flat = _rbf(x, self.x_train_, self.gamma_) @ self.dual_coef_
        flat += self.target_mean_
        return project_to_rotation(flat.reshape(x.shape[0], self.n_bones_, 3, 3)), {}

    def _method_state(self):
        if self.kernel == "linear":
            return {"target_mean": self.target_mean_, "x_mean": self.x_mean_, "coef": self.coef_}
        return {
            "target_mean": self.target_mean_,
            "gamma": np.array([self.gamma_]),
            "dual_coef": self.dual_coef_,
            "x_train": self.x_train_,
        }

    def _load_method_state(self, a):
        self.target_mean_ = np.asarray(a["target_mean"])
        if self.kernel == "linear":
            self.x_mean_, self.coef_ = np.asarray(a["x_mean"]), np.asarray(a["coef"])
        else:
            self.gamma_ = float(a["gamma"][0])
            self.dual_coef_, self.x_train_ = np.asarray(a["dual_coef"]), np.asarray(a["x_train"])


class KpcaEstimator(PoseEstimatorBase):
    (
        """scikit-learn KernelPCA (RBF) of the PCA points with a learned pre-image to pose:
    ``preimage="neighbors"`` (k_gen neighbours in KPCA space, LLE weights) or
    ``"ridge"`` (linear ridge from KPCA features to rotations, projected to SO(3))."""
        + COMMON_DOC
    )

    method = "kpca"

    def __init__(
        self,
        n_components=12,
        k_gen=5,
        gamma_scale=1.0,
        preimage="neighbors",
        alpha=1e-3,
        size=60,
        margin=0.05,
        aspect="pad",
        pca_components=200,
        pca_tol=1e-6,
        pose_feature="auto",
        parents=None,
        bone_weights=None,
        reg=1e-3,
        k_quality=10,
        off_manifold_threshold=2.0,
        random_state=0,
    ):
        self.n_components = n_components
        self.k_gen = k_gen
        self.gamma_scale = gamma_scale
        self.preimage = preimage
        self.alpha = alpha
        init_common(
            self,
            size,
            margin,
            aspect,
            pca_components,
            pca_tol,
            pose_feature,
            parents,
            bone_weights,
            reg,
            k_quality,
            off_manifold_threshold,
            random_state,
        )

    def _fit_method(self, x, rotations, extra):
        # deferred: scikit-learn's estimators load slowly and only this baseline uses them
        from sklearn.decomposition import KernelPCA

        if self.preimage not in ("neighbors", "ridge"):
            raise PipelineError(f"unknown pre-image {self.preimage!r}; use 'neighbors' or 'ridge'")
        gamma = self.gamma_scale * _median_gamma(x, self.random_state)
        kpca = KernelPCA(
            n_components=self.n_components,
            kernel="rbf",
            gamma=gamma,
            eigen_solver="arpack" if x.shape[0] > 1000 else "dense",
            random_state=self.random_state,
        ).fit(x)
        nz = kpca.eigenvalues_ > 0
        alphas = np.zeros_like(kpca.eigenvectors_)
        alphas[:, nz] = kpca.eigenvectors_[:, nz] / np.sqrt(kpca.eigenvalues_[nz])
        self.gamma_ = gamma
        self.x_train_ = x
        self.alphas_ = alphas
        self.k_fit_rows_ = kpca._centerer.K_fit_rows_
        self.k_fit_all_ = float(kpca._centerer.K_fit_all_)
        self.features_ = self.transform(x)
        self.rotations_ = rotations
        if self.preimage == "ridge":
            target = rotations.reshape(rotations.shape[0], -1)
            f = np.hstack([self.features_, np.ones((x.shape[0], 1))])
            scale = max(float(np.mean(np.sum(self.features_**2, axis=0))), 1e-12)
            self.coef_ = np.linalg.solve(f.T @ f + self.alpha * scale * np.eye(f.shape[1]), f.T @ target)

    def transform(self, x):
        """KPCA projections, identical to ``KernelPCA.transform``."""
        k = _rbf(x, self.x_train_, self.gamma_)
        k = k - self.k_fit_rows_[None, :] - k.mean(axis=1, keepdims=True) + self.k_fit_all_
        return k @ self.alphas_

    def _candidate_space(self, x):
        return self.features_, self.transform(x), self.rotations_

    def _predict_method(self, x, mode, quality, neighbors):
        f = self.transform(x)
        if self.preimage == "ridge":
            flat = np.hstack([f, np.ones((f.shape[0], 1))]) @ self.coef_
            return project_to_rotation(flat.reshape(x.shape[0], self.n_bones_, 3, 3)), {}
        idx, _ = mf.nearest_neighbors(self.features_, f, self.k_gen)
        w, _ = mf.reconstruction_weights(f, self.features_, idx, self.reg)
        return combine_poses(self.rotations_, idx, w), {}

    def _method_state(self):
        state = {
            "x_train": self.x_train_,
            "alphas": self.alphas_,
            "k_fit_rows": self.k_fit_rows_,
            "scalars": np.array([self.gamma_, self.k_fit_all_]),
            "rotations": self.rotations_,
        }
        if self.preimage == "ridge":
            state["coef"] = self.coef_
        return state

    def _load_method_state(self, a):
        self.x_train_ = np.asarray(a["x_train"])
        self.alphas_ = np.asarray(a["alphas"])
        self.k_fit_rows_ = np.asarray(a["k_fit_rows"])
        self.gamma_, self.k_fit_all_ = (float(v) for v in a["scalars"])
        self.rotations_ = np.asarray(a["rotations"])
        self.features_ = self.transform(self.x_train_)
        if self.preimage == "ridge":
            self.coef_ = np.asarray(a["coef"])


METHODS = {
    cls.method: cls
    for cls in (AlignedManifoldEstimator, PcaKnnEstimator, LleKnnEstimator, RidgeEstimator, KpcaEstimator)
}


def make_estimator(method: str, **params) -> PoseEstimatorBase:
    """The estimator for a ``--method`` name with the given parameters."""
    try:
        cls = METHODS[method]
    except KeyError:
        raise PipelineError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}") from None
    valid = cls.parameter_names()
    unknown = sorted(set(params) - set(valid))
    if unknown:
        raise PipelineError(f"method {method!r} has no parameter(s) {', '.join(unknown)}")
    return cls(**params)
