"""Datasets in, trained model out, and a model applied to silhouettes: the glue of
``train``, ``predict`` and ``capture``.

A MODEL directory holds

- ``estimator/``: the fitted estimator (``model_io``: model.json + arrays.npz),
- ``actor.asf``: the skeleton whose bones the estimator's rotations belong to,
- ``training.json``: format version, camera names and image sizes (the views must come
  in this order at capture), the cameras themselves (``calibration``: each camera's size,
  K, dist, R, t at the model's image size, as the dataset's cameras.json has them, so that
  capture can tell a camera that moved; version 2, a version 1 model has none), bone names
  in estimator order, training datasets,
- ``actor/`` (optional): a copy of the actor (mesh, weights, bind pose) so that capture can
  refine the root against the posed body.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..cameras import Camera, camera_change, camera_to_dict
from ..core import (
    MARKER,
    VERB_TRAIN,
    FileFormatError,
    PipelineError,
    Progress,
    check_output_dir,
    output_directory,
    read_versioned_json,
    rotation_angle,
)
from ..motion import (
    Motion,
    Skeleton,
    local_rotations,
    motion_from_local_rotations,
    poses_from_motions,
    read_asf,
    retarget,
    sample_synthetic_poses,
    write_asf,
)
from ..render import Dataset, open_dataset
from .model_io import load_model, save_model
from .pose_estimator import make_estimator
from .silhouette_features import SilhouettePreprocessor

TRAINING_FORMAT = "silhouette-mocap-model"
TRAINING_FORMAT_VERSION = 2  # 2: the cameras (``calibration``)
TRAINING_FORMAT_OLDEST = 1  # read without the cameras: capture cannot check them


@dataclass
class TrainedModel:
    path: Path
    estimator: object
    skeleton: Skeleton
    info: dict

    @property
    def camera_names(self) -> list[str]:
        return list(self.info["cameras"])

    @property
    def recorded_cameras(self) -> list[Camera] | None:
        """The cameras the model was trained with, in ``camera_names`` order, at the model's
        image size; None for a model made before they were recorded."""
        entries = self.info.get("calibration")
        if entries is None:
            return None
        path = self.path / "training.json"
        if not isinstance(entries, list) or len(entries) != len(self.camera_names):
            raise FileFormatError(path, "the calibration entry does not list one camera per camera name")
        cameras = []
        for name, entry in zip(self.camera_names, entries):
            try:
                camera = Camera(entry["name"], entry["size"], entry["K"], entry["dist"], entry["R"], entry["t"])
            except (KeyError, TypeError, ValueError, PipelineError) as exc:
                raise FileFormatError(path, f"camera {name!r} of the calibration entry is unreadable ({exc})") from None
            if camera.name != name:
                raise FileFormatError(path, f"the calibration entry has camera {camera.name!r} where {name!r} belongs")
            cameras.append(camera)
        return cameras

    @property
    def bone_names(self) -> list[str]:
        return list(self.info["bones"])

    @property
    def actor_dir(self) -> Path | None:
        path = self.path / "actor"
        return path if path.is_dir() else None


def skeleton_parents(skeleton: Skeleton, names) -> np.ndarray:
    parents = skeleton.parents
    index = {n: i for i, n in enumerate(names)}
    return np.array([-1 if n == "root" else index[parents[n]] for n in names])


def bone_weights(skeleton: Skeleton, names) -> np.ndarray:
    """Weight of each bone in the pose feature: its length in metres, so that fingers and
    toes, which the silhouettes barely show, count little; the root counts like the spine."""
    lengths = np.array([0.0 if n == "root" else skeleton.bones[n].length * skeleton.scale for n in names])
    lengths[0] = max(lengths.max(), 1e-3)
    return lengths


def _check_compatible(datasets: list[Dataset]) -> None:
    first = datasets[0]
    for other in datasets[1:]:
        if other.camera_names != first.camera_names:
            raise PipelineError(
                f"{other.path}: cameras {other.camera_names} differ from {first.path}'s {first.camera_names}"
            )
        if other.image_sizes != first.image_sizes:
            raise PipelineError(f"{other.path}: image sizes differ from {first.path}'s")
        # the same names in another rig: the model would record the first rig and mix the two
        for mine, theirs in zip(first.cameras(), other.cameras()):
            words = camera_change(mine, theirs).beyond()
            if words:
                raise PipelineError(
                    f"{other.path}: camera {theirs.name!r} {', '.join(words)} from {first.path}'s; "
                    "datasets rendered in different calibrations do not make one model"
                )
        if set(other.skeleton.bones) != set(first.skeleton.bones):
            raise PipelineError(f"{other.path}: its actor's bones differ from {first.path}'s")


def dataset_features(
    dataset: Dataset, preprocessor: SilhouettePreprocessor, camera_order=None, progress: Progress | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(N, P) float32 features and (N, V) empty-view flags, streamed chunk by chunk."""
    order = list(range(len(dataset.camera_names)))
    if camera_order is not None:
        missing = [c for c in camera_order if c not in dataset.camera_names]
        if missing:
            raise PipelineError(
                f"{dataset.path}: no camera {missing[0]!r}; the model was trained on cameras {', '.join(camera_order)}"
            )
        order = [dataset.camera_names.index(c) for c in camera_order]
    features, empty = [], []
    for rows, masks in dataset.iter_chunks():
        batch = preprocessor.transform([masks[c] for c in order])
        features.append(batch.features.astype(np.float32))
        empty.append(batch.empty)
        if progress:
            progress.update(rows.stop - rows.start)
    return np.concatenate(features), np.concatenate(empty)


def dataset_rotations(dataset: Dataset, skeleton: Skeleton | None = None) -> tuple[list[str], np.ndarray]:
    motion = dataset.poses
    if skeleton is not None and skeleton is not dataset.skeleton:
        motion = retarget(dataset.skeleton, motion, skeleton)
        return local_rotations(skeleton, motion)
    return local_rotations(dataset.skeleton, motion)


# the aligned method's whole-body setting (experiments/experiment_aligned_params.py, scored on one
# left-out take and checked on three others); the estimator's own defaults are the
# single-joint setting of the report's shoulder experiment
WHOLE_BODY_PARAMS = {"n_components": 96, "mu": 1e4, "k_lle": 40, "k_gen": 40, "weights": "uniform"}


def moving_bones(rotations, names, degrees: float = 15.0) -> list[str]:
    """Bones (root excluded) whose local rotation strays more than ``degrees`` from its
    first training pose in at least a tenth of the poses (N, B, 3, 3)."""
    rotations = np.asarray(rotations)
    rel = np.einsum("bji,nbjk->nbik", rotations[0], rotations)
    spread = np.percentile(np.degrees(rotation_angle(rel)), 90, axis=0)
    return [n for n, s in zip(names, spread) if n != "root" and s > degrees]


def method_defaults(method: str, rotations, names) -> tuple[dict, str]:
    """Parameters the data calls for beyond the estimator's defaults, and why: the aligned
    method gets the whole-body setting when four or more bones move and there are at least
    1,000 training poses to embed in its 96 dimensions."""
    if method != "aligned":
        return {}, ""
    moving = moving_bones(rotations, names)
    if len(moving) >= 4 and len(rotations) >= 1000:
        return dict(WHOLE_BODY_PARAMS), (
            f"{len(moving)} bones move: whole-body setting d 96, mu 1e4, "
            "k_lle 40, the mean of k_gen 40 poses (any of them given on the "
            "command line wins)"
        )
    return {}, ""


def chosen_cameras(dataset: Dataset, cameras=None) -> tuple[list[str], list]:
    """The camera names a model trains on (all the dataset's, or the ``cameras`` named, in
    the order given) and their image sizes; an unknown or repeated name is an error."""
    if cameras is None:
        return list(dataset.camera_names), list(dataset.image_sizes)
    cameras = list(cameras)
    if not cameras:
        raise PipelineError("--cameras names no camera")
    for name in cameras:
        if name not in dataset.camera_names:
            raise PipelineError(
                f"{dataset.path}: no camera {name!r} to train on (its cameras: {', '.join(dataset.camera_names)})"
            )
        if cameras.count(name) > 1:
            raise PipelineError(f"--cameras names camera {name!r} twice")
    sizes = [dataset.image_sizes[dataset.camera_names.index(n)] for n in cameras]
    return cameras, sizes


def train_model(
    dataset_paths,
    out,
    method: str = "aligned",
    extra_motions=(),
    synthetic: int = 0,
    seed: int = 0,
    cameras=None,
    overwrite: bool = False,
    **params,
) -> TrainedModel:
    """Fit an estimator on one or more datasets of the same actor and cameras; write MODEL.
    ``cameras``: train on these of the datasets' views only (default all), e.g. to keep one
    camera out for judging a capture. Parameters not given take :func:`method_defaults`
    where the data calls for them. ``out`` follows :mod:`pipeline.core.outputs` (checked
    first): an earlier model there is replaced only with ``overwrite``."""
    check_output_dir(out, VERB_TRAIN, overwrite)
    datasets = [open_dataset(p) for p in dataset_paths]
    _check_compatible(datasets)
    camera_names, image_sizes = chosen_cameras(datasets[0], cameras)
    rendered = {c.name: c for c in datasets[0].cameras()}
    skeleton = datasets[0].skeleton
    names = ["root", *skeleton.topological_order()]
    defaults = {
        "parents": skeleton_parents(skeleton, names).tolist(),
        "bone_weights": bone_weights(skeleton, names).tolist(),
    }
    rotations = np.concatenate([dataset_rotations(d, skeleton)[1] for d in datasets])
    chosen, why = method_defaults(method, rotations, names)
    if why:
        print(f"parameters: {why}", flush=True)
    estimator = make_estimator(method, **{**defaults, **chosen, **params})
    prep = estimator.preprocessor()
    total = sum(d.n_frames for d in datasets)
    with Progress(total, label="features", unit="frames") as progress:
        parts = [dataset_features(d, prep, camera_names, progress) for d in datasets]
    features = np.concatenate([p[0] for p in parts])
    extra = None
    extra_sets = []
    if extra_motions:
        extra_sets.append(poses_from_motions(skeleton, extra_motions))
    if synthetic > 0:
        extra_sets.append(
            sample_synthetic_poses(skeleton, synthetic, bind=datasets[0].poses.select([0]), seed=seed + 7919)
        )
    if extra_sets:
        extra = np.concatenate([local_rotations(skeleton, s.motion)[1] for s in extra_sets])
    print(
        f"fitting {method} on {features.shape[0]} frames x {features.shape[1]} features"
        + (f" + {len(extra)} extra poses" if extra is not None else ""),
        flush=True,
    )
    estimator.fit(features, rotations, extra_poses=extra)
    info = {
        "format": TRAINING_FORMAT,
        "format_version": TRAINING_FORMAT_VERSION,
        "method": method,
        "cameras": camera_names,
        "image_sizes": image_sizes,
        "calibration": [camera_to_dict(rendered[n]) for n in camera_names],
        "bones": names,
        "datasets": [str(Path(p).resolve()) for p in dataset_paths],
        "n_frames": int(features.shape[0]),
        "n_extra_poses": 0 if extra is None else int(len(extra)),
        "params": {**chosen, **params},
    }
    out = Path(out)
    with output_directory(out, VERB_TRAIN, overwrite) as tmp:
        save_model(estimator, tmp / "estimator")
        write_asf(skeleton, tmp / "actor.asf")
        actor = Path(datasets[0].manifest.get("actor", ""))
        if actor.is_dir():
            shutil.copytree(actor, tmp / "actor", ignore=shutil.ignore_patterns("*.blend", "*.blend1", MARKER))
        (tmp / "training.json").write_text(json.dumps(info, indent=2) + "\n")
    return TrainedModel(out, estimator, skeleton, info)


def open_model(path) -> TrainedModel:
    path = Path(path)
    if not path.is_dir():
        raise PipelineError(f"{path}: no such model directory")
    info = read_versioned_json(
        path / "training.json", TRAINING_FORMAT, TRAINING_FORMAT_VERSION, "'pipeline train'", TRAINING_FORMAT_OLDEST
    )
    estimator = load_model(path / "estimator")
    skeleton = read_asf(path / "actor.asf")
    return TrainedModel(path, estimator, skeleton, info)


def rotations_to_motion(model: TrainedModel, rotations, root_asf, frame_ids) -> Motion:
    return motion_from_local_rotations(model.skeleton, model.bone_names, rotations, root_asf, frame_ids)
