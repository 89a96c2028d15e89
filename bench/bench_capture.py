"""Refined capture side by side: CPU and wall seconds per frame and accuracy, for several
code trees (e.g. this one and a checkout of an earlier commit) and refinement
implementations, on the same frames in one run.

    .venv/bin/python bench/bench_capture.py --model MODEL --dataset TEST_DATASET \\
        --cameras CALIB --frames 40 --passes 3 --runs 2 \\
        --code . /path/to/earlier/checkout --impl fast legacy

The test dataset (a rendered take: masks, poses.amc, actor.asf) gives the silhouettes,
written once as a masks folder, and the truth. Each capture runs `python -m pipeline
capture MODEL --masks … --refine` in a child process from the given code tree; its CPU
seconds (user + system, all its threads) and wall seconds are divided by the frames. A
code tree whose `capture` has no `--refine-impl` runs its own refinement once per run,
named "its own". A tree that refines in parallel is run with `--workers 1` (unless
`--extra` says otherwise), so the figure is one refinement's CPU and not its segments'
overlap. Accuracy is the mean bone-axis angle and MPJPE against the truth
(docs/METHOD.md). Figures depend on the machine and its load: quote them with both.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from pipeline.motion.acclaim import load_motion
from pipeline.motion.metrics import evaluate_motions
from pipeline.render.dataset import open_dataset


def _write_masks(dataset, rows, folder: Path) -> None:
    for cam in dataset.camera_names:
        (folder / cam).mkdir(parents=True, exist_ok=True)
        masks = dataset.masks(cam)
        for n, row in enumerate(rows):
            cv2.imwrite(str(folder / cam / f"{n + 1:05d}.png"), (np.asarray(masks[row]) > 0).astype(np.uint8) * 255)


def take_rows(path, frames: str):
    """The test dataset, its rows ``frames`` (START:STOP:STEP), its skeleton and those rows'
    true poses."""
    dataset = open_dataset(path)
    start, stop, step = slice(*[int(v) if v else None for v in frames.split(":")]).indices(dataset.n_frames)
    rows = list(range(start, stop, step))
    skeleton, truth = load_motion(Path(path) / "poses.amc", Path(path) / "actor.asf")
    return dataset, rows, skeleton, truth.select(rows)


def _child_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _has_impl(code: Path) -> bool:
    return "--refine-impl" in (code / "pipeline" / "commands" / "learn.py").read_text()


def _has_workers(code: Path) -> bool:
    """Whether the tree's capture refines in parallel (``--workers``, default: the cores)."""
    return (code / "pipeline" / "capture" / "parallel_refinement.py").is_file()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True)
    ap.add_argument("--dataset", required=True, help="the test take, rendered (masks and true poses)")
    ap.add_argument("--cameras", required=True, help="the calibration the dataset was rendered in")
    ap.add_argument("--frames", default=":40", help="rows of the dataset, as START:STOP:STEP (default :40)")
    ap.add_argument("--passes", type=int, default=3)
    ap.add_argument("--runs", type=int, default=1, help="runs per code tree and implementation")
    ap.add_argument("--code", nargs="+", default=["."], help="code trees to run (default: this one)")
    ap.add_argument("--impl", nargs="+", default=["fast", "legacy"], help="refinement implementations")
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument(
        "--no-baseline",
        dest="baseline",
        action="store_false",
        help="skip the unrefined capture per code tree whose CPU time the refinement column subtracts",
    )
    ap.add_argument("--extra", nargs=argparse.REMAINDER, default=[], help="more capture arguments")
    args = ap.parse_args(argv)
    dataset, rows, skeleton, truth = take_rows(args.dataset, args.frames)
    print(
        f"model {args.model}; {len(rows)} frames of {args.dataset} ({args.frames}); {args.passes} passes; "
        f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.1f} at start"
    )
    print("| code | refinement | run | CPU s/frame | refinement CPU s/frame | wall s/frame | bone axis ° | MPJPE mm |")
    print("|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        masks = Path(tmp) / "masks"
        _write_masks(dataset, rows, masks)
        for tree, code in enumerate(Path(c).resolve() for c in args.code):
            env = {**os.environ, "PYTHONPATH": str(code)}

            def capture(out, refine_args):
                cmd = [sys.executable, "-m", "pipeline", "capture", str(Path(args.model).resolve())]
                cmd += ["--cameras", str(Path(args.cameras).resolve()), "--masks", str(masks), "--out", str(out)]
                cmd += ["--fps", str(args.fps), *refine_args, *args.extra]
                if _has_workers(code) and "--workers" not in args.extra:
                    cmd += ["--workers", "1"]  # serial: the CPU of one refinement, not of its stitching
                cpu0, wall0 = _child_cpu(), time.perf_counter()
                done = subprocess.run(cmd, cwd=code, env=env, capture_output=True, text=True)
                return done, _child_cpu() - cpu0, time.perf_counter() - wall0

            fixed = 0.0
            if args.baseline:
                out = Path(tmp) / f"unrefined_{tree}"
                done, fixed, wall = capture(out, [])
                err = _errors(skeleton, truth, out, args.dataset) if not done.returncode else None
                print(_row(code, "none", 1, done, fixed, 0.0, wall, len(rows), err), flush=True)
            impls = args.impl if _has_impl(code) else ["its own"]
            for impl in impls:
                for run in range(args.runs):
                    out = Path(tmp) / f"take_{tree}_{impl}_{run}"
                    extra = ["--refine-impl", impl] if impl != "its own" else []
                    done, cpu, wall = capture(out, ["--refine", "--refine-passes", str(args.passes), *extra])
                    err = _errors(skeleton, truth, out, args.dataset) if not done.returncode else None
                    print(_row(code, impl, run + 1, done, cpu, fixed, wall, len(rows), err), flush=True)


def _errors(skeleton, truth, take: Path, dataset) -> dict:
    _, estimate = load_motion(take / "capture.amc", Path(dataset) / "actor.asf")
    return evaluate_motions(skeleton, truth, estimate)


def _row(code, impl, run, done, cpu, fixed, wall, n, err) -> str:
    if done.returncode:
        return f"| {code} | {impl} | {run} | failed: {done.stderr.strip()[-300:]} ||||||"
    refined = f"{(cpu - fixed) / n:.2f}" if fixed else "–"
    return (
        f"| {code} | {impl} | {run} | {cpu / n:.2f} | {refined} | {wall / n:.2f} | "
        f"{err['bone_axis_deg']:.2f} | {err['mpjpe_mm']:.1f} |"
    )


if __name__ == "__main__":
    main()
