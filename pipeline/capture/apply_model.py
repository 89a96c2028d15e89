"""A trained model applied to silhouettes: root positions located, a refiner fitted to the
model's actor and training poses, a whole dataset predicted (``predict``)."""

from __future__ import annotations

import numpy as np

from ..actor import LinearBlendSkin, bone_frames, load_actor
from ..core import PipelineError, Progress, asf_to_world
from ..learn import TrainedModel, dataset_features, rotations_to_motion
from ..motion import Motion, forward_kinematics, retarget, root_translation
from ..render import Dataset, open_dataset
from .parallel_refinement import check_workers, refine_in_parallel
from .refine_frame import SilhouetteRefiner
from .root_tracking import RootTracker, body_points_from_pose, world_to_asf_root


def training_pose_starts(model, dataset_path, k: int, estimate: Motion, rows) -> list[list[Motion]]:
    """Per row of ``estimate`` (dataset frames ``rows``), k one-frame motions: the nearest
    training poses with the estimate's root translation."""
    dataset = open_dataset(dataset_path)
    features, _ = dataset_features(dataset, model.estimator.preprocessor(), model.camera_names)
    neigh = model.estimator.candidates(features[np.asarray(rows)], k)
    root = root_translation(model.skeleton, estimate)
    out = []
    for f in range(len(neigh)):
        motion = rotations_to_motion(
            model, neigh[f], np.repeat(root[f : f + 1], len(neigh[f]), 0), np.arange(len(neigh[f]))
        )
        out.append([motion.select([j]) for j in range(len(neigh[f]))])
    return out


def training_pose_pool(estimator):
    """(N, B, 3, 3) local rotations of the poses an estimator was trained on (the aligned
    method's pose nodes include its extra poses), or None if it keeps none (ridge, kpca)."""
    for name in ("node_rotations_", "rotations_"):
        if hasattr(estimator, name):
            return np.asarray(getattr(estimator, name))
    return None


def refiner_for_model(model, search: bool = True, **params) -> SilhouetteRefiner:
    """A refiner fitted to the model's own copy of its actor (``model.actor_dir``), its
    limb candidates drawn from the model's training poses when the estimator keeps them;
    ``search=False`` turns the limb search, the reversed-heading track (and an orientation
    search asked for in ``params``) off."""
    if model.actor_dir is None:
        raise PipelineError(
            f"{model.path}: the model keeps no actor, so its poses cannot be "
            "refined against silhouettes (train it from datasets with an actor)"
        )
    pool = training_pose_pool(model.estimator) if model.estimator is not None else None
    return fit_refiner(model, load_actor(model.actor_dir), pool, search, **params)


def fit_refiner(model, actor, pool=None, search: bool = True, **params) -> SilhouetteRefiner:
    """A refiner fitted to ``actor``, its limb candidates drawn from ``pool`` (N, B, 3, 3)
    local rotations in ``model.bone_names`` order, if given; ``search`` as
    :func:`refiner_for_model`."""
    poses = None
    if pool is not None:
        poses = rotations_to_motion(model, pool, np.zeros((len(pool), 3)), np.arange(len(pool)))
        if model.skeleton is not actor.skeleton:
            poses = retarget(model.skeleton, poses, actor.skeleton)
    if not search:
        params.update(part_candidates=0, search_orientation=False, heading_window=0)
    return SilhouetteRefiner(**params).fit(actor, poses)


class BodyPoints:
    """Surface points of the posed actor relative to its root, in world axes, for the
    root refinement; points along the bones when the model carries no actor.

    ``skin_kept`` skins only the points kept (every ``V // max_points``-th vertex) instead
    of the whole mesh before keeping them: the same points, rounded differently."""

    def __init__(self, model: TrainedModel, max_points: int = 1500, skin_kept: bool = False):
        self.model = model
        self.actor = None
        if model.actor_dir is not None:
            try:
                self.actor = load_actor(model.actor_dir)
            except PipelineError:
                self.actor = None
        self.max_points = max_points
        self.kept_skin = None
        if skin_kept and self.actor is not None:
            skin = self.actor.skin
            step = max(1, len(skin.rest_vertices) // max_points)
            rest, weights = skin.rest_vertices[::step], skin.weights[::step]
            self.kept_skin = LinearBlendSkin(rest, weights, skin.bone_names, skin.rest_rotations, skin.rest_origins)

    def __call__(self, rotations) -> list[np.ndarray]:
        n = rotations.shape[0]
        motion = rotations_to_motion(self.model, rotations, np.zeros((n, 3)), np.arange(n))
        pose = forward_kinematics(self.model.skeleton, motion)
        if self.actor is None:
            return [body_points_from_pose(pose, i) for i in range(n)]
        if self.kept_skin is not None:
            _, rotations, origins = bone_frames(self.actor.skeleton, self.actor.motion_for(motion, self.model.skeleton))
            return list(asf_to_world(self.kept_skin.deform(rotations, origins) - pose.starts[:, :1]))
        verts = self.actor.pose_vertices(motion, self.model.skeleton) - pose.starts[:, :1]
        step = max(1, verts.shape[1] // self.max_points)
        return [asf_to_world(v[::step]) for v in verts]


def predict_dataset(
    model: TrainedModel,
    dataset_path,
    mode: str = "fast",
    refine: bool = False,
    refine_starts: int = 0,
    refine_passes: int = 3,
    refine_search: bool = True,
    refine_impl: str = "fast",
    workers: int | None = None,
) -> tuple[Motion, dict]:
    """Poses of every frame of a dataset, with the root placed from the silhouettes;
    ``refine`` then fits each pose to the silhouettes (:mod:`pipeline.capture.refine_frame`,
    ``refine_passes`` tracking passes, the limb search and the reversed-heading track unless
    ``refine_search`` is off), also starting from the ``refine_starts`` nearest training
    poses; ``refine_impl`` as :class:`SilhouetteRefiner`'s ``impl``; ``workers`` processes
    refine segments of the dataset in parallel (None: the machine's cores; the motion is the
    same for any number: :mod:`pipeline.capture.parallel_refinement`)."""
    if refine and refine_passes < 1:
        raise PipelineError(f"--refine-passes must be 1 or more, got {refine_passes}")
    workers = check_workers(workers)
    dataset = open_dataset(dataset_path)
    prep = model.estimator.preprocessor()
    with Progress(dataset.n_frames, label="features", unit="frames") as progress:
        features, _ = dataset_features(dataset, prep, model.camera_names, progress)
    rotations, quality = model.estimator.predict_with_quality(features, mode=mode)
    cams, rows = dataset_views(model, dataset)
    world = locate_roots(model, cams, rows, rotations)
    if refine:
        starts = model.estimator.candidates(features, refine_starts) if refine_starts > 0 else None
        refiner = refiner_for_model(model, search=refine_search, impl=refine_impl)
        with Progress(dataset.n_frames * refine_passes, label="refine", unit="frames") as progress:
            rotations, world = refine_in_parallel(
                refiner, model, rotations, world, cams, rows, refine_passes, workers, progress, starts
            )
    root = world_to_asf_root(fill_position_gaps(world), model.skeleton.scale)
    return rotations_to_motion(model, rotations, root, dataset.frame_ids), quality


def dataset_views(model: TrainedModel, dataset: Dataset):
    """The dataset's cameras in the model's order and its silhouettes by frame in that order
    (``rows[f][c]``, read as they are asked for)."""
    rows = dataset.mask_rows(model.camera_names)  # first: its error names a camera the dataset lacks
    cameras = {c.name: c for c in dataset.cameras()}
    return [cameras[n] for n in model.camera_names], rows


def locate_roots(model: TrainedModel, cameras, masks_rows, rotations, batch: int = 256) -> np.ndarray:
    """(N, 3) world root positions of posed frames from their silhouettes (``masks_rows[f][c]``
    for camera c in ``model.camera_names`` order, None where missing); NaN where a frame
    cannot be placed."""
    tracker = RootTracker()
    body = BodyPoints(model)
    n = len(rotations)
    world = np.full((n, 3), np.nan)
    for start in range(0, n, batch):
        rows = np.arange(start, min(start + batch, n))
        points = body(rotations[rows])
        for i, row in enumerate(rows):
            views = masks_rows[row]
            position = tracker.locate(
                cameras, {name: views[c] for c, name in enumerate(model.camera_names)}, points[i]
            )[0]
            if position is not None:
                world[row] = position
    return world


def fill_position_gaps(values: np.ndarray) -> np.ndarray:
    """Rows with a NaN (a frame whose root could not be placed) interpolated linearly from
    the rows around them; all zeros when no row is known."""
    out = values.copy()
    good = np.all(np.isfinite(out), axis=1)
    if not good.any():
        return np.zeros_like(out)
    idx = np.arange(len(out))
    for k in range(out.shape[1]):
        out[:, k] = np.interp(idx, idx[good], out[good, k])
    return out
