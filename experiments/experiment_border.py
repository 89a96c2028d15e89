"""A camera that cuts the body off: the refined capture with one camera seeing only part of
the body, against the same capture with that camera widened so it sees everything.

    .venv/bin/python experiments/experiment_border.py [--scale 0.125] [--frames 170:340:4] [--keep 0.55]

Two rigs differ in one camera only. In the *cut* rig, camera 0 sees the window of its image
above a row chosen so that the body crosses the bottom edge in at least 90 % of the test
frames (``--keep``: the fraction of the body's median height kept). The *wide* rig is the
calibration as it is. For each rig a model is trained on renders in that rig (a dance and a
pirouette, every third frame, and the first half of a walk), and the second half of the
walk, rendered in the same rig, is captured from its true masks, unrefined and with
``--refine``. The answer: joint-angle and position error of each, and their difference
(the target is within 1°). Results go to out/bench/border.json.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
from experiment_common import (
    ASSETS,
    CALIB,
    OUT,
    Timings,
    _cli,
    finish,
    log,
    machine_line,
    masks_folder,
    mesh_actor,
    render_takes,
)

from pipeline.cameras.calibration import load_calibration, save_calibration
from pipeline.motion.acclaim import load_motion
from pipeline.motion.metrics import evaluate_motions
from pipeline.render.dataset import open_dataset


def _errors(truth_asf, truth_amc, estimate):
    skel, truth = load_motion(truth_amc, truth_asf)
    _, est = load_motion(estimate, truth_asf)
    return evaluate_motions(skel, truth, est)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scale", type=float, default=0.125)
    ap.add_argument("--frames", default="170:340:4", help="held-out walk frames (the test take)")
    ap.add_argument("--train-walk", default="0:150:2", help="walk frames among the training views")
    ap.add_argument("--keep", type=float, default=0.55)
    ap.add_argument("--passes", type=int, default=2)
    args = ap.parse_args()
    timings = Timings()
    root = OUT / f"border_{args.scale:g}"
    root.mkdir(parents=True, exist_ok=True)
    actor = mesh_actor("female")
    walk = ASSETS / "cmu" / "02_01.amc"
    dances = [ASSETS / "cmu" / t for t in ("charleston1.amc", "pirouette.amc")]

    with timings("render wide"):
        render_takes(actor, CALIB, root / "wide_test", [walk], args.frames, args.scale)
    wide_test = open_dataset(root / "wide_test")
    # the cut row, in the calibrated image: keep the top `keep` of the body's median extent
    cam0 = wide_test.camera_names[0]
    tops, bottoms = [], []
    for mask in wide_test.masks(cam0):
        rows = np.nonzero(mask.any(axis=1))[0]
        tops.append(rows[0])
        bottoms.append(rows[-1])
    full = load_calibration(CALIB)
    factor = full[0].height / wide_test.image_sizes[0][1]
    cut_row = int(round((np.median(tops) + args.keep * (np.median(bottoms) - np.median(tops))) * factor))
    # a whole number of rendered rows, so the cut camera's masks are an exact scale of its
    # calibrated size: the capture refuses masks it would have to stretch to place
    step = int(round(1.0 / args.scale))
    cut_row -= cut_row % step
    cut_fraction = float(np.mean(np.array(bottoms) * factor >= cut_row))
    log(f"camera {cam0}: rows from {cut_row} cut off; the body crosses it in {100 * cut_fraction:.0f}% of frames")
    cut_calib = root / "cut_rig.toml"
    save_calibration(cut_calib, [full[0].cropped((0, 0, full[0].width, cut_row)), *full[1:]])

    results = {"machine": machine_line(), "scale": args.scale, "cut_row": cut_row, "cut_fraction": cut_fraction}
    for rig, calib in (("wide", CALIB), ("cut", cut_calib)):
        with timings(f"render {rig}"):
            render_takes(actor, calib, root / f"{rig}_train", dances, "::3", args.scale)
            render_takes(actor, calib, root / f"{rig}_train_walk", [walk], args.train_walk, args.scale)
            render_takes(actor, calib, root / f"{rig}_test", [walk], args.frames, args.scale)
        model = root / f"{rig}_model"
        if not (model / "training.json").is_file():
            with timings(f"train {rig}"):
                sets = [root / f"{rig}_train", root / f"{rig}_train_walk"]
                _cli("train", *sets, "--out", model, "--k-lle", "12", "--k-gen", "4")
        test = open_dataset(root / f"{rig}_test")
        masks = root / f"{rig}_masks"
        masks_folder(test, masks)
        for refine in (False, True):
            tag = f"{rig}_{'refined' if refine else 'unrefined'}"
            take = root / f"take_{tag}"
            if not (take / "capture.amc").is_file():
                extra = ["--refine", "--refine-passes", str(args.passes)] if refine else []
                with timings(f"capture {tag}"):
                    _cli("capture", model, "--cameras", calib, "--masks", masks, "--out", take, "--fps", 30, *extra)
            err = _errors(test.path / "actor.asf", test.path / "poses.amc", take / "capture.amc")
            results[tag] = {"bone_axis_deg": err["bone_axis_deg"], "mpjpe_mm": err.get("mpjpe_mm")}
            log(f"{tag}: {err['bone_axis_deg']:.2f}° / {err.get('mpjpe_mm')} mm")
    for kind in ("unrefined", "refined"):
        cut, wide = results[f"cut_{kind}"], results[f"wide_{kind}"]
        results[f"difference_{kind}_deg"] = cut["bone_axis_deg"] - wide["bone_axis_deg"]
    print(json.dumps(results, indent=1))
    finish(timings, results, "border")


if __name__ == "__main__":
    main()
