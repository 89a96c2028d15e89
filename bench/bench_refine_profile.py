"""Where a refined frame's time goes: a capture's refinement run under cProfile, its time
grouped by stage.

    .venv/bin/python bench/bench_refine_profile.py --model MODEL --dataset TEST_DATASET \\
        --cameras CALIB --frames :12 --passes 1 --impl fast

Stages (cumulative seconds of the functions that do them, so a stage inside another is
counted in both; the limb search and the second track contain solves of their own):

* skinning and kinematics: forward kinematics, linear blend skinning, the analytic model;
* projection: camera projections (lens distortion included);
* distance look-ups: the inside term's bilinear distance and gradient;
* coverage: nearest projected point of every contour pixel (KD-trees, cdist);
* Jacobian assembly: the data terms' own arithmetic (chain rule, stacking);
* solver: the least-squares solver's own work (scipy's SVD shown apart);
* limb search, the reversed-heading track, the tumble; every solve; the whole refinement.

cProfile slows Python-heavy code more than array code: the shares, not the absolute
seconds, are the figure to read. Quote the machine and its load with them.
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_capture import _write_masks  # noqa: E402

from pipeline.capture import capture  # noqa: E402
from pipeline.render.dataset import open_dataset  # noqa: E402

# (stage, [(file suffix, function name)], cumulative or own time)
STAGES = [
    ("whole refinement", [("refine_take.py", "refine_sequence")], "cum"),
    ("every solve", [("_lsq/least_squares.py", "least_squares"), ("refine_frame.py", "_race")], "cum"),
    ("limb search", [("refine_frame.py", "_search_limbs")], "cum"),
    ("reversed-heading track", [("refine_take.py", "step")], "cum"),
    ("skinning and kinematics", [("kinematics.py", "forward_kinematics"), ("skinning.py", "deform"),
                                 ("posed_skin.py", "_pose"), ("posed_skin.py", "_derivatives")], "cum"),
    ("projection", [("camera.py", "project_camera_points")], "cum"),
    ("distance look-ups", [("refine_frame.py", "inside"), ("refine_frame.py", "inside_field")], "cum"),
    ("coverage", [("refine_frame.py", "coverage"), ("", "cdist_sqeuclidean")], "cum"),
    ("Jacobian assembly", [("refine_frame.py", "_data_terms"), ("refine_frame.py", "_data_terms_fast"),
                           ("refine_frame.py", "jacobian")], "own"),
    ("solver's own work", [("_lsq/trf.py", "trf_bounds"), ("damped_least_squares.py", "run"),
                           ("damped_least_squares.py", "_normal_equations")], "own"),
    ("of which SVD", [("linalg/_decomp_svd.py", "svd")], "own"),
]  # fmt: skip


def stage_seconds(stats: pstats.Stats) -> dict:
    return stage_seconds_of(stats, STAGES)


def stage_seconds_of(stats: pstats.Stats, stages) -> dict:
    """Seconds per stage of ``stages``: [(stage, [(file suffix, function)], "cum" or "own")]."""
    out = {}
    for stage, functions, kind in stages:
        total = 0.0
        for (file, _, name), (_, _, own, cum, _) in stats.stats.items():
            if any(name == f and file.endswith(s) for s, f in functions):
                total += own if kind == "own" else cum
        out[stage] = total
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True)
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--cameras", required=True)
    ap.add_argument("--frames", default=":12")
    ap.add_argument("--passes", type=int, default=1)
    ap.add_argument("--impl", default="fast", choices=("fast", "legacy"))
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--top", type=int, default=0, help="also print the N functions of most cumulative time")
    args = ap.parse_args(argv)
    dataset = open_dataset(args.dataset)
    start, stop, step = slice(*[int(v) if v else None for v in args.frames.split(":")]).indices(dataset.n_frames)
    rows = list(range(start, stop, step))
    with tempfile.TemporaryDirectory() as tmp:
        _write_masks(dataset, rows, Path(tmp) / "masks")
        profile = cProfile.Profile()
        t0 = time.process_time()
        profile.enable()
        capture(
            args.model, args.cameras, Path(tmp) / "take", masks_dir=Path(tmp) / "masks", fps=args.fps,
            refine=True, refine_passes=args.passes, refine_impl=args.impl, workers=1,
        )  # fmt: skip
        profile.disable()
        cpu = time.process_time() - t0
    stats = pstats.Stats(profile)
    seconds = stage_seconds(stats)
    whole = seconds["whole refinement"]
    print(
        f"{args.impl}: {len(rows)} frames, {args.passes} passes, capture CPU {cpu:.1f} s under cProfile; "
        f"load {os.getloadavg()[0]:.1f}"
    )
    print("| stage | s/frame (profiled) | share of the refinement |\n|---|---|---|")
    for stage, value in seconds.items():
        print(f"| {stage} | {value / len(rows):.2f} | {100 * value / whole:.0f} % |")
    if args.top:
        stats.sort_stats("cumulative").print_stats(args.top)


if __name__ == "__main__":
    main()
