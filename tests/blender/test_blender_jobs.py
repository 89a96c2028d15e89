import pytest
from support import ASSETS, run_bpy

from pipeline.core.blender_jobs import run_blender_job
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
