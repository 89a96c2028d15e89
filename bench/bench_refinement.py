"""Silhouette refinement (pipeline/capture/refine_frame.py) on the demo's test take.

    .venv/bin/python -m pipeline demo --out /tmp/demo          # once, ~3 min
    .venv/bin/python bench/bench_refinement.py --demo /tmp/demo --frames 20

For each model (aligned, pca-knn, …) the initial poses come from predict_dataset; each of
the first --frames frames (evenly spread) is refined against the test take's masks, with
the estimate alone and with its --hypotheses nearest training poses as extra starts.
Prints mean bone-axis error / MPJPE before and after, and seconds per frame.

Frames are refined one by one here (no tracking: they are far apart), so this measures the
single-frame refiner; ``predict/capture --refine`` track through consecutive frames in
passes (docs/experiments/refinement.md has those figures). The refiner is fitted without
training poses, so there is no limb search and no held channel.

Measured 2026-12-15 (version 0.1.0; demo made from a fresh clone the same day;
2 cores, the first row pair with a CI run beside it; demo test take = female mesh, 20 of
172 frames; refiner defaults: 1,500 surface points, 200 contour pixels/view, σ 30°,
saturation 10, 15 iterations, root, hips and shoulders as rotation vectors):

| model   | hypotheses | before ° | after ° | MPJPE before → after mm | s/frame |
|---------|------------|----------|---------|-------------------------|---------|
| aligned | 0          | 22.7     | 19.0    | 153 → 80                | 0.54    |
| pca-knn | 0          | 20.4     | 15.4    | 132 → 90                | 0.60    |
| aligned | 3          | 22.7     | 16.7    | 153 → 74                | 2.10    |
| pca-knn | 3          | 20.4     | 15.9    | 132 → 70                | 2.09    |

Earlier figures for the 0.1.0 development refiner (finite-difference Jacobian, hard ASF
limits) are in CHANGELOG.md and docs/experiments/refinement.md.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from pipeline.actor.build import load_actor
from pipeline.capture.apply_model import predict_dataset, training_pose_starts
from pipeline.capture.refine_frame import SilhouetteRefiner
from pipeline.learn.training import open_model
from pipeline.motion.metrics import evaluate_motions
from pipeline.render.dataset import open_dataset


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--demo", default="/tmp/you/demo", help="output directory of `pipeline demo`")
    ap.add_argument("--frames", type=int, default=20, help="frames refined per model")
    ap.add_argument("--models", default="model,model_pca-knn")
    ap.add_argument("--hypotheses", type=int, default=0, help="nearest training poses also tried as starting points")
    ap.add_argument("--max-nfev", type=int, default=15)
    ap.add_argument("--saturation", type=float, default=None, help="refiner saturation (default: its own)")
    args = ap.parse_args(argv)
    demo = Path(args.demo)
    dataset = open_dataset(demo / "datasets" / "test_take")
    cam_by_name = {c.name: c for c in dataset.cameras()}
    rows = np.unique(np.linspace(0, dataset.n_frames - 1, args.frames).round().astype(int))
    truth = dataset.poses.select(rows)
    print(
        f"test take: {dataset.n_frames} frames, refining {len(rows)}; "
        f"hypotheses={args.hypotheses} max_nfev={args.max_nfev} "
        f"saturation={args.saturation}"
    )
    print("| model | before ° | after ° | before MPJPE mm | after MPJPE mm | s/frame | cost drop |")
    print("|---|---|---|---|---|---|---|")
    for name in args.models.split(","):
        model = open_model(demo / name)
        estimate, _ = predict_dataset(model, dataset.path)
        estimate = estimate.select(rows)
        cams = [cam_by_name[n] for n in model.camera_names]
        masks = [dataset.masks(n)[rows] for n in model.camera_names]
        params = {"max_nfev": args.max_nfev}
        if args.saturation is not None:
            params["saturation"] = args.saturation
        refiner = SilhouetteRefiner(**params).fit(load_actor(model.actor_dir))
        starts = None
        if args.hypotheses:
            starts = training_pose_starts(model, dataset.path, args.hypotheses, estimate, rows)
        t0 = time.perf_counter()
        refined, infos = refiner.refine_motion(estimate, cams, masks, model.skeleton, starts)
        per_frame = (time.perf_counter() - t0) / len(rows)
        before = evaluate_motions(dataset.skeleton, truth, estimate, estimate_skeleton=model.skeleton)
        after = evaluate_motions(dataset.skeleton, truth, refined, estimate_skeleton=model.skeleton)
        drop = np.mean([i["cost_after"] / max(i["cost_before"], 1e-12) for i in infos])
        print(
            f"| {name} | {before['bone_axis_deg']:.1f} | {after['bone_axis_deg']:.1f} | "
            f"{before['mpjpe_mm']:.0f} | {after['mpjpe_mm']:.0f} | {per_frame:.2f} | {drop:.2f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
