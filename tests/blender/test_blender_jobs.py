import json
import os
import subprocess
import sys

import pytest
from support import ASSETS, REPO, linked_venv, run_bpy

from pipeline.core.blender_jobs import BLENDER_BINARY_ENV, run_blender_job
from pipeline.core.errors import PipelineError
from pipeline.demo import Step, StepRunner


def test_motion_job_saves_a_scene_with_the_take(tmp_path):
    blend = tmp_path / "walk.blend"
    result = run_blender_job(
        "scene_jobs:import_motion_to_blend", amc=str(ASSETS / "cmu" / "02_01.amc"), blend=str(blend), echo=False
    )
    assert blend.is_file() and result["action"]
    assert result["frame_end"] - result["frame_start"] + 1 == 343
    info = run_bpy(f"""
bpy.ops.wm.open_mainfile(filepath={str(blend)!r})
arm = [o for o in bpy.data.objects if o.type == 'ARMATURE'][0]
emit({{"bones": len(arm.data.bones), "action": arm.animation_data.action.name}})
""")
    assert info["bones"] >= 30 and info["action"] == result["action"]
    assert not list(tmp_path.glob(".*"))


def test_job_with_bad_input_is_a_clean_error(tmp_path):
    bad = tmp_path / "02_01.amc"
    bad.write_text((ASSETS / "cmu" / "02_01.amc").read_text().replace("lradius", "lforearm", 1))
    (tmp_path / "02.asf").write_text((ASSETS / "cmu" / "02.asf").read_text())
    with pytest.raises(PipelineError, match="lforearm"):
        run_blender_job("scene_jobs:import_motion_to_blend", amc=str(bad), blend=str(tmp_path / "x.blend"), echo=False)
    assert not (tmp_path / "x.blend").exists()


def test_step_runner_reuses_finished_steps(tmp_path):
    calls = []

    def make(name):
        def run():
            calls.append(name)
            (tmp_path / f"{name}.txt").write_text(name)

        return run

    steps = [Step("a", [tmp_path / "a.txt"], make("a"), {"p": 1}), Step("b", [tmp_path / "b.txt"], make("b"), {"p": 1})]
    StepRunner(tmp_path).run(steps)
    StepRunner(tmp_path).run(steps)
    assert calls == ["a", "b"]
    steps[1].settings = {"p": 2}
    (tmp_path / "a.txt").unlink()
    StepRunner(tmp_path).run(steps)
    assert calls == ["a", "b", "a", "b"]
    # A changed early step re-runs the later ones too.
    steps[0].settings = {"p": 3}
    StepRunner(tmp_path).run(steps)
    assert calls == ["a", "b", "a", "b", "a", "b"]
    # So does an early step whose output was deleted (same settings, new results).
    (tmp_path / "a.txt").unlink()
    StepRunner(tmp_path).run(steps)
    assert calls == ["a", "b", "a", "b", "a", "b", "a", "b"]


_JOB_IN = """
import json, sys
sys.path.insert(0, {repo!r})
from pipeline.core.blender_jobs import run_blender_job
from pipeline.core.errors import PipelineError
try:
    print(json.dumps({{"result": run_blender_job({target!r}, echo=False, **{kwargs!r})}}))
except PipelineError as exc:
    print(json.dumps({{"error": str(exc)}}))
"""


def _job_without_bpy(tmp_path, target, binary=None, **kwargs):
    """A Blender job run by a pipeline on an interpreter that has numpy but no bpy module,
    as Blender's own Python is; ``binary`` the Blender executable it is given."""
    python = linked_venv(tmp_path / "no-bpy", "numpy")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", BLENDER_BINARY_ENV)}
    if binary:
        env[BLENDER_BINARY_ENV] = str(binary)
    code = _JOB_IN.format(repo=str(REPO), target=target, kwargs=kwargs)
    proc = subprocess.run([str(python), "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_without_bpy_or_a_blender_executable_a_job_says_what_it_needs(tmp_path):
    out = _job_without_bpy(tmp_path, "scene_jobs:import_motion_to_blend", amc="x.amc", blend="x.blend")
    assert "no bpy module" in out["error"] and BLENDER_BINARY_ENV in out["error"]
    assert "\n" not in out["error"]


def test_without_bpy_a_job_runs_in_the_blender_executable(tmp_path):
    # A stand-in for Blender's executable (none is installed here, only the bpy module):
    # it takes Blender's command line and runs the --python-expr in the bpy interpreter,
    # so the expression, the result line and the exit code are the real ones.
    binary = tmp_path / "blender"
    binary.write_text(
        "#!/bin/sh\n"
        f'while [ $# -gt 0 ]; do [ "$1" = --python-expr ] && exec "{sys.executable}" -c "$2"; shift; done\n'
        "exit 9\n"
    )
    binary.chmod(0o755)
    blend = tmp_path / "walk.blend"
    walk = str(ASSETS / "cmu" / "02_01.amc")
    ok = _job_without_bpy(tmp_path, "scene_jobs:import_motion_to_blend", binary, amc=walk, blend=str(blend))
    assert blend.is_file() and ok["result"]["frame_end"] - ok["result"]["frame_start"] + 1 == 343
    missing = str(tmp_path / "none.amc")
    bad = _job_without_bpy(tmp_path / "2", "scene_jobs:import_motion_to_blend", binary, amc=missing, blend="x.blend")
    assert "none.amc" in bad["error"], bad
