"""``make demo``: the capture story on the bundled assets, step by step.

Each step declares the files it produces; a step whose outputs exist and whose recorded
settings match is skipped, so re-running after an interruption (or a change further down)
reuses the finished work. Progress is printed at every step.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from .cameras import load_calibration
from .capture import CALIBRATION_FILE, predict_dataset
from .cli import main
from .core import VERB_DEMO, check_resumable_dir, run_blender_job, write_text_atomic
from .learn import open_model, oracle_poses, partwise_nearest
from .motion import (
    body_parts,
    evaluate_motions,
    local_rotations,
    motion_from_local_rotations,
    read_amc,
    read_asf,
    retarget,
    write_amc,
    write_asf,
    write_bvh,
)
from .render import open_dataset
from .report import (
    dump_json,
    error_table,
    manifold_figure,
    overlay_frames,
    per_bone_figure,
    trajectory_figure,
    write_html,
)

REPO = Path(__file__).resolve().parents[1]
ASSETS = REPO / "assets"


@dataclass
class Step:
    name: str
    outputs: list[Path]
    run: Callable[[], None]
    settings: dict = field(default_factory=dict)


class StepRunner:
    """Runs steps in order, skipping those already done with the same settings."""

    def __init__(self, out: Path):
        self.out = check_resumable_dir(out, VERB_DEMO)
        self.state_path = self.out / ".steps.json"
        try:
            self.state = json.loads(self.state_path.read_text())
        except (FileNotFoundError, json.JSONDecodeError):
            self.state = {}

    def _digest(self, step: Step, upstream: str) -> str:
        # A step's identity includes everything before it, so re-running a step re-runs
        # every step after it (a new capture needs a new report).
        text = json.dumps(step.settings, sort_keys=True, default=str) + upstream
        return hashlib.sha256(text.encode()).hexdigest()

    def run(self, steps: list[Step]) -> None:
        total = len(steps)
        upstream = ""
        ran = False
        for number, step in enumerate(steps, start=1):
            digest = upstream = self._digest(step, upstream)
            # a step that ran (e.g. its output was deleted) feeds new results to the later ones
            done = not ran and self.state.get(step.name) == digest and all(p.exists() for p in step.outputs)
            prefix = f"[{number}/{total}] {step.name}"
            if done:
                print(f"{prefix}: already done, reusing {', '.join(p.name for p in step.outputs)}", flush=True)
                continue
            print(f"{prefix} ...", flush=True)
            start = time.monotonic()
            ran = True
            step.run()
            missing = [str(p) for p in step.outputs if not p.exists()]
            if missing:
                raise RuntimeError(f"step {step.name} did not produce {', '.join(missing)}")
            self.state[step.name] = digest
            write_text_atomic(self.state_path, json.dumps(self.state, indent=2) + "\n")
            print(f"{prefix}: done in {time.monotonic() - start:.1f} s", flush=True)


def cli(*args) -> None:
    """``python -m pipeline ARGS`` in this process; a failure stops the demo naming the step."""
    code = main([str(a) for a in args])
    if code:
        raise RuntimeError(f"step failed: python -m pipeline {' '.join(map(str, args))}")


def motion_steps(out: Path) -> list[Step]:
    """A bundled CMU take as a Blender scene, a BVH file and a round-tripped AMC."""
    asf, amc = ASSETS / "cmu" / "02.asf", ASSETS / "cmu" / "02_01.amc"
    motion_dir = out / "motion"

    def bvh():
        skel = read_asf(asf)
        write_bvh(skel, read_amc(amc, skel), motion_dir / "02_01.bvh")

    def round_trip():
        skel = read_asf(asf)
        write_asf(skel, motion_dir / "02.asf")
        write_amc(read_amc(amc, skel), skel, motion_dir / "02_01.amc")

    def scene():
        run_blender_job(
            "scene_jobs:import_motion_to_blend",
            amc=str(amc),
            asf=str(asf),
            blend=str(motion_dir / "walk.blend"),
            fps=120,
        )

    return [
        Step("BVH of the walk (02_01)", [motion_dir / "02_01.bvh"], bvh, {"asf": str(asf), "amc": str(amc)}),
        Step("AMC round trip", [motion_dir / "02.asf", motion_dir / "02_01.amc"], round_trip, {"v": 1}),
        Step("walk imported into a Blender scene", [motion_dir / "walk.blend"], scene, {"v": 1}),
    ]


def background_plates(cameras, folder: Path, seed: int = 0) -> Path:
    """A textured studio background per camera (the clean plates of the demo's footage)."""

    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    for cam in cameras:
        h, w = cam.height, cam.width
        y = np.linspace(0, 1, h)[:, None, None]
        base = (np.array([150, 160, 170]) * (1 - 0.35 * y) + rng.normal(0, 4, (h, w, 3))).clip(0, 255)
        image = base.astype(np.uint8)
        for _ in range(12):
            x0, y0 = int(rng.integers(0, w)), int(rng.integers(0, h))
            colour = tuple(int(v) for v in rng.integers(60, 220, 3))
            cv2.rectangle(
                image, (x0, y0), (x0 + int(rng.integers(20, w // 3)), y0 + int(rng.integers(20, h // 4))), colour, -1
            )
        image = cv2.GaussianBlur(image, (0, 0), 1.5)
        cv2.imwrite(str(folder / f"{cam.name}.png"), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    return folder


def export_frames(dataset_path: Path, folder: Path) -> Path:
    """The colour frames of a dataset as footage folders ``folder/<camera>/<frame>.png``."""
    data = open_dataset(dataset_path)
    for cam in data.camera_names:
        (folder / cam).mkdir(parents=True, exist_ok=True)
        for fid, image in zip(data.frame_ids, data.rgb(cam)):
            cv2.imwrite(str(folder / cam / f"{int(fid):06d}.png"), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    return folder


DEMO = {
    "scanned_body": "male",  # scanned, reconstructed and rigged: the training actor
    "other_body": "female",  # performs the test take
    "template": "02.asf",
    "training_takes": ["charleston1.amc", "pirouette.amc", "backflip.amc"],
    "training_frames": "::2",
    "synthetic": 0,  # poses sampled uniformly within the ASF limits (unnatural: they dilute)
    "mix": 1500,  # mix-and-match poses: body parts of different training frames, random yaw
    "method": "aligned",
    # the whole-body setting, chosen on one left-out take and never on the walk
    # (docs/experiments/whole-body.md)
    "method_params": {"n-components": 96, "mu": 10000, "k-lle": 40, "k-gen": 40, "weights": "uniform"},
    "baselines": ["pca-knn", "ridge"],  # also trained, scored on the clean test silhouettes
    "test_take": "02_01.amc",
    "test_frames": "1::2",
    "train_scale": 0.125,
    "footage_scale": 0.25,
    "fps": 60.0,
    "refine": True,  # analysis-by-synthesis refinement of every captured frame
    "refine_passes": 3,  # tracking passes (forwards, backwards, forwards); the first also searches the limbs
}


def capture_steps(out: Path, cfg: dict = DEMO) -> list[Step]:
    calib = ASSETS / "calib" / "pose2sim_Calib_scene.toml"
    template = ASSETS / "cmu" / cfg["template"]
    scan = out / "actor" / "scan.ply"
    recon = out / "actor" / "reconstructed.obj"
    actor_dir = out / "actor" / "scanned_actor"
    other_dir = out / "actor" / "other_actor"
    train = out / "datasets" / "train"
    test = out / "datasets" / "test_take"
    model = out / "model"
    plates = out / "footage" / "plates"
    frames = out / "footage" / "frames"
    take = out / "take"

    def do_scan():
        cli(
            "actor",
            "simulate-scan",
            ASSETS / "actors" / f"{cfg['scanned_body']}.obj",
            "--out",
            scan,
            "--views",
            "front,back",
            "--noise-mm",
            "2",
            "--seed",
            "0",
            "--overwrite",
        )

    def do_reconstruct():
        cli("actor", "reconstruct", scan, "--out", recon, "--overwrite")

    def do_build():
        cli("actor", "build", "--mesh", recon, "--asf", template, "--out", actor_dir, "--overwrite")

    def do_other():
        cli(
            "actor",
            "build",
            "--mesh",
            ASSETS / "actors" / f"{cfg['other_body']}.obj",
            "--asf",
            template,
            "--out",
            other_dir,
            "--overwrite",
        )

    def do_train_set():
        cli(
            "render",
            "--actor",
            actor_dir,
            "--cameras",
            calib,
            "--out",
            train,
            "--overwrite",
            "--motion",
            *[ASSETS / "cmu" / t for t in cfg["training_takes"]],
            "--frames",
            cfg["training_frames"],
            *(["--synthetic", cfg["synthetic"]] if cfg["synthetic"] else []),
            *(["--mix", cfg["mix"]] if cfg.get("mix") else []),
            "--scale",
            cfg["train_scale"],
            "--workers",
            2,
        )

    def do_model():
        params = [a for k, v in cfg.get("method_params", {}).items() for a in (f"--{k}", v)]
        cli("train", train, "--out", model, "--overwrite", "--method", cfg.get("method", "aligned"), *params)

    def do_baselines():
        for method in cfg.get("baselines", ()):
            cli("train", train, "--out", out / f"model_{method}", "--overwrite", "--method", method)

    def do_test_set():
        background_plates(load_calibration(calib), plates)
        cli(
            "render",
            "--actor",
            other_dir,
            "--cameras",
            calib,
            "--out",
            test,
            "--overwrite",
            "--motion",
            ASSETS / "cmu" / cfg["test_take"],
            "--frames",
            cfg["test_frames"],
            "--scale",
            cfg["footage_scale"],
            "--rgb",
            "--background",
            plates,
            "--workers",
            2,
        )
        export_frames(test, frames)

    def do_capture():
        cli(
            "capture",
            model,
            "--cameras",
            calib,
            "--frames",
            frames,
            "--background",
            plates,
            "--out",
            take,
            "--overwrite",
            "--blend",
            out / "scene.blend",
            "--fps",
            cfg["fps"],
            *(["--refine", "--refine-passes", cfg.get("refine_passes", 3)] if cfg.get("refine") else []),
        )

    def do_report():
        write_report(out, cfg)

    return [
        Step(f"simulate a laser scan of the {cfg['scanned_body']} body", [scan], do_scan, {"cfg": cfg["scanned_body"]}),
        Step("reconstruct the scan (RBF surface)", [recon], do_reconstruct, {"v": 1}),
        Step("build the scanned actor (skeleton fit + skin)", [actor_dir / "actor.asf"], do_build, {"v": 1}),
        Step(
            f"build the {cfg['other_body']} actor who performs the test take",
            [other_dir / "actor.asf"],
            do_other,
            {"cfg": cfg["other_body"]},
        ),
        Step(
            "render the training silhouettes",
            [train / "manifest.json"],
            do_train_set,
            {k: cfg.get(k) for k in ("training_takes", "training_frames", "synthetic", "mix", "train_scale")},
        ),
        Step(
            f"train the {cfg.get('method', 'aligned')} model",
            [model / "training.json"],
            do_model,
            {
                "v": 1,
                "method": cfg.get("method", "aligned"),
                "mix": cfg.get("mix"),
                "synthetic": cfg["synthetic"],
                "params": cfg.get("method_params", {}),
            },
        ),
        Step(
            "train the baselines",
            [out / f"model_{m}" / "training.json" for m in cfg.get("baselines", ())],
            do_baselines,
            {"baselines": list(cfg.get("baselines", ())), "mix": cfg.get("mix")},
        ),
        Step(
            "render the test take as colour footage",
            [frames],
            do_test_set,
            {k: cfg[k] for k in ("test_take", "test_frames", "footage_scale")},
        ),
        Step(
            "capture the take from the footage",
            [take / "capture.amc", out / "scene.blend"],
            do_capture,
            {"fps": cfg["fps"], "refine": bool(cfg.get("refine")), "passes": cfg.get("refine_passes", 3), "v": 2},
        ),
        Step("write the report", [out / "report.html"], do_report, {"v": 2}),
    ]


def write_report(out: Path, cfg: dict = DEMO) -> None:

    test = open_dataset(out / "datasets" / "test_take")
    truth_skel, truth = test.skeleton, test.poses
    take = out / "take"
    est_skel = read_asf(take / "actor.asf")
    rows = []
    evaluations = {}
    for label, path in (("captured (smoothed)", take / "capture.amc"), ("captured (raw)", take / "capture_raw.amc")):
        motion = read_amc(path, est_skel)
        ev = evaluate_motions(truth_skel, truth, motion, estimate_skeleton=est_skel)
        evaluations[label] = ev
        rows.append(
            {
                "estimate": label,
                "bone_axis_deg": ev["bone_axis_deg"],
                "mpjpe_mm": ev["mpjpe_mm"],
                "p90_deg": ev["p90_bone_axis_deg"],
                "frames": ev["frames"],
            }
        )
    for label, model_dir in [(f"{cfg.get('method', 'aligned')} on the rendered silhouettes", out / "model")] + [
        (f"{m} on the rendered silhouettes", out / f"model_{m}") for m in cfg.get("baselines", ())
    ]:
        motion, _ = predict_dataset(open_model(model_dir), out / "datasets" / "test_take")
        ev = evaluate_motions(truth_skel, truth, motion, estimate_skeleton=est_skel)
        rows.append(
            {
                "estimate": label,
                "bone_axis_deg": ev["bone_axis_deg"],
                "mpjpe_mm": ev["mpjpe_mm"],
                "p90_deg": ev["p90_bone_axis_deg"],
                "frames": ev["frames"],
            }
        )
    model = open_model(out / "model")
    train = open_dataset(out / "datasets" / "train")
    names, test_rot = local_rotations(est_skel, retarget(truth_skel, truth, est_skel))
    _, train_rot = local_rotations(train.skeleton, train.poses)
    nearest, _ = oracle_poses(
        test_rot, train_rot, parents=model.estimator.parents, bone_weights=model.estimator.bone_weights
    )
    oracle = motion_from_local_rotations(est_skel, names, nearest, np.zeros((len(nearest), 3)), truth.frame_ids)
    ev = evaluate_motions(truth_skel, truth, oracle, estimate_skeleton=est_skel)
    rows.append(
        {
            "estimate": "oracle: nearest training pose",
            "bone_axis_deg": ev["bone_axis_deg"],
            "mpjpe_mm": ev["mpjpe_mm"],
            "p90_deg": ev["p90_bone_axis_deg"],
            "frames": ev["frames"],
        }
    )
    parents = np.asarray(model.estimator.parents)
    assembled, _ = partwise_nearest(
        test_rot, train_rot, names, parents, body_parts(est_skel), model.estimator.bone_weights
    )
    partwise = motion_from_local_rotations(est_skel, names, assembled, np.zeros((len(assembled), 3)), truth.frame_ids)
    ev = evaluate_motions(truth_skel, truth, partwise, estimate_skeleton=est_skel)
    rows.append(
        {
            "estimate": "oracle: each body part its nearest",
            "bone_axis_deg": ev["bone_axis_deg"],
            "mpjpe_mm": ev["mpjpe_mm"],
            "p90_deg": ev["p90_bone_axis_deg"],
            "frames": ev["frames"],
        }
    )
    figures = out / "figures"
    figures.mkdir(exist_ok=True)
    main = evaluations["captured (smoothed)"]
    per_bone_figure(main, figures / "per_bone.png", "Captured take")
    estimate = read_amc(take / "capture.amc", est_skel)
    trajectory_figure(truth_skel, truth, est_skel, estimate, figures / "trajectories.png")
    manifold = manifold_figure(model.estimator, figures / "manifold.png")
    cams = test.cameras()
    rgb = [test.rgb(c) for c in test.camera_names]
    pick = np.linspace(0, test.n_frames - 1, 4).astype(int)
    overlay_frames(
        rgb,
        cams,
        est_skel,
        estimate,
        np.zeros((estimate.n_frames, 3)),
        pick,
        figures / "overlay.png",
        truth=(truth_skel, truth, test.placements),
    )
    quality = json.loads((take / "quality.json").read_text())
    images = ["figures/per_bone.png", "figures/trajectories.png"] + (["figures/manifold.png"] if manifold else [])
    write_html(
        out / "report.html",
        "Silhouette Mocap demo",
        [
            (
                "Setup",
                f"Training actor: a simulated front+back laser scan of the bundled {cfg['scanned_body']} body, "
                "reconstructed with RBFs, skeleton fitted and skinned. "
                f"Training poses: {', '.join(cfg['training_takes'])} "
                f"(frames {cfg['training_frames']}), {cfg.get('mix', 0)} mix-and-match poses (each body part from "
                f"another random training frame, random heading) and {cfg['synthetic']} poses sampled within the ASF "
                f"limits, model {cfg.get('method', 'aligned')}, "
                f"rendered in the 4 calibrated cameras at {cfg['train_scale']} of their resolution. Test: "
                f"{cfg['test_take']} (left out of training) performed by the {cfg['other_body']} body, "
                "rendered as colour "
                "footage over a background and captured from it with background subtraction.",
                [],
            ),
            (
                "Errors",
                "Bone-axis error is the report's eq. 33 over the major bones of docs/conventions.md; "
                "MPJPE is root-relative.",
                images[:2],
            ),
            ("Manifold", "The common embedding of training silhouettes and poses (first coordinates).", images[2:]),
            (
                "Frames",
                "Footage with the estimated skeleton (red) and the truth (green) drawn over it.",
                ["figures/overlay.png"],
            ),
            ("Capture quality", json.dumps(quality["summary"]), []),
        ],
        {"Error table": rows},
    )
    dump_json(out / "errors.json", {"rows": rows, "per_bone": main["per_bone"]})
    for name in ("capture.amc", "capture.bvh"):
        shutil.copy2(take / name, out / name)
    print(error_table(rows), flush=True)


# The real part: the Pose2Sim participant balancing on one leg, four real cameras, no plate.
REAL = {
    "calibration": "calib/pose2sim_Calib.qca.txt",  # Qualisys' own calibration of the rig
    "take": "real/pose2sim_demo/balancing",
    # the same cameras in the same room, another trial: where the take's videos do not
    # have the calibrated size, registering against these places them
    "reference": "real/pose2sim_demo/static",
    "cameras": ["cam01", "cam02", "cam03", "cam04"],
    # the T-pose trial: captured with the scanned actor's model, it reshapes that actor to
    # the participant (actor fit), whose model then captures the take
    "static": "real/pose2sim_demo/static",
    "static_passes": 1,
    "segmentation": ["--segmentation", "person"],
    "refine_passes": 3,
}


def real_steps(out: Path, cfg: dict = DEMO, real: dict = REAL) -> list[Step]:
    """The real take captured with a model of the demo's scanned actor fitted to the
    participant's T-pose trial (``actor fit``) and trained in the real rig, and judged
    without ground truth: the posed actor's silhouette against the segmented one in every
    camera, and four captures from three cameras judged in the fourth."""
    calib = ASSETS / real["calibration"]
    scanned = out / "actor" / "scanned_actor"
    root = out / "real"
    fitted = root / "actor"
    # the rig's calibration as the actor fit corrected it on the T-pose trial: every step
    # after the fit renders, trains and captures in it
    fitted_calib = fitted / CALIBRATION_FILE
    cams = real["cameras"]
    videos = [f"{c}={ASSETS / real['take'] / c}.mp4" for c in cams]
    references = [f"{c}={ASSETS / real['reference'] / c}.mp4" for c in cams]
    static_videos = [f"{c}={ASSETS / real['static'] / c}.mp4" for c in cams]

    def render_train_set(actor_dir, train, cameras=calib):
        cli(
            "render", "--actor", actor_dir, "--cameras", cameras, "--out", train, "--overwrite",
            "--motion", *[ASSETS / "cmu" / t for t in cfg["training_takes"]],
            "--frames", cfg["training_frames"], *(["--mix", cfg["mix"]] if cfg.get("mix") else []),
            "--scale", cfg["train_scale"], "--workers", 2,
        )  # fmt: skip

    def train_model(train, target, subset=None):
        params = [a for k, v in cfg.get("method_params", {}).items() for a in (f"--{k}", v)]
        cli("train", train, "--out", target, "--overwrite", *params, *(["--cameras", *subset] if subset else []))

    def capture(model, take, passes, blend=None, footage=videos, reference=references, cameras=fitted_calib):
        cli(
            "capture", model, "--cameras", cameras, "--videos", *footage, "--reference", *reference,
            *real["segmentation"], "--out", take, "--overwrite", "--refine", "--refine-passes", passes,
            *(["--blend", blend] if blend else []),
        )  # fmt: skip

    def do_scanned_model():
        render_train_set(scanned, root / "datasets" / "scanned")
        train_model(root / "datasets" / "scanned", root / "scanned_model")

    def do_fit():
        # the static take's cameras of another size are placed against the balancing take's
        capture(
            root / "scanned_model",
            root / "static_take",
            real["static_passes"],
            footage=static_videos,
            reference=videos,
            cameras=calib,
        )
        cli(
            "actor", "fit", scanned, "--take", root / "static_take", "--cameras", calib, "--out", fitted,
            "--overwrite", "--refine-cameras",
        )  # fmt: skip

    def do_train_set():
        render_train_set(fitted, root / "datasets" / "train", fitted_calib)

    def do_models():
        train_model(root / "datasets" / "train", root / "model")
        for cam in cams:
            train_model(root / "datasets" / "train", root / f"model_without_{cam}", [c for c in cams if c != cam])

    def do_capture():
        capture(root / "model", root / "take", real["refine_passes"], blend=root / "scene.blend")

    def do_held_out():
        # refined as the take was, from its masks: each camera's were segmented from its own
        # footage alone (the person segmenter, no carve), so the camera left out still
        # judges from outside, and the segmenter runs once rather than five times
        for cam in cams:
            cli(
                "capture", root / f"model_without_{cam}", "--cameras", fitted_calib, "--masks", root / "take" / "masks",
                "--out", root / f"take_without_{cam}", "--overwrite", "--refine",
                "--refine-passes", real["refine_passes"],
            )  # fmt: skip

    def do_report():
        write_real_report(root, real)

    settings = {k: real[k] for k in ("calibration", "take", "segmentation")}
    training = {k: cfg.get(k) for k in ("training_takes", "training_frames", "mix", "train_scale")}
    return [
        Step(
            "train a model of the scanned actor in the real rig",
            [root / "scanned_model" / "training.json"],
            do_scanned_model,
            training | settings | {"params": cfg.get("method_params", {})},
        ),
        Step(
            "fit the actor to the participant's T-pose trial",
            [fitted / "fit_report.json", fitted_calib],
            do_fit,
            {"static": real["static"], "passes": real["static_passes"], "cameras": "refined"},
        ),
        Step(
            "render the fitted actor's training silhouettes in the real rig",
            [root / "datasets" / "train" / "manifest.json"],
            do_train_set,
            training | settings,
        ),
        Step(
            "train the real rig's model, and one without each camera",
            [root / "model" / "training.json", *[root / f"model_without_{c}" / "training.json" for c in cams]],
            do_models,
            {"params": cfg.get("method_params", {}), "cameras": cams},
        ),
        Step(
            "capture the real take (balancing, four cameras, no plate)",
            [root / "take" / "capture.amc", root / "scene.blend"],
            do_capture,
            {"passes": real["refine_passes"]},
        ),
        Step(
            "capture it from three cameras, each judged in the fourth",
            [root / f"take_without_{c}" / "quality.json" for c in cams],
            do_held_out,
            {"passes": real["refine_passes"], "from": "the take's masks"},
        ),
        Step("write the real take's report", [root / "report.html"], do_report, {"v": 1}),
    ]


def write_real_report(root: Path, real: dict = REAL) -> dict:
    """``root/report.html`` and ``root/iou.json``: how well the real take's capture explains
    every camera's silhouette, and each camera's IoU when the capture did not use it."""
    quality = json.loads((root / "take" / "quality.json").read_text())
    iou = quality["summary"]["iou"]
    rows = [{"camera": c, "IoU, all four cameras used": iou[c]} for c in real["cameras"]]
    held = {}
    for row in rows:
        cam = row["camera"]
        other = json.loads((root / f"take_without_{cam}" / "quality.json").read_text())["summary"]["iou"]
        held[cam] = other[cam]
        row["IoU, captured without it"] = other[cam]
    mean_held = float(np.mean(list(held.values())))
    rows.append(
        {
            "camera": "overall / mean",
            "IoU, all four cameras used": iou["overall"],
            "IoU, captured without it": mean_held,
        }
    )
    figures = root / "figures"
    figures.mkdir(exist_ok=True)
    shown = []
    for path in sorted((root / "take" / "overlays").glob("*.jpg")):
        shutil.copy2(path, figures / f"take_{path.name}")
        shown.append(f"figures/take_{path.name}")
    held_shown = []
    for cam in real["cameras"]:
        overlays = sorted((root / f"take_without_{cam}" / "overlays").glob("*.jpg"))
        if overlays:
            pick = overlays[len(overlays) // 2]
            shutil.copy2(pick, figures / f"without_{cam}_{pick.name}")
            held_shown.append(f"figures/without_{cam}_{pick.name}")
    footage = quality.get("footage", {}).get("cameras", {})
    fit_report = root / "actor" / "fit_report.json"
    fit = json.loads(fit_report.read_text()).get("proportions", {}) if fit_report.is_file() else {}
    decisions = "; ".join(f"{c}: {footage[c].get('decision')}" for c in real["cameras"] if c in footage)
    write_html(
        root / "report.html",
        "Silhouette Mocap demo: a real take",
        [
            (
                "Setup",
                "The Pose2Sim demo participant balancing on one leg, filmed by four real cameras calibrated by "
                "Qualisys (calib/pose2sim_Calib.qca.txt), in a cluttered lab with a bystander and no clean plate. "
                "The participant has no scan: the demo's scanned actor (another body) is fitted to their T-pose "
                "trial (actor fit: part lengths and thicknesses, and each camera's pose corrected a little with "
                "them: actor/calibration.toml, in which everything after the fit is rendered, trained and "
                "captured) and trained in this rig. "
                f"Footage sizes: {decisions}. There is no ground truth: each camera is judged by the IoU "
                "of the posed actor's silhouette with the segmented one, and the held-out column by captures from "
                "the other three cameras.",
                [],
            ),
            (
                "The actor fitted to the participant",
                f"Factors against the scanned actor: {json.dumps(fit.get('length'))} (lengths), "
                f"{json.dumps(fit.get('thickness'))} (thicknesses). IoU of the T-pose trial, its poses refined on "
                f"the actor: {fit.get('iou_before')} before, {fit.get('iou')} after. Camera corrections: "
                + "; ".join(
                    f"{c}: {v['turn_deg']} deg, {v['move_mm']} mm" for c, v in fit.get("camera_corrections", {}).items()
                )
                + ".",
                [],
            ),
            ("The capture over the footage", "Outline (yellow) and skeleton (red) of the posed actor.", shown),
            (
                "Captured without one camera",
                "Each strip: the capture from three cameras, drawn in all four over the take's masks.",
                held_shown,
            ),
            ("Capture quality", json.dumps(quality["summary"]), []),
        ],
        {"IoU per camera": rows},
    )
    result = {"iou": iou, "held_out_iou": held, "mean_held_out_iou": mean_held, "actor_fit": fit}
    dump_json(root / "iou.json", result)
    print(error_table(rows), flush=True)
    return result


def run_demo(out) -> int:
    out = Path(out)
    runner = StepRunner(out)
    runner.run(motion_steps(out) + capture_steps(out) + real_steps(out))
    print(
        f"demo outputs in {out}: capture.amc, capture.bvh, scene.blend, report.html; "
        f"the real take in {out / 'real'}: take/, scene.blend, report.html",
        flush=True,
    )
    return 0
