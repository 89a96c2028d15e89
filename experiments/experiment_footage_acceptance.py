"""The refined capture from colour footage on a case the method was not chosen on: another
body's scan as the actor, a camera rig generated here, a take held out of training, and
photographs the segmentation was not tuned on as the room.

    .venv/bin/python experiments/experiment_footage_acceptance.py [--body female] [--seed 3]

- **Rig:** each camera of the bundled scene rig moved to another azimuth (±15–40°), distance
  (×0.85–1.15) and height (±0.25 m) around the point the rig looks at, and aimed at it again
  with no roll (``--seed`` draws the moves); the lenses are the bundled ones.
- **Actor:** the product's case (docs/conventions.md): the model is trained on the actor
  built from a simulated scan of the body; the footage shows the actor built from the
  body's true mesh. ``--body unseen-male`` (or ``unseen-female``) is a bundled body made
  another person's (``pipeline.scan.body_variants.unseen_actor``: legs 10 % longer, a
  non-uniform scale, Z up and turned), so neither the body nor its proportions are the
  bundled ones.
- **Training:** renders in the generated rig at 1/8 scale of a dance and a pirouette (every
  third frame) and the first half of the CMU 02_01 walk (every second frame); with
  ``--unseen``, the dance, the pirouette and a backflip, and no walk at all, so that no
  training pose comes from the take that is filmed.
- **Footage:** the walk's second half (frames 170–340, every fourth), rendered in colour at
  1/4 scale over one photograph per camera (skimage: page, text, and mirrored crops of
  chelsea and coffee), with sensor noise (σ = 4) and JPEG (quality 80) on frames and plates.
- **Captures:** from the footage with its clean plates, unrefined and refined
  (``--refine``, 3 passes); and from the true silhouettes, to tell the segmentation's share
  of the error from the rest. Each is judged against the true poses (mean bone-axis angle
  and MPJPE, docs/METHOD.md).

Everything is cached under ``out/bench/acceptance_<body>_<seed>[_unseen]/``; results go to
the JSON file of the same name beside it.
"""

from __future__ import annotations

import argparse
import json

import cv2
import numpy as np
from experiment_common import (
    ASSETS,
    CALIB,
    OUT,
    TEMPLATE,
    Timings,
    _cli,
    finish,
    log,
    machine_line,
    masks_folder,
    mesh_actor,
    render_takes,
    scanned_actor,
)
from segmentation_scenes import degrade, fit_photo, photo

from pipeline.cameras.calibration import load_calibration, save_calibration
from pipeline.motion.acclaim import load_motion
from pipeline.motion.metrics import evaluate_motions
from pipeline.render.dataset import open_dataset
from pipeline.scan.body_variants import unseen_actor
from pipeline.scan.pointcloud import write_obj

PHOTOS = [("page", False), ("text", False), ("chelsea", True), ("coffee", True)]


def _aim_point(cameras) -> np.ndarray:
    """The point nearest every camera's optical axis (least squares)."""
    a, b = np.zeros((3, 3)), np.zeros(3)
    for cam in cameras:
        d = cam.R[2] / np.linalg.norm(cam.R[2])
        p = np.eye(3) - np.outer(d, d)
        a += p
        b += p @ cam.centre
    return np.linalg.solve(a, b)


def _look_at(centre, target) -> np.ndarray:
    """World-to-camera rotation of a camera at ``centre`` looking at ``target``, no roll
    (OpenCV axes: x right, y down, z forward; world Z up)."""
    z = target - centre
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z])


def generated_rig(seed: int):
    """The bundled rig's cameras moved and aimed again (see the module's docstring)."""
    rng = np.random.default_rng(seed)
    cameras = load_calibration(CALIB)
    target = _aim_point(cameras)
    target[2] = 1.0  # chest height: the performer's middle, not the floor the rig meets at
    out = []
    for i, cam in enumerate(cameras):
        offset = cam.centre - target
        turn = np.radians(rng.uniform(15, 40) * rng.choice([-1, 1]))
        c, s = np.cos(turn), np.sin(turn)
        horizontal = np.array([c * offset[0] - s * offset[1], s * offset[0] + c * offset[1]])
        horizontal *= rng.uniform(0.85, 1.15)
        centre = np.array([*(target[:2] + horizontal), cam.centre[2] + rng.uniform(-0.25, 0.25)])
        rotation = _look_at(centre, target)
        out.append(cam.replace(name=f"gen{i + 1}", R=rotation, t=-rotation @ centre))
    return out


def _unseen_actors(base: str, root):
    """The scanned (trained) and true-mesh (filmed) actors of a bundled body deformed into
    another person's proportions."""
    mesh = root / "body.obj"
    if not mesh.is_file():
        vertices, faces, _ = unseen_actor(base, lift_deg=0.0, leg_factor=1.10, scale=(1.06, 0.97, 1.08), yaw_deg=-25.0)
        write_obj(mesh, vertices, faces)
    actors = {}
    for kind in ("scanned", "mesh"):
        actor = root / f"actor_{kind}"
        if not (actor / "weights.npz").is_file():
            source = mesh
            if kind == "scanned":
                scan, source = root / "scan.ply", root / "reconstructed.obj"
                _cli("actor", "simulate-scan", mesh, "--out", scan, "--noise-mm", 2, "--seed", 0)
                _cli("actor", "reconstruct", scan, "--out", source, "--quiet")
            _cli("actor", "build", "--mesh", source, "--asf", TEMPLATE, "--out", actor, "--no-blend")
        actors[kind] = actor
    return actors["scanned"], actors["mesh"]


def _footage(test, root, seed: int):
    """The test take's colour frames and clean plates, degraded, as folders of PNGs."""
    frames, plates = root / "footage", root / "plates"
    if (plates / f"{test.camera_names[-1]}.png").is_file():
        return frames, plates
    rng = np.random.default_rng(seed)
    backgrounds = _backgrounds(test.cameras())
    tmp_plates = root / "plates.partial"
    tmp_plates.mkdir(parents=True, exist_ok=True)
    for cam, background in zip(test.camera_names, backgrounds):
        (frames / cam).mkdir(parents=True, exist_ok=True)
        for fid, image in zip(test.frame_ids, test.rgb(cam)):
            cv2.imwrite(str(frames / cam / f"{int(fid):06d}.png"), degrade(image, rng))
        cv2.imwrite(str(tmp_plates / f"{cam}.png"), degrade(background, rng))
    tmp_plates.rename(plates)
    return frames, plates


def _backgrounds(cameras):
    out = []
    for (name, mirrored), cam in zip(PHOTOS, cameras):
        image = photo(name)
        if mirrored:
            image = image[:, ::-1]
        out.append(fit_photo(image, cam.width, cam.height))
    return out


def _iou(take, test) -> dict:
    """Mean IoU per camera between the capture's segmented masks and the true ones."""
    out = {}
    for cam in test.camera_names:
        scores = []
        for fid, truth in zip(test.frame_ids, test.masks(cam)):
            found = cv2.imread(str(take / "masks" / cam / f"{int(fid):06d}.png"), cv2.IMREAD_GRAYSCALE)
            if found is None:
                continue
            found = cv2.resize(found, truth.shape[::-1], interpolation=cv2.INTER_NEAREST) > 0
            union = (found | (truth > 0)).sum()
            scores.append((found & (truth > 0)).sum() / union if union else 1.0)
        out[cam] = float(np.mean(scores)) if scores else None
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--body", default="female", choices=("male", "female", "unseen-male", "unseen-female"))
    ap.add_argument("--seed", type=int, default=3, help="draws the rig's moves and the sensor noise")
    ap.add_argument("--frames", default="170:340:4", help="the held-out walk frames (the footage)")
    ap.add_argument("--passes", type=int, default=3)
    ap.add_argument("--unseen", action="store_true", help="no walk among the training poses")
    args = ap.parse_args()
    timings = Timings()
    name = f"acceptance_{args.body}_{args.seed}{'_unseen' if args.unseen else ''}"
    root = OUT / name
    root.mkdir(parents=True, exist_ok=True)
    rig = root / "rig.toml"
    if not rig.is_file():
        save_calibration(rig, generated_rig(args.seed))
    walk = ASSETS / "cmu" / "02_01.amc"
    dances = [ASSETS / "cmu" / t for t in ("charleston1.amc", "pirouette.amc")]
    with timings("actors"):
        if args.body.startswith("unseen-"):
            trained_actor, filmed_actor = _unseen_actors(args.body.split("-", 1)[1], root)
        else:
            trained_actor, filmed_actor = scanned_actor(args.body), mesh_actor(args.body)
    with timings("render"):
        if args.unseen:
            render_takes(trained_actor, rig, root / "train", [*dances, ASSETS / "cmu" / "backflip.amc"], "::3", 0.125)
        else:
            render_takes(trained_actor, rig, root / "train", dances, "::3", 0.125)
            render_takes(trained_actor, rig, root / "train_walk", [walk], "0:150:2", 0.125)
        photos = root / "photos"
        if not photos.is_dir():
            photos.mkdir()
            for cam, image in zip(load_calibration(rig), _backgrounds([c.scaled(0.25) for c in load_calibration(rig)])):
                cv2.imwrite(str(photos / f"{cam.name}.png"), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
        render_takes(filmed_actor, rig, root / "test", [walk], args.frames, 0.25, "--rgb", "--background", photos)
    test = open_dataset(root / "test")
    frames, plates = _footage(test, root, args.seed)
    masks = root / "true_masks"
    masks_folder(test, masks)
    model = root / "model"
    if not (model / "training.json").is_file():
        with timings("train"):
            sets = [root / "train"] if args.unseen else [root / "train", root / "train_walk"]
            _cli("train", *sets, "--out", model, "--k-lle", "12", "--k-gen", "4")
    results = {"machine": machine_line(), "rig": str(rig), "body": args.body, "frames": args.frames}
    results["unseen"] = args.unseen
    border = []
    for cam, stack in zip(test.camera_names, (test.masks(c) for c in test.camera_names)):
        edge = stack[:, 0].any(1) | stack[:, -1].any(1) | stack[:, :, 0].any(1) | stack[:, :, -1].any(1)
        border.append(f"{cam} {100 * edge.mean():.0f}%")
    results["body_on_the_border"] = border
    log("the body touches the image border in " + ", ".join(border) + " of the frames")
    for source in ("footage", "true masks"):
        for refine in (False, True):
            tag = f"{source.replace(' ', '_')}_{'refined' if refine else 'unrefined'}"
            take = root / f"take_{tag}"
            if not (take / "capture.amc").is_file():
                given = ["--frames", frames, "--background", plates] if source == "footage" else ["--masks", masks]
                extra = ["--refine", "--refine-passes", str(args.passes)] if refine else []
                with timings(f"capture {tag}"):
                    _cli("capture", model, "--cameras", rig, *given, "--out", take, "--fps", 30, *extra, "--overwrite")
            skeleton, truth = load_motion(test.path / "poses.amc", test.path / "actor.asf")
            _, estimate = load_motion(take / "capture.amc", test.path / "actor.asf")
            err = evaluate_motions(skeleton, truth, estimate)
            results[tag] = {"bone_axis_deg": err["bone_axis_deg"], "mpjpe_mm": err.get("mpjpe_mm")}
            if source == "footage" and not refine:
                results["segmentation_iou"] = _iou(take, test)
                log("segmentation IoU per camera: " + json.dumps(results["segmentation_iou"]))
            log(f"{tag}: {err['bone_axis_deg']:.2f}° / {err.get('mpjpe_mm')} mm")
    print(json.dumps(results, indent=1))
    finish(timings, results, name)


if __name__ == "__main__":
    main()
