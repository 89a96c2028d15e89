"""A part-aware common manifold: one aligned manifold per body part, sharing the image graph.

The whole-body aligned manifold (:class:`.pose_estimator.AlignedManifoldEstimator`) can
only return combinations of whole training poses, and with a few takes the nearest whole
pose is already far from an unseen one (26° on average over the bundled left-out takes,
against 19° when each body part may take its own nearest neighbour;
docs/experiments/whole-body.md). Here each body part p (trunk, each arm, each
leg: :func:`pipeline.motion.pose_mixing.body_parts`) gets its own common manifold

    M^Y_p = M^X + mu · M^E_p

built from the same image graph M^X of the training silhouettes and the LLE graph M^E_p
of that part's pose feature (:func:`part_features`: the trunk's world
rotations, a limb's rotations relative to the bone it hangs from) over all pose nodes,
pose-only extra poses included. A new frame is placed out of sample once per part with
the same image neighbours and weights (Bengio et al. 2004), its k_gen nearest nodes *in
that part's embedding* give that part's bone rotations, and the parts are put together.
So an arm can come from one training pose and a leg from another.

Only the out-of-sample ("fast") placement is implemented; ``mode="exact"`` is accepted
for interface compatibility and placed the fast way (``placed_exact`` is all False).
"""

from __future__ import annotations

import numpy as np

from ..core import PipelineError
from ..motion import mix_rotations, part_indices, part_of_bones
from . import manifold as mf
from .pose_estimator import COMMON_DOC, METHODS, PoseEstimatorBase, combine_poses, init_common

_CHUNK = 2048


class PartAlignedEstimator(PoseEstimatorBase):
    (
        """One common manifold per body part (see the module docstring).

    ``part_labels``: the body part of each bone (B integers, parts numbered from 0, the
    root's part first); None treats the whole body as one part, which is the aligned
    method's fast mode with this module's pose feature. ``k_lle``, ``k_gen``, ``mu``,
    ``n_components``, ``scaling`` as in the aligned estimator; ``k_lle_pose`` the
    neighbours of the part pose graphs (default k_lle)."""
        + COMMON_DOC
    )

    method = "parts"

    def __init__(
        self,
        part_labels=None,
        k_lle=20,
        k_gen=5,
        n_components=12,
        mu=100.0,
        mode="fast",
        scaling="kpca",
        k_lle_pose=None,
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
        self.part_labels = part_labels
        self.k_lle = k_lle
        self.k_gen = k_gen
        self.n_components = n_components
        self.mu = mu
        self.mode = mode
        self.scaling = scaling
        self.k_lle_pose = k_lle_pose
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

    # ---- parts
    def _parts(self, n_bones):
        labels = np.zeros(n_bones, int) if self.part_labels is None else np.asarray(self.part_labels, int)
        if labels.shape != (n_bones,) or labels.min() < 0:
            raise PipelineError(f"part_labels must give a part number >= 0 for each of the {n_bones} bones")
        names = [str(b) for b in range(n_bones)]
        parts = {}
        for p in np.unique(labels):
            parts[f"part{p}"] = [str(b) for b in np.flatnonzero(labels == p)]
        return names, parts

    def _part_features(self, rotations):
        if self.parents is None:
            raise PipelineError("the parts estimator needs the bone hierarchy (parents)")
        names, parts = self._parts(rotations.shape[1])
        feats = part_features(rotations, names, self.parents, parts, self.bone_weights)
        return [np.array([int(b) for b in bones]) for bones in parts.values()], list(feats.values())

    # ---- fit
    def _fit_method(self, x, rotations, extra):
        nodes = rotations if extra is None else np.concatenate([rotations, extra])
        n_img, n_nodes = x.shape[0], nodes.shape[0]
        k_pose = int(self.k_lle_pose or self.k_lle)
        for k, what, count in ((self.k_lle, "image", n_img), (k_pose, "pose", n_nodes)):
            if k >= count:
                raise PipelineError(f"k_lle = {k} needs more than {count} {what} points")
        if self.mu <= 0:
            raise PipelineError(f"mu (pose graph weight) must be > 0, got {self.mu}")
        m_x, _, _ = mf.lle_matrix(x, self.k_lle, self.reg)
        bones, feats = self._part_features(nodes)
        embeddings, eigenvalues = [], []
        for feat in feats:
            # Mixed poses repeat their source frames' limbs exactly; zero-distance
            # neighbours get equal weights (reconstruction_weights), which is harmless.
            m_e, _, _ = mf.lle_matrix(feat, k_pose, self.reg)
            y, lam = mf.common_embedding(
                m_x,
                np.arange(n_img),
                m_e,
                np.arange(n_nodes),
                n_nodes,
                self.n_components,
                weight_b=self.mu,
                scaling=self.scaling,
                random_state=self.random_state,
            )
            embeddings.append(y)
            eigenvalues.append(lam)
        self.x_img_ = x
        self.embeddings_ = np.stack(embeddings)
        self.eigenvalues_ = np.stack(eigenvalues)
        self.node_rotations_ = nodes
        self.part_bones_ = bones

    # ---- predict
    def _shared_k(self):
        return self.k_lle

    def _candidate_space(self, x):
        # the parts have no embedding in common: whole-body candidates come from PCA space
        return self.x_img_, x, self.node_rotations_[: self.x_img_.shape[0]]

    def _predict_method(self, x, mode, quality, neighbors):
        if mode not in ("fast", "exact"):
            raise PipelineError(f"mode must be 'fast' or 'exact', got {mode!r}")
        out = np.empty((x.shape[0], self.n_bones_, 3, 3))
        n_img = self.x_img_.shape[0]
        for start in range(0, x.shape[0], _CHUNK):
            sl = slice(start, start + _CHUNK)
            idx = neighbors[0][sl, : self.k_lle]
            w, _ = mf.reconstruction_weights(x[sl], self.x_img_, idx, self.reg)
            for p, bones in enumerate(self.part_bones_):
                emb = self.embeddings_[p]
                y = np.einsum("qk,qkd->qd", w, emb[:n_img][idx])
                near, _ = mf.nearest_neighbors(emb, y, self.k_gen)
                wg, _ = mf.reconstruction_weights(y, emb, near, self.reg)
                out[sl, bones] = combine_poses(self.node_rotations_[:, bones], near, wg)
        return out, {"placed_exact": np.zeros(x.shape[0], bool)}

    # ---- persistence
    def _method_state(self):
        return {
            "x_img": self.x_img_,
            "embeddings": self.embeddings_,
            "eigenvalues": self.eigenvalues_,
            "node_rotations": self.node_rotations_,
        }

    def _load_method_state(self, a):
        self.x_img_ = np.asarray(a["x_img"])
        self.embeddings_ = np.asarray(a["embeddings"])
        self.eigenvalues_ = np.asarray(a["eigenvalues"])
        self.node_rotations_ = np.asarray(a["node_rotations"])
        self.part_bones_, _ = self._part_features(self.node_rotations_[:1])


# The model files and ``train --method`` find estimators by method name in one registry.
METHODS.setdefault(PartAlignedEstimator.method, PartAlignedEstimator)


def part_features(rotations, names, parents, parts: dict[str, list[str]], bone_weights=None) -> dict[str, np.ndarray]:
    """Per part, (N, 9·bones) flattened rotation matrices weighted per bone.

    The trunk's bones are described by their world rotations (root orientation included);
    a limb's by its rotations relative to the bone it hangs from, so the feature of a limb
    does not change when it is attached to another trunk.
    """
    rotations = np.asarray(rotations, dtype=float)
    n_bones = rotations.shape[1]
    parents = [int(p) for p in parents]
    if len(parents) != n_bones or len(names) != n_bones:
        raise PipelineError(f"{len(names)} names / {len(parents)} parents for {n_bones} bones")
    w = np.ones(n_bones) if bone_weights is None else np.asarray(bone_weights, dtype=float)
    index = part_indices(names, parts)
    owner = part_of_bones(names, parts)
    chained = np.empty_like(rotations)
    for b, p in enumerate(parents):
        # a chain restarts where a part starts: world for the trunk, relative for a limb
        if p < 0 or owner[p] != owner[b]:
            chained[:, b] = rotations[:, b]
        else:
            chained[:, b] = chained[:, p] @ rotations[:, b]
    out = {}
    for part, idx in index.items():
        out[part] = (chained[:, idx] * w[idx][None, :, None, None]).reshape(rotations.shape[0], -1)
    return out


def partwise_nearest(test_rotations, train_rotations, names, parents, parts, bone_weights=None):
    """The part-wise oracle: every part of every test pose takes the part of its own nearest
    training pose. Returns the assembled local rotations (Q, B, 3, 3) and (Q, parts) rows."""
    test_f = part_features(test_rotations, names, parents, parts, bone_weights)
    train_f = part_features(train_rotations, names, parents, parts, bone_weights)
    rows = np.stack([mf.nearest_neighbors(train_f[p], test_f[p], 1)[0][:, 0] for p in parts], axis=1)
    return mix_rotations(np.asarray(train_rotations), part_indices(names, parts), rows), rows
