"""``make demo``: the capture story on the bundled assets, step by step.

Each step declares the files it produces; a step whose outputs exist and whose recorded
settings match is skipped, so re-running after an interruption (or a change further down)
reuses the finished work. Progress is printed at every step.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from .fileio import write_text_atomic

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
        self.out = Path(out)
        self.state_path = self.out / ".steps.json"
        self.out.mkdir(parents=True, exist_ok=True)
        try:
            self.state = json.loads(self.state_path.read_text())
        except (FileNotFoundError, json.JSONDecodeError):
            self.state = {}

    def _digest(self, step: Step) -> str:
        return hashlib.sha256(json.dumps(step.settings, sort_keys=True, default=str).encode()).hexdigest()

    def run(self, steps: list[Step]) -> None:
        total = len(steps)
        for number, step in enumerate(steps, start=1):
            digest = self._digest(step)
            done = self.state.get(step.name) == digest and all(p.exists() for p in step.outputs)
            prefix = f"[{number}/{total}] {step.name}"
            if done:
                print(f"{prefix}: already done, reusing {', '.join(p.name for p in step.outputs)}", flush=True)
                continue
            print(f"{prefix} ...", flush=True)
            start = time.monotonic()
            step.run()
            missing = [str(p) for p in step.outputs if not p.exists()]
            if missing:
                raise RuntimeError(f"step {step.name} did not produce {', '.join(missing)}")
            self.state[step.name] = digest
            write_text_atomic(self.state_path, json.dumps(self.state, indent=2) + "\n")
            print(f"{prefix}: done in {time.monotonic() - start:.1f} s", flush=True)


def motion_steps(out: Path) -> list[Step]:
    """A bundled CMU take as a Blender scene, a BVH file and a round-tripped AMC."""
    from .acclaim import read_amc, read_asf, write_amc, write_asf
    from .blender_jobs import run_blender_job
    from .bvh import write_bvh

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
        run_blender_job("scene_jobs:import_motion_to_blend", amc=str(amc), asf=str(asf),
                        blend=str(motion_dir / "walk.blend"), fps=120)

    return [
        Step("BVH of the walk (02_01)", [motion_dir / "02_01.bvh"], bvh, {"asf": str(asf), "amc": str(amc)}),
        Step("AMC round trip", [motion_dir / "02.asf", motion_dir / "02_01.amc"], round_trip, {"v": 1}),
        Step("walk imported into a Blender scene", [motion_dir / "walk.blend"], scene, {"v": 1}),
    ]


def run_demo(out) -> int:
    out = Path(out)
    runner = StepRunner(out)
    runner.run(motion_steps(out))
    print(f"demo outputs in {out}", flush=True)
    return 0
