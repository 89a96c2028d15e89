"""Shared pieces of the experiment scripts (experiments/experiment_*.py).

Everything is built from the bundled assets and cached under ``out/bench/`` (gitignored),
so a second run only repeats the learning:

- actors: ``out/bench/actors/<body>_scanned`` (simulate-scan → reconstruct → actor build,
  the product's training actor), ``<body>_mesh`` (actor build on the true mesh: the person
  who is filmed);
- datasets: ``out/bench/datasets/<name>`` (``render_dataset``, which itself skips a dataset
  already rendered with the same settings);
- features: ``out/bench/features/<name>_<size>_<aspect>.npz``, keyed by the dataset's
  settings digest.

The two cases of docs/conventions.md: the **product's case** trains on ``<body>_scanned`` and tests on
``<body>_mesh``; the **generic case** trains on the same model and tests on the other body's
``_mesh`` actor. A third test set, the training actor itself, separates the model gap from
the method's own error.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from pipeline.core.errors import PipelineError
from pipeline.motion.acclaim import Motion

REPO = Path(__file__).resolve().parents[1]

ASSETS = REPO / "assets"
CALIB = ASSETS / "calib" / "pose2sim_Calib_scene.toml"
TEMPLATE = ASSETS / "cmu" / "02.asf"
OUT = REPO / "out" / "bench"
FIGURES = OUT / "figures"
BODIES = ("male", "female")
CMU_TAKES = ("02_01.amc", "charleston1.amc", "pirouette.amc", "backflip.amc")

_START = time.monotonic()


# --------------------------------------------------------------------------- logging


def log(message: str) -> None:
    print(f"[{time.monotonic() - _START:6.1f} s] {message}", flush=True)


class Timings:
    """Wall-clock seconds of named stages, printed as a table at the end."""

    def __init__(self):
        self.seconds: dict[str, float] = {}

    def __call__(self, name: str):
        timings = self

        class _Stage:
            def __enter__(self):
                self.t = time.monotonic()
                return self

            def __exit__(self, *exc):
                timings.seconds[name] = timings.seconds.get(name, 0.0) + time.monotonic() - self.t

        return _Stage()

    def table(self) -> str:
        rows = [[name, f"{s:.1f}"] for name, s in self.seconds.items()]
        rows.append(["total (since start)", f"{time.monotonic() - _START:.1f}"])
        return markdown_table(["stage", "wall s"], rows)


def machine_line() -> str:
    try:
        load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
    except OSError:
        load = "?"
    return (
        f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"load average at start {load}"
    )


def markdown_table(headers, rows) -> str:
    cells = [[str(c) for c in headers]] + [[str(c) for c in r] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]
    lines = [
        "| " + " | ".join(c.ljust(w) for c, w in zip(cells[0], widths)) + " |",
        "|" + "|".join("-" * (w + 2) for w in widths) + "|",
    ]
    lines += ["| " + " | ".join(c.ljust(w) for c, w in zip(r, widths)) + " |" for r in cells[1:]]
    return "\n".join(lines)


def parse_setting(item: str):
    """NAME=VALUE from a command line as (name, int, float or the word itself)."""
    key, _, value = item.partition("=")
    for kind in (int, float):
        try:
            return key, kind(value)
        except ValueError:
            pass
    return key, value


def write_results(name: str, payload: dict) -> Path:
    path = OUT / f"{name}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(payload, indent=2, default=float) + "\n")
    return path


def finish(timings: Timings, results: dict, name: str) -> Path:
    """Print the timings and write the results (out/bench/<name>.json)."""
    print("\n== timings")
    print(timings.table())
    results["timings"] = timings.seconds
    path = write_results(name, results)
    log(f"results -> {path}")
    return path


# --------------------------------------------------------------------------- actors


def _cli(*args) -> None:
    from pipeline.cli import main

    code = main([str(a) for a in args])
    if code:
        raise PipelineError(f"python -m pipeline {' '.join(map(str, args))} failed ({code})")


WEIGHTS = "heat"  # the product's default skin weights (actor build --weights)


def _actor_done(path: Path, weights: str) -> bool:
    try:
        report = json.loads((path / "fit_report.json").read_text())
    except (OSError, json.JSONDecodeError):
        return False
    return (path / "weights.npz").is_file() and report.get("weights", {}).get("method") == weights


def _build(source: Path, actor: Path, weights: str) -> None:
    import shutil

    shutil.rmtree(actor, ignore_errors=True)
    _cli("actor", "build", "--mesh", source, "--asf", TEMPLATE, "--out", actor, "--no-blend", "--weights", weights)


def scanned_actor(body: str, seed: int = 0, weights: str = WEIGHTS) -> Path:
    """The product's training actor of a bundled body: laser scan (front + back, 2 mm noise)
    → RBF mesh → fitted skeleton + skin weights."""
    root = OUT / "actors"
    actor = root / f"{body}_scanned_{weights}"
    if _actor_done(actor, weights):
        return actor
    root.mkdir(parents=True, exist_ok=True)
    scan, recon = root / f"{body}_scan.ply", root / f"{body}_recon.obj"
    log(f"actor: simulating a scan of {body} and reconstructing it")
    if not scan.is_file():
        _cli(
            "actor", "simulate-scan", ASSETS / "actors" / f"{body}.obj", "--out", scan, "--noise-mm", 2, "--seed", seed
        )
    if not recon.is_file():
        _cli("actor", "reconstruct", scan, "--out", recon, "--quiet")
    _build(recon, actor, weights)
    return actor


def rescanned_actor(body: str, seed: int = 1, weights: str = WEIGHTS) -> Path:
    """A second actor of the same person made only from what the product has at training
    time: the training actor's own mesh scanned again (other noise, other seed) and
    rebuilt. Validation renders of it carry a scan → mesh gap like the one between the
    training actor and the real person, which renders of the training actor itself lack."""
    root = OUT / "actors"
    actor = root / f"{body}_rescanned_{weights}"
    if _actor_done(actor, weights):
        return actor
    source = scanned_actor(body, weights=weights) / "mesh.obj"
    scan, recon = root / f"{body}_rescan.ply", root / f"{body}_rerecon.obj"
    log(f"actor: scanning the {body} training actor again for the validation actor")
    if not scan.is_file():
        _cli(
            "actor",
            "simulate-scan",
            source,
            "--out",
            scan,
            "--noise-mm",
            2,
            "--seed",
            seed,
            "--up",
            "+Y",
            "--front",
            "+Z",
        )
    if not recon.is_file():
        _cli("actor", "reconstruct", scan, "--out", recon, "--quiet")
    _build(recon, actor, weights)
    return actor


def mesh_actor(body: str, weights: str = WEIGHTS) -> Path:
    """The bundled body's true mesh as an actor (the person in the footage)."""
    actor = OUT / "actors" / f"{body}_mesh_{weights}"
    if not _actor_done(actor, weights):
        log(f"actor: building {body} from its true mesh")
        (OUT / "actors").mkdir(parents=True, exist_ok=True)
        _build(ASSETS / "actors" / f"{body}.obj", actor, weights)
    return actor


def other_body(body: str) -> str:
    return next(b for b in BODIES if b != body)


# --------------------------------------------------------------------------- poses


def shoulder_training_poses(actor, n: int, seed: int, joints=("lhumerus",), margin_deg: float = 0.0):
    """What ``render --joints lhumerus --synthetic N --no-yaw --seed S`` renders.

    ``margin_deg`` > 0 widens every sampled DOF's ASF limits by that much on both sides
    (still capped at ±180°): performers leave the template's limits, and a pose outside the
    sampled box can only be reached by extrapolation.
    """
    from pipeline.motion.training_poses import PoseSet, sample_synthetic_poses

    poses = sample_synthetic_poses(actor.skeleton, n, bind=actor.bind, joints=list(joints), yaw=False, seed=seed)
    if margin_deg <= 0:
        return poses
    rng = np.random.default_rng(seed + 104729)
    channels = dict(poses.motion.channels)
    pad = np.radians(margin_deg)
    for name in joints:
        bone = actor.skeleton.bones[name]
        values = channels[name].copy()
        for i, (lo, hi) in enumerate(bone.limits or [(-np.pi / 3, np.pi / 3)] * len(bone.dofs)):
            values[:, i] = rng.uniform(max(lo - pad, -np.pi), min(hi + pad, np.pi), n)
        channels[name] = values
    return PoseSet(poses.skeleton, Motion(poses.motion.frame_ids.copy(), channels), poses.offsets, poses.sources)


def cmu_shoulder_poses(actor, per_take: int, bone: str = "lhumerus", takes=CMU_TAKES):
    """The ``bone`` channels of evenly spaced frames of the bundled CMU takes (retargeted to
    the actor by bone name), every other bone at the actor's bind pose."""
    from pipeline.motion.training_poses import PoseSet, poses_from_motions

    values, sources = [], []
    for take in takes:
        moved = poses_from_motions(actor.skeleton, [ASSETS / "cmu" / take])
        rows = np.unique(np.linspace(0, moved.n_frames - 1, min(per_take, moved.n_frames)).astype(int))
        values.append(moved.motion.channels[bone][rows])
        sources += [moved.sources[r] for r in rows]
    values = np.concatenate(values)
    base = shoulder_training_poses(actor, len(values), seed=0, joints=(bone,))
    channels = dict(base.motion.channels)
    channels[bone] = values
    motion = Motion(base.motion.frame_ids.copy(), channels)
    return PoseSet(base.skeleton, motion, base.offsets, sources)


# --------------------------------------------------------------------------- datasets


def render_cached(name: str, actor_dir: Path, pose_set, scale: float, workers: int = 2):
    """Render ``pose_set`` on the actor into ``out/bench/datasets/<name>`` (skipped when
    already rendered with the same settings) and open it."""
    from pipeline.cameras.calibration import load_calibration
    from pipeline.render.dataset import open_dataset
    from pipeline.render.render_dataset import render_dataset

    out = OUT / "datasets" / name
    try:
        data = open_dataset(out)
        if _same_render(data, actor_dir, pose_set, scale):
            return data
    except PipelineError:
        pass
    log(f"render {name}: {pose_set.n_frames} frames x 4 cameras at scale {scale:g}")
    cameras = load_calibration(CALIB)
    render_dataset(
        actor_dir,
        cameras,
        pose_set,
        out,
        scale=scale,
        workers=min(workers, os.cpu_count() or 1),
        overwrite=True,
        progress=False,
    )
    return open_dataset(out)


def render_takes(actor, calib, out, motions, frames, scale, *extra) -> None:
    """``python -m pipeline render`` of ``motions`` into ``out``, unless a finished render
    is there already; ``extra``: more render arguments."""
    if (out / "manifest.json").is_file():
        return
    _cli(
        "render", "--actor", actor, "--cameras", calib, "--out", out, "--motion", *motions,
        "--frames", frames, "--scale", scale, *extra,
    )  # fmt: skip


def masks_folder(dataset, folder) -> None:
    """A rendered dataset's masks as a ``capture --masks`` folder (``<camera>/<frame>.png``),
    unless the folder is there already."""
    import cv2

    if folder.is_dir():
        return
    for cam in dataset.camera_names:
        (folder / cam).mkdir(parents=True, exist_ok=True)
        for fid, mask in zip(dataset.frame_ids, dataset.masks(cam)):
            cv2.imwrite(str(folder / cam / f"{int(fid):06d}.png"), mask)


def _same_render(data, actor_dir, pose_set, scale) -> bool:
    from pipeline.render.render_dataset import pose_bytes

    settings = data.manifest.get("settings", {})
    return (
        settings.get("scale") == float(scale)
        and settings.get("actor") == str(Path(actor_dir).resolve())
        and settings.get("poses") == hashlib.sha256(pose_bytes(pose_set)).hexdigest()[:16]
    )


def dataset_key(data) -> str:
    return (
        str(data.manifest.get("settings_digest", ""))
        or hashlib.sha256(json.dumps(data.manifest, sort_keys=True).encode()).hexdigest()[:16]
    )


def load_masks(data) -> list[np.ndarray]:
    return [data.masks(c) for c in range(len(data.camera_names))]


def features_cached(data, size: int = 60, aspect: str = "pad", margin: float = 0.05) -> np.ndarray:
    """(N, V·size²) float32 silhouette features of a dataset, cached by its settings."""
    from pipeline.learn.silhouette_features import extract_features

    path = OUT / "features" / f"{data.path.name}_{size}_{aspect}_{margin:g}.npz"
    key = dataset_key(data)
    if path.is_file():
        with np.load(path, allow_pickle=False) as f:
            if str(f["key"]) == key:
                return f["features"]
    feats = extract_features(load_masks(data), size, margin, aspect).features
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, features=feats, key=np.array(key))
    return feats


def rotations_of(data, skeleton=None) -> np.ndarray:
    from pipeline.learn.training import dataset_rotations

    return dataset_rotations(data, skeleton)[1]


def estimator_defaults(skeleton) -> dict:
    """The pose-feature parameters ``train_model`` gives every estimator."""
    from pipeline.learn.training import bone_weights, skeleton_parents

    names = bone_names(skeleton)
    return {
        "parents": skeleton_parents(skeleton, names).tolist(),
        "bone_weights": bone_weights(skeleton, names).tolist(),
    }


def bone_names(skeleton) -> list[str]:
    return ["root", *skeleton.topological_order()]


# --------------------------------------------------------------------------- scoring


class Scorer:
    """Bone-axis error (eq. 33) of estimated local rotations against a test dataset's truth.

    The truth is posed on the test actor's skeleton, the estimate on the training actor's
    (``evaluate_motions(..., estimate_skeleton=...)``), so what is compared is each bone's
    world direction — what the cameras see.
    """

    def __init__(self, test_data, train_skeleton, bones=("lhumerus",)):
        from pipeline.motion.kinematics import forward_kinematics

        self.data = test_data
        self.truth_skeleton = test_data.skeleton
        self.truth = test_data.poses
        self.skeleton = train_skeleton
        self.names = bone_names(train_skeleton)
        self.bones = list(bones)
        self._truth_pose = forward_kinematics(self.truth_skeleton, self.truth)

    def motion(self, rotations) -> Motion:
        from pipeline.motion.kinematics import motion_from_local_rotations

        n = rotations.shape[0]
        return motion_from_local_rotations(self.skeleton, self.names, rotations, np.zeros((n, 3)), self.truth.frame_ids)

    def per_frame(self, rotations) -> np.ndarray:
        """(N,) error in degrees, averaged over the scored bones."""
        from pipeline.motion.kinematics import forward_kinematics
        from pipeline.motion.metrics import pose_errors

        pose = forward_kinematics(self.skeleton, self.motion(rotations))
        return pose_errors(self._truth_pose, pose, self.bones)["angle_deg"].mean(axis=1)

    def report(self, rotations) -> dict:
        """``pipeline evaluate``'s JSON (evaluate_motions) for these estimates."""
        from pipeline.motion.metrics import evaluate_motions

        return evaluate_motions(
            self.truth_skeleton, self.truth, self.motion(rotations), bones=self.bones, estimate_skeleton=self.skeleton
        )

    def directions(self, rotations=None, bone="lhumerus") -> np.ndarray:
        """(N, 3) world unit direction of ``bone`` (the truth when ``rotations`` is None)."""
        from pipeline.motion.kinematics import forward_kinematics

        pose = self._truth_pose if rotations is None else forward_kinematics(self.skeleton, self.motion(rotations))
        return pose.directions()[:, pose.index(bone)]


def summary(errors) -> dict:
    e = np.asarray(errors, float)
    return {
        "mean": float(e.mean()),
        "median": float(np.median(e)),
        "p90": float(np.percentile(e, 90)),
        "max": float(e.max()),
        "n": int(e.size),
    }


def bone_directions(skeleton, rotations, bone="lhumerus") -> np.ndarray:
    """(N, 3) world direction of ``bone`` for local rotations on ``skeleton``."""
    from pipeline.motion.kinematics import forward_kinematics, motion_from_local_rotations

    n = rotations.shape[0]
    motion = motion_from_local_rotations(
        skeleton, bone_names(skeleton), rotations, np.zeros((n, 3)), np.arange(1, n + 1)
    )
    pose = forward_kinematics(skeleton, motion)
    return pose.directions()[:, pose.index(bone)]


def angle_deg(a, b) -> np.ndarray:
    cos = np.clip(np.sum(a * b, axis=-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1)), -1, 1)
    return np.degrees(np.arccos(cos))


# --------------------------------------------------------------------------- corruption

CORRUPTIONS = ("erode", "dilate", "holes", "blobs", "shadow")


def corrupt_masks(masks, kind: str, strength: float, seed: int = 0) -> list[np.ndarray]:
    """Silhouettes spoilt the way real segmentation spoils them, per view and frame.

    ``strength`` 0 leaves them untouched. Boundary shifts are in pixels of the masks given
    (at the default render scale 1/8 one pixel is about 1.4 cm on a body 3 m away); sizes
    of added or removed shapes are relative to the silhouette's height h in that view:

    - erode / dilate: the boundary moves in / out by ``strength`` pixels (sub-pixel: the
      mask is blurred and thresholded at the level a straight edge that far away would
      have, so thin limbs thin out and vanish first, as they do in real segmentation);
    - holes: round(2·strength) ellipses of radius 0.02–0.05·h cut out of the silhouette;
    - blobs: round(2·strength) ellipses of that size added touching its outline;
    - shadow: a floor shadow, a strip at the feet 0.02·h·strength high reaching
      0.15·h·strength to one side.
    """
    import cv2

    if kind not in CORRUPTIONS:
        raise PipelineError(f"unknown corruption {kind!r}; choose one of {', '.join(CORRUPTIONS)}")
    rng = np.random.default_rng(seed)
    out = []
    for view in masks:
        spoilt = np.array(view, dtype=np.uint8, copy=True)
        if strength > 0:
            for f in range(spoilt.shape[0]):
                _corrupt_one(spoilt[f], kind, strength, rng, cv2)
        out.append(spoilt)
    return out


def _corrupt_one(mask, kind, strength, rng, cv2):
    from math import erf, sqrt

    ys, xs = np.nonzero(mask)
    if ys.size == 0:
        return
    h = float(ys.max() - ys.min() + 1)
    if kind in ("erode", "dilate"):
        shift = float(strength)
        sigma = max(1.0, shift / 1.5)
        signed = shift if kind == "erode" else -shift
        level = 0.5 * (1 + erf(signed / (sigma * sqrt(2))))
        blurred = cv2.GaussianBlur((mask > 0).astype(np.float32), (0, 0), sigma)
        mask[:] = np.where(blurred > level, 255, 0).astype(np.uint8)
        return
    if kind in ("holes", "blobs"):
        count = int(round(2 * strength))
        if kind == "blobs":
            fg = (mask > 0).astype(np.uint8)
            ring = cv2.dilate(fg, np.ones((3, 3), np.uint8)) - fg
            py, px = np.nonzero(ring)
        else:
            py, px = ys, xs
        for _ in range(count):
            i = rng.integers(py.size)
            axes = tuple(int(max(1, round(v))) for v in rng.uniform(0.02, 0.05, 2) * h)
            value = 0 if kind == "holes" else 255
            cv2.ellipse(mask, (int(px[i]), int(py[i])), axes, float(rng.uniform(0, 180)), 0, 360, value, -1)
        return
    # shadow: at the lowest rows of the silhouette (the feet), towards a random side
    bottom = int(ys.max())
    feet = xs[ys >= bottom - max(1, int(0.03 * h))]
    height = max(1, int(round(0.02 * h * strength)))
    reach = max(1, int(round(0.15 * h * strength)))
    if rng.random() < 0.5:
        x0, x1 = int(feet.min()), int(feet.max()) + reach
    else:
        x0, x1 = int(feet.min()) - reach, int(feet.max())
    mask[max(0, bottom - height + 1) : bottom + 1, max(0, x0) : max(0, x1 + 1)] = 255


# --------------------------------------------------------------------------- plotting


def pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


FIGURE_TAG = {"prefix": ""}  # "quick_" for smoke runs, so they never overwrite the real figures


def save_figure(fig, name: str, dpi: int = 90) -> Path:
    FIGURES.mkdir(parents=True, exist_ok=True)
    path = FIGURES / f"{FIGURE_TAG['prefix']}{name}.png"
    fig.savefig(path, dpi=dpi, bbox_inches="tight")
    pyplot().close(fig)
    log(f"figure -> {path.relative_to(REPO)} ({path.stat().st_size / 1024:.0f} kB)")
    return path
