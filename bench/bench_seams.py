"""What the refinement's seam check costs and gives: one refined capture from masks with the
check and one with it turned off, their refinement seconds, the seams found and the IoU per
camera.

    .venv/bin/python bench/bench_seams.py --model out/demo/real/model_without_cam02 \\
        --cameras out/demo/real/actor/calibration.toml --masks out/demo/real/take/masks

Each capture runs `python -m pipeline capture MODEL --cameras CALIB --masks MASKS --refine`
in a child process from this code tree; "off" sets the check's threshold
(``pipeline.capture.parallel_refinement.SEAM_DEG``) out of reach in that child before the
CLI starts, which the product has no option for. The refinement seconds are the capture's
own (``quality.json`` ``timing.frames_s``). Figures depend on the machine and its load:
quote them with both (the load is printed at the start and the end).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
CHILD = """
import sys
import pipeline.capture.parallel_refinement as seams
if sys.argv[1] == "off":
    seams.SEAM_DEG = float("inf")
from pipeline.cli import main
sys.exit(main(sys.argv[2:]))
"""


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True)
    ap.add_argument("--cameras", required=True, help="the calibration the model was trained in")
    ap.add_argument("--masks", required=True, help="a masks folder (MASKS/<camera>/<frame>.png)")
    ap.add_argument("--passes", type=int, default=3)
    ap.add_argument("--extra", nargs=argparse.REMAINDER, default=[], help="more capture arguments")
    args = ap.parse_args(argv)
    print(
        f"model {args.model}; masks {args.masks}; {args.passes} passes; {os.cpu_count()} cores, "
        f"load {os.getloadavg()[0]:.1f} at start"
    )
    print("| seam check | refinement s | seams (frame: degrees apart, pair kept) | IoU per camera |")
    print("|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for mode in ("on", "off"):
            take = Path(tmp) / mode
            command = [sys.executable, "-c", CHILD, mode, "capture", args.model, "--cameras", args.cameras]
            command += ["--masks", args.masks, "--out", str(take), "--refine", "--refine-passes", str(args.passes)]
            proc = subprocess.run(command + args.extra, cwd=REPO, capture_output=True, text=True)
            if proc.returncode != 0:
                print(proc.stderr[-2000:], file=sys.stderr)
                return proc.returncode
            quality = json.loads((take / "quality.json").read_text())
            seams = ", ".join(
                f"{s['frame']}: {s['disagreement_deg']}, {s['kept']}" for s in quality.get("refinement_seams", [])
            )
            iou = ", ".join(f"{k} {v:.3f}" for k, v in quality["summary"]["iou"].items() if v is not None)
            print(f"| {mode} | {quality['timing']['frames_s']:.1f} | {seams or 'none'} | {iou} |", flush=True)
    print(f"load {os.getloadavg()[0]:.1f} at the end")
    return 0


if __name__ == "__main__":
    sys.exit(main())
