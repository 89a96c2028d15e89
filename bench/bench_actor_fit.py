"""``actor fit``: wall seconds and the take's IoU before and after, for a few pass counts.

    .venv/bin/python bench/bench_actor_fit.py --actor ACTOR --take TAKE --cameras CALIB \\
        [--passes 0 1 2 4] [--frames 8]

TAKE is a take that ``capture`` wrote with a model of ACTOR (the demo's: out/demo/real/
static_take, the Pose2Sim participant's T-pose trial, with out/demo/actor/scanned_actor and
assets/calib/pose2sim_Calib.qca.txt). For each pass count the fit runs once in this
process (no actor.blend: that is Blender's time, not the fit's) into a temporary folder,
and the factors, the pooled IoU of the take's frames before and after (their poses refined
on the fitted actor) and the wall seconds are printed. The machine's load is printed at the
start and the end; quote it.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.capture import fit_actor_to_take  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--actor", type=Path, required=True)
    parser.add_argument("--take", type=Path, required=True)
    parser.add_argument("--cameras", type=Path, required=True)
    parser.add_argument("--passes", type=int, nargs="+", default=[0, 1, 2, 4])
    parser.add_argument("--frames", type=int, default=8)
    args = parser.parse_args(argv)
    print(f"load average at the start: {os.getloadavg()}", flush=True)
    rows = []
    for passes in args.passes:
        with tempfile.TemporaryDirectory(prefix="bench-actor-fit-") as tmp:
            started = time.perf_counter()
            record = fit_actor_to_take(
                args.actor,
                args.take,
                args.cameras,
                Path(tmp) / "actor",
                frames=args.frames,
                passes=passes,
                blend=False,
                progress=lambda message: None,
            )
            seconds = time.perf_counter() - started
        rows.append((passes, seconds, record))
        print(
            f"passes {passes}: {seconds:6.1f} s, IoU {record['iou_before']:.3f} -> {record['iou']:.3f}, "
            f"lengths {json.dumps(record['length'])}, thickness {json.dumps(record['thickness'])}",
            flush=True,
        )
    print(f"load average at the end: {os.getloadavg()}")
    print("\n| passes | seconds | IoU before | IoU after |\n|---|---|---|---|")
    for passes, seconds, record in rows:
        print(f"| {passes} | {seconds:.1f} | {record['iou_before']:.3f} | {record['iou']:.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
