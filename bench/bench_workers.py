"""A refined capture in one process and in several: wall and CPU seconds per frame, the
speed-up, and how far the several-process take is from the one-process take.

    .venv/bin/python bench/bench_workers.py --model MODEL --dataset TEST_DATASET \\
        --cameras CALIB --frames :60 --passes 1 --workers 1 2

The test dataset (a rendered take: masks, poses.amc, actor.asf) gives the silhouettes,
written once as a masks folder, and the truth. Each capture runs `python -m pipeline
capture MODEL --masks … --refine --workers N` in a child process from this code tree; its
CPU seconds (user + system, its workers included) and wall seconds are divided by the
frames. The speed-up is the first row's wall time over each row's. "vs first" is the mean
bone-axis angle between the row's raw take and the first row's (docs/METHOD.md). Figures
depend on the machine and its load: quote them with both (the load is printed at the start
and the end).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_capture import _child_cpu, _write_masks, take_rows  # noqa: E402

from pipeline.motion.acclaim import load_motion  # noqa: E402
from pipeline.motion.metrics import evaluate_motions  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True)
    ap.add_argument("--dataset", required=True, help="the test take, rendered (masks and true poses)")
    ap.add_argument("--cameras", required=True, help="the calibration the dataset was rendered in")
    ap.add_argument("--frames", default=":60", help="rows of the dataset, as START:STOP:STEP (default :60)")
    ap.add_argument("--passes", type=int, default=1)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="worker counts to run, in order")
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--extra", nargs=argparse.REMAINDER, default=[], help="more capture arguments")
    args = ap.parse_args(argv)
    dataset, rows, skeleton, truth = take_rows(args.dataset, args.frames)
    n = len(rows)
    print(
        f"model {args.model}; {n} frames of {args.dataset} ({args.frames}); {args.passes} passes; "
        f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.1f} at start"
    )
    print("| workers | wall s/frame | CPU s/frame | speed-up | vs first ° | bone axis ° |")
    print("|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        masks = Path(tmp) / "masks"
        _write_masks(dataset, rows, masks)
        first = None
        for workers in args.workers:
            out = Path(tmp) / f"take_{workers}"
            cmd = [sys.executable, "-m", "pipeline", "capture", str(Path(args.model).resolve())]
            cmd += ["--cameras", str(Path(args.cameras).resolve()), "--masks", str(masks), "--out", str(out)]
            cmd += ["--fps", str(args.fps), "--smooth", "0", "--refine", "--refine-passes", str(args.passes)]
            cmd += ["--workers", str(workers), *args.extra]
            cpu0, wall0 = _child_cpu(), time.perf_counter()
            done = subprocess.run(cmd, cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)}, capture_output=True)
            wall, cpu = time.perf_counter() - wall0, _child_cpu() - cpu0
            if done.returncode:
                print(f"| {workers} | failed: {done.stderr.decode(errors='replace').strip()[-300:]} |||||", flush=True)
                continue
            _, raw = load_motion(out / "capture_raw.amc", Path(args.dataset) / "actor.asf")
            if first is None:
                first = (wall, raw)
            versus = evaluate_motions(skeleton, first[1], raw)["bone_axis_deg"]
            accuracy = evaluate_motions(skeleton, truth, raw)["bone_axis_deg"]
            speed = first[0] / wall
            print(
                f"| {workers} | {wall / n:.2f} | {cpu / n:.2f} | {speed:.2f}x | {versus:.2f} | {accuracy:.2f} |",
                flush=True,
            )
    print(f"load {os.getloadavg()[0]:.1f} at the end")


if __name__ == "__main__":
    main()
