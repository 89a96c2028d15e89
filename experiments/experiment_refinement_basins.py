"""Search or data: does a refined capture miss the truth because its silhouettes prefer
another pose, or because the refinement never reached the truth's basin?

    .venv/bin/python experiments/experiment_refinement_basins.py \\
        out/bench/acceptance_female_3_unseen out/bench/acceptance_female_3_unseen/take_footage_refined

For every ``--step``-th frame of a take captured by experiment_footage_acceptance.py, the
refiner the capture used (the model's own, limb search off) solves locally twice on the
take's own masks: from the captured pose, and from the true pose (the truth's joint angles
and root turn at the captured root position, since the two actors' roots differ in height).
Each start stays in its own basin; the costs compare the two basins, the errors are
against the true poses (mean bone-axis angle, docs/METHOD.md). When the truth's basin
costs less, the silhouettes prefer it and the refinement's search is what missed it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from pipeline.cameras.calibration import load_calibration  # noqa: E402
from pipeline.capture.apply_model import refiner_for_model  # noqa: E402
from pipeline.learn.training import open_model  # noqa: E402
from pipeline.motion.acclaim import load_motion  # noqa: E402
from pipeline.motion.metrics import MAJOR_BONES, forward_kinematics, pose_errors  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("case", type=Path, help="an out/bench/acceptance_* folder (model/, test/, rig.toml)")
    ap.add_argument("take", type=Path, help="a take captured in it (capture.amc, actor.asf, masks/)")
    ap.add_argument("--step", type=int, default=3)
    args = ap.parse_args(argv)
    case, take = args.case, args.take
    refiner = refiner_for_model(open_model(case / "model"))
    skeleton, captured = load_motion(take / "capture.amc", take / "actor.asf")
    _, truth = load_motion(case / "test" / "poses.amc", take / "actor.asf")
    true_skeleton, true_own = load_motion(case / "test" / "poses.amc", case / "test" / "actor.asf")
    names = sorted(p.name for p in (take / "masks").iterdir())
    files = sorted((take / "masks" / names[0]).glob("*.png"))
    rig = {c.name: c for c in load_calibration(case / "rig.toml")}
    width = cv2.imread(str(files[0]), cv2.IMREAD_GRAYSCALE).shape[1]
    cameras = [rig[n].scaled(width / rig[n].width) for n in names]
    translation = [i for i, d in enumerate(skeleton.root.order) if d.startswith("t")]

    def error(f, motion):
        err = pose_errors(
            forward_kinematics(true_skeleton, true_own.select([f])),
            forward_kinematics(true_skeleton, motion),
            list(MAJOR_BONES),
        )
        return float(err["angle_deg"].mean())

    rows = []
    for f in range(0, captured.n_frames, args.step):
        masks = [cv2.imread(str(take / "masks" / n / files[f].name), cv2.IMREAD_GRAYSCALE) for n in names]
        own, true = captured.select([f]), truth.select([f])
        true.channels["root"][:, translation] = own.channels["root"][:, translation]
        from_own, own_info = refiner.refine(own, cameras, masks, skeleton, search=False)
        from_true, true_info = refiner.refine(true, cameras, masks, skeleton, search=False)
        rows.append((own_info["cost_after"], true_info["cost_after"], error(f, from_own), error(f, from_true)))
        print(
            f"frame {f:3d}: captured basin cost {rows[-1][0]:.2f} (error {rows[-1][2]:.1f}°), "
            f"truth's basin cost {rows[-1][1]:.2f} (error {rows[-1][3]:.1f}°)",
            flush=True,
        )
    r = np.array(rows)
    print(
        f"the truth's basin costs less in {int((r[:, 1] < r[:, 0]).sum())} of {len(r)} frames; "
        f"mean cost {r[:, 0].mean():.2f} captured, {r[:, 1].mean():.2f} truth's; "
        f"mean error {r[:, 2].mean():.1f}° and {r[:, 3].mean():.1f}°"
    )


if __name__ == "__main__":
    main()
