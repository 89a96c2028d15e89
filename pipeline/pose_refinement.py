"""Analysis-by-synthesis refinement of an estimated pose against the observed silhouettes.

Neighbour retrieval can only return (combinations of) training poses; this module moves a
pose off that set: the actor is posed, its surface points are projected into every
calibrated camera and the pose is changed until the model fits the silhouettes.

The objective of one frame, in units of 1 % of each view's silhouette height (so it does
not depend on the image resolution):

* **inside**: every surface point of the body projects inside every silhouette (true of
  all points, visible or occluded), so each projected point costs the observed mask's
  outside distance transform there (bilinear, 0 inside the silhouette);
* **coverage**: every observed silhouette contour pixel should have a projected model point
  near it (the distance to the nearest one), which pulls limbs out to where the footage
  shows them;
* **prior**: the channel values stay close to the estimator's (σ in degrees / metres).

Parameters are the AMC channels of the major bones (the rotation DOFs the ASF gives them,
bounded by its limits) plus root orientation and translation; they are optimised with
``scipy.optimize.least_squares`` whose finite-difference Jacobian is evaluated as one
batched forward-kinematics + skinning pass (all perturbed poses as frames of one motion).
Several starting poses (the estimator's and, e.g., its nearest training poses) may be
refined; the lowest-cost result wins.
"""

from __future__ import annotations

import time

import cv2
import numpy as np
from scipy.ndimage import map_coordinates
from scipy.optimize import least_squares
from scipy.spatial import cKDTree

from .acclaim import ROTATION_DOFS, TRANSLATION_DOFS, Motion, Skeleton
from .camera import ASF_TO_WORLD
from .errors import PipelineError
from .kinematics import forward_kinematics, retarget
from .metrics import MAJOR_BONES
from .skinning import LinearBlendSkin


class _View:
    """One camera's observed silhouette prepared for the objective."""

    def __init__(self, camera, mask, n_contour: int):
        mask = np.asarray(mask) > 0
        if mask.shape != (camera.height, camera.width):
            raise PipelineError(f"camera {camera.name}: mask {mask.shape[::-1]} does not match "
                                f"the camera's image size {camera.width}x{camera.height}")
        self.camera = camera
        self.empty = not mask.any()
        if self.empty:
            return
        rows = np.nonzero(mask.any(axis=1))[0]
        self.unit = max((rows[-1] - rows[0] + 1) / 100.0, 1e-6)
        outside = (~mask).astype(np.uint8)
        self.dt = cv2.distanceTransform(outside, cv2.DIST_L2, 5).astype(float) / self.unit
        eroded = cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8), borderValue=0)
        ys, xs = np.nonzero(mask & ~eroded.astype(bool))
        step = max(1, len(xs) // max(n_contour, 1))
        self.contour = np.stack([xs[::step], ys[::step]], axis=1).astype(float)

    def inside_cost(self, pixels) -> np.ndarray:
        x, y = pixels[:, 0], pixels[:, 1]
        h, w = self.dt.shape
        value = map_coordinates(self.dt, [np.clip(y, 0, h - 1), np.clip(x, 0, w - 1)],
                                order=1, mode="nearest")
        beyond = np.hypot(np.maximum(0, -x) + np.maximum(0, x - (w - 1)),
                          np.maximum(0, -y) + np.maximum(0, y - (h - 1)))
        return value + beyond / self.unit

    def coverage_cost(self, pixels, candidates: int = 8) -> np.ndarray:
        """(n, C) for projected points (n, P, 2): distance from each contour pixel to the
        nearest point, searched among the ``candidates`` nearest in the first row's
        projection (the rows of a finite-difference batch barely differ from it)."""
        k = min(candidates, pixels.shape[1])
        _, idx = cKDTree(pixels[0]).query(self.contour, k=k)
        idx = idx.reshape(len(self.contour), k)
        d = np.linalg.norm(pixels[:, idx] - self.contour[None, :, None], axis=-1)
        return d.min(axis=2) / self.unit


class SilhouetteRefiner:
    """Refine single-frame poses of ``actor`` so its silhouettes match observed masks.

    Parameters
    ----------
    bones : bones whose rotation DOFs are optimised (root orientation and translation are
        always optimised too).
    n_points : surface points of the actor used (evenly subsampled vertices).
    n_contour : observed contour pixels per view for the coverage term.
    rotation_sigma_deg, translation_sigma : the prior's width per channel.
    coverage_weight : weight of the coverage term relative to the inside term.
    max_nfev : iterations of least_squares per starting pose.
    saturation : if > 0, each distance d (1 % of silhouette height units) counts as
        saturation·tanh(d / saturation), so far-off pixels (segmentation errors) stop pulling.
    """

    def __init__(self, bones=MAJOR_BONES, n_points: int = 1500, n_contour: int = 200,
                 rotation_sigma_deg: float = 30.0, translation_sigma: float = 0.1,
                 coverage_weight: float = 1.0, max_nfev: int = 15, step_deg: float = 0.5,
                 saturation: float = 10.0):
        self.bones = tuple(bones)
        self.n_points = n_points
        self.n_contour = n_contour
        self.rotation_sigma_deg = rotation_sigma_deg
        self.translation_sigma = translation_sigma
        self.coverage_weight = coverage_weight
        self.max_nfev = max_nfev
        self.step_deg = step_deg
        self.saturation = saturation

    # ------------------------------------------------------------------ setup
    def fit(self, actor) -> "SilhouetteRefiner":
        """Prepare the actor's subsampled skin."""
        skin = actor.skin
        step = max(1, len(skin.rest_vertices) // max(int(self.n_points), 1))
        keep = np.arange(0, len(skin.rest_vertices), step)
        self.actor_ = actor
        self.skeleton_ = actor.skeleton
        self.skin_ = LinearBlendSkin(skin.rest_vertices[keep], skin.weights[keep], skin.bone_names,
                                     skin.rest_rotations, skin.rest_origins, batch_frames=256)
        self.layout_ = self._layout(actor.skeleton)
        return self

    def _layout(self, skeleton: Skeleton):
        """(segment, channel index, kind) of every optimised parameter; kind r/t."""
        layout = []
        for i, d in enumerate(skeleton.root.order):
            layout.append(("root", i, "t" if d in TRANSLATION_DOFS else "r", (-np.inf, np.inf)))
        for name in self.bones:
            if name not in skeleton.bones:
                continue
            bone = skeleton.bones[name]
            for i, d in enumerate(bone.dofs):
                if d in ROTATION_DOFS:
                    lim = bone.limits[i] if i < len(bone.limits) else (-np.inf, np.inf)
                    layout.append((name, i, "r", (float(lim[0]), float(lim[1]))))
        return layout

    def _check_fitted(self):
        if not hasattr(self, "skin_"):
            raise PipelineError("SilhouetteRefiner has not been fitted to an actor")

    # ------------------------------------------------------------------ objective
    def _get(self, motion: Motion) -> np.ndarray:
        return np.array([motion.channels[s][0, i] if s in motion.channels else 0.0
                         for s, i, _, _ in self.layout_])

    def _motion(self, base: Motion, params: np.ndarray) -> Motion:
        """``base`` (one frame) repeated for every row of params (n, P)."""
        n = len(params)
        channels = {k: np.repeat(v[:1], n, axis=0) for k, v in base.channels.items()}
        for k, (s, i, _, _) in enumerate(self.layout_):
            if s not in channels:
                dofs = self.skeleton_.root.order if s == "root" else self.skeleton_.bones[s].dofs
                channels[s] = np.zeros((n, len(dofs)))
            channels[s][:, i] = params[:, k]
        return Motion(np.arange(n), channels)

    def _points(self, base, params, offset) -> np.ndarray:
        pose = forward_kinematics(self.skeleton_, self._motion(base, params))
        offsets = np.broadcast_to(offset, (len(params), 3))
        return self.skin_.deform(pose.rotations, pose.starts, transform=ASF_TO_WORLD,
                                 offsets=offsets)

    def _residuals(self, views, points) -> np.ndarray:
        """(n, R) data residuals for world points (n, P, 3)."""
        n, p = points.shape[:2]
        out = []
        flat = points.reshape(-1, 3)
        for view in views:
            pix = view.camera.project(flat).reshape(n, p, 2)
            inside = np.stack([view.inside_cost(q) for q in pix]) / np.sqrt(p)
            cover = view.coverage_cost(pix)
            cover *= np.sqrt(self.coverage_weight / max(len(view.contour), 1))
            if self.saturation:
                # distances beyond ~saturation (segmentation blobs, shadows, holes) stop pulling
                inside = self.saturation * np.tanh(inside * np.sqrt(p) / self.saturation) / np.sqrt(p)
                c = np.sqrt(self.coverage_weight / max(len(view.contour), 1))
                cover = self.saturation * c * np.tanh(cover / c / self.saturation)
            out += [inside, cover]
        return np.concatenate(out, axis=1)

    def _sigmas(self):
        scale = self.skeleton_.scale
        return np.array([self.translation_sigma / scale if k == "t" else
                         np.radians(self.rotation_sigma_deg) for _, _, k, _ in self.layout_])

    def _steps(self):
        scale = self.skeleton_.scale
        return np.array([0.005 / scale if k == "t" else np.radians(self.step_deg)
                         for _, _, k, _ in self.layout_])

    # ------------------------------------------------------------------ solving
    def refine(self, motion: Motion, cameras, masks, skeleton: Skeleton | None = None,
               starts=(), offset=None):
        """Refined one-frame motion (on ``skeleton``) and an info dict.

        ``motion``: the estimate (one frame; its root placed); ``masks``: one per camera;
        ``starts``: extra one-frame motions (same skeleton) tried as starting points, the
        prior stays centred on ``motion``; ``offset``: world offset added after ASF → world.
        """
        self._check_fitted()
        t0 = time.perf_counter()
        if motion.n_frames != 1:
            raise PipelineError(f"refine takes one frame, got {motion.n_frames}")
        if len(masks) != len(cameras):
            raise PipelineError(f"{len(cameras)} cameras but {len(masks)} masks")
        own = skeleton is None or skeleton is self.skeleton_

        def to_actor(m):
            return m if own else retarget(skeleton, m, self.skeleton_)

        base = to_actor(motion)
        views = [v for v in (_View(c, m, self.n_contour) for c, m in zip(cameras, masks)) if not v.empty]
        offset = np.zeros(3) if offset is None else np.asarray(offset, dtype=float)
        if not views:
            return motion, {"cost_before": np.nan, "cost_after": np.nan, "seconds": 0.0,
                            "start": -1, "nfev": 0}
        x_prior = self._get(base)
        sigma = self._sigmas()
        steps = self._steps()
        lo = np.array([b[0] for *_, b in self.layout_])
        hi = np.array([b[1] for *_, b in self.layout_])

        def fun_batch(params):
            data = self._residuals(views, self._points(base, params, offset))
            prior = (params - x_prior) / sigma
            return np.concatenate([data, prior], axis=1)

        def fun(x):
            return fun_batch(x[None])[0]

        def jac(x, f0=None):
            xs = x[None] + np.diag(steps)
            # step backwards where the forward step would leave the bounds
            back = xs.diagonal() > hi
            xs[back, back] = x[back] - steps[back]
            h = np.where(back, -steps, steps)
            f = fun_batch(np.vstack([x[None], xs]))
            return ((f[1:] - f[0]) / h[:, None]).T

        results = []
        for s, start in enumerate([base, *[to_actor(m) for m in starts]]):
            x0 = self._get(start)
            span = hi - lo
            margin = np.where(np.isfinite(span), np.minimum(1e-6, span * 1e-3), 0)
            x0 = np.clip(x0, lo + margin, hi - margin)
            cost0 = 0.5 * float(np.sum(fun(x0) ** 2))
            res = least_squares(fun, x0, jac=jac, bounds=(lo, hi), x_scale=sigma,
                                max_nfev=self.max_nfev, method="trf", tr_solver="lsmr")
            results.append((float(res.cost), s, res, cost0))
        cost, s, res, _ = min(results, key=lambda r: r[0])
        refined = self._motion(base, res.x[None])
        refined.frame_ids = motion.frame_ids.copy()
        if not own:
            refined = retarget(self.skeleton_, refined, skeleton)
        info = {"cost_before": 0.5 * float(np.sum(fun(x_prior) ** 2)), "cost_after": cost,
                "start": s, "nfev": int(sum(r[2].nfev for r in results)),
                "seconds": time.perf_counter() - t0}
        return refined, info

    def refine_motion(self, motion: Motion, cameras, masks_per_camera, skeleton=None,
                      starts_per_frame=None, offsets=None, progress=None):
        """Refine every frame of ``motion``; ``masks_per_camera[c][f]`` is frame f's mask in
        camera c. Returns the refined motion and per-frame info lists."""
        frames, infos = [], []
        for f in range(motion.n_frames):
            starts = starts_per_frame[f] if starts_per_frame is not None else ()
            off = None if offsets is None else offsets[f]
            m, info = self.refine(motion.select([f]), cameras,
                                  [masks[f] for masks in masks_per_camera], skeleton, starts, off)
            frames.append(m)
            infos.append(info)
            if progress is not None:
                progress.update(1)
        return concatenate_motions(frames, motion.frame_ids), infos


def concatenate_motions(frames, frame_ids) -> Motion:
    keys = frames[0].channels.keys()
    return Motion(np.asarray(frame_ids).copy(),
                  {k: np.concatenate([m.channels[k] for m in frames], axis=0) for k in keys})


def training_neighbor_rotations(estimator, features, k: int) -> np.ndarray:
    """(N, k, B, 3, 3) local rotations of the k training images nearest each feature row in
    the estimator's PCA space (the retrieval's own candidates, as extra starting poses)."""
    from . import manifold as mf

    x = estimator.pca_.transform(estimator._features(features)[0])
    if hasattr(estimator, "x_train_") and hasattr(estimator, "rotations_"):
        train_x, rotations = estimator.x_train_, estimator.rotations_
    elif hasattr(estimator, "x_img_") and hasattr(estimator, "node_rotations_"):
        train_x = estimator.x_img_
        rotations = estimator.node_rotations_[estimator.image_nodes_[:len(train_x)]]
    else:
        raise PipelineError(f"the {getattr(estimator, 'method', '?')} estimator keeps no training "
                            "poses to start the refinement from")
    idx, _ = mf.nearest_neighbors(train_x, x, min(int(k), len(train_x)))
    return np.asarray(rotations)[idx]


def training_pose_starts(model, dataset_path, k: int, estimate: Motion, rows) -> list[list[Motion]]:
    """Per row of ``estimate`` (dataset frames ``rows``), k one-frame motions: the nearest
    training poses with the estimate's root translation."""
    from .dataset import open_dataset
    from .kinematics import root_translation
    from .training import dataset_features, rotations_to_motion

    dataset = open_dataset(dataset_path)
    features, _ = dataset_features(dataset, model.estimator._preprocessor(), model.camera_names)
    neigh = training_neighbor_rotations(model.estimator, features[np.asarray(rows)], k)
    root = root_translation(model.skeleton, estimate)
    out = []
    for f in range(len(neigh)):
        motion = rotations_to_motion(model, neigh[f], np.repeat(root[f:f + 1], len(neigh[f]), 0),
                                     np.arange(len(neigh[f])))
        out.append([motion.select([j]) for j in range(len(neigh[f]))])
    return out


def refiner_for_model(model, **params) -> SilhouetteRefiner:
    """A refiner fitted to the model's own copy of its actor (``model.actor_dir``)."""
    from .actor import load_actor

    if model.actor_dir is None:
        raise PipelineError(f"{model.path}: the model keeps no actor, so its poses cannot be "
                            "refined against silhouettes (train it from datasets with an actor)")
    return SilhouetteRefiner(**params).fit(load_actor(model.actor_dir))


def refine_rotations(refiner: SilhouetteRefiner, model, rotations, world, cameras, masks_rows,
                     progress=None, start_rotations=None):
    """Refine per-frame local rotations (N, B, 3, 3) in ``model.bone_names`` order and world
    root positions (N, 3) against ``masks_rows[f][c]`` (camera c's mask, or None when the view
    is missing). Frames with no root position or no view are left as they are.
    ``start_rotations`` (N, K, B, 3, 3): extra starting poses per frame (e.g.
    :func:`training_neighbor_rotations`), placed at the frame's root.
    Returns refined copies of both and the per-frame info dicts."""
    from .camera import asf_to_world
    from .kinematics import local_rotations, root_translation
    from .root_tracking import world_to_asf_root
    from .training import rotations_to_motion

    rotations = np.array(rotations, dtype=float)
    world = np.array(world, dtype=float)
    infos = []
    for f in range(len(rotations)):
        views = [(c, m) for c, m in zip(cameras, masks_rows[f]) if m is not None]
        info = {"cost_before": np.nan, "cost_after": np.nan, "seconds": 0.0, "start": -1, "nfev": 0}
        if views and np.all(np.isfinite(world[f])):
            root = world_to_asf_root(world[f:f + 1], model.skeleton.scale)
            motion = rotations_to_motion(model, rotations[f:f + 1], root, [0])
            starts = []
            if start_rotations is not None:
                k = len(start_rotations[f])
                many = rotations_to_motion(model, start_rotations[f], np.repeat(root, k, 0), np.arange(k))
                starts = [many.select([j]) for j in range(k)]
            refined, info = refiner.refine(motion, [c for c, _ in views], [m for _, m in views],
                                           model.skeleton, starts)
            names, local = local_rotations(model.skeleton, refined)
            index = {n: j for j, n in enumerate(names)}
            rotations[f] = local[0, [index[n] for n in model.bone_names]]
            world[f] = asf_to_world(root_translation(model.skeleton, refined)[0] * model.skeleton.scale)
        infos.append(info)
        if progress is not None:
            progress.update(1)
    return rotations, world, infos
