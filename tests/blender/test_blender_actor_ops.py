"""Build Actor in real bpy: run to the end in background mode, and stopped half-way as Esc
stops it (the job's whole process group ends and no actor folder or half output remains)."""

import time

from support import ASSETS, process_running, run_bpy

# A mesh object of the bundled male body (an OBJ in ASF space, Y up: Build Actor detects it).
MESH = f"""
import blender_addon
from blender_addon.actor_blender import mesh_object
from pipeline.scan.pointcloud import read_obj
blender_addon.register()
bpy.ops.wm.read_factory_settings(use_empty=True)
v, f = read_obj({str(ASSETS / "actors" / "male.obj")!r})
obj = mesh_object("body", v, f, bpy.context.scene.collection)
bpy.context.view_layer.objects.active = obj
"""


def test_build_actor_in_background_mode_waits_and_adds_the_actor(tmp_path):
    out = tmp_path / "actor"
    result = run_bpy(
        MESH
        + f"""
r = bpy.ops.mocap.build_actor(asf_path={str(ASSETS / "cmu" / "02.asf")!r}, directory={str(out)!r})
rig = bpy.context.active_object
emit({{"result": list(r), "rig": rig.type, "dir": rig.get("actor_dir"), "hidden": obj.hide_get(),
      "meshes": len([o for o in bpy.data.objects if o.type == 'MESH'])}})
""",
        timeout=600,
    )
    assert result["result"] == ["FINISHED"] and result["rig"] == "ARMATURE"
    assert result["dir"] == str(out) and result["hidden"] and result["meshes"] == 2
    assert (out / "actor.blend").is_file() and (out / "actor.asf").is_file()


def test_build_actor_stopped_in_its_blender_step_leaves_nothing(tmp_path):
    out = tmp_path / "actor"
    result = run_bpy(
        MESH
        + f"""
import sys, time
from pathlib import Path
from blender_addon import child_jobs, ops_actor, actor_blender
geometry = Path({str(tmp_path / "mesh.obj")!r})
from pipeline.scan.pointcloud import write_obj
write_obj(geometry, *ops_actor.object_geometry(obj))
cmd = ops_actor.build_command(sys.executable, geometry, False, {str(ASSETS / "cmu" / "02.asf")!r},
                              {str(out)!r}, "heat", "AUTO", "AUTO")
job = child_jobs.start_pipeline_job(cmd)

def group():
    pids = []
    for entry in Path("/proc").iterdir():
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if int(fields[2]) == job.process.pid and fields[0] != "Z":
            pids.append(int(entry.name))
    return pids

# the stages arrive as they happen; stop once the job runs Blender in a grandchild
while not any("bone-heat" in line for line in job.lines):
    assert job.process.poll() is None, job.lines
    job.poll(timeout=1.0)
seen = list(job.lines)
deadline = time.monotonic() + 120
while len(group()) < 2 and time.monotonic() < deadline:
    job.poll(timeout=0.1)
members = group()
job.stop()
while job.returncode is None:
    job.poll(timeout=0.1)
emit({{"seen": seen, "members": members, "code": job.returncode, "lines": job.lines}})
""",
        timeout=600,
    )
    assert any(line.startswith("fitting 02.asf") for line in result["seen"]), result["seen"]
    assert len(result["members"]) >= 2, result  # the verb and its Blender child
    assert result["code"] != 0
    deadline = time.monotonic() + 60
    while any(process_running(pid) for pid in result["members"]) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(process_running(pid) for pid in result["members"]), result["members"]
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mesh.obj"]  # no temporary folder left
