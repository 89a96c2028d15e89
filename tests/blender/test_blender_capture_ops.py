"""The Capture panel's operators in real bpy (the capture pipeline itself is tested elsewhere)."""

import dataclasses

import numpy as np
from support import ASSETS, run_bpy, users_folder

from pipeline.motion.acclaim import read_amc, read_asf, write_amc, write_asf


def _take(tmp_path):
    skel = read_asf(ASSETS / "cmu" / "02.asf")
    motion = read_amc(ASSETS / "cmu" / "02_01.amc", skel).select(np.arange(20))
    take = tmp_path / "take1"
    take.mkdir()
    write_asf(skel, take / "actor.asf")
    write_amc(motion, skel, take / "capture.amc")
    return take


def test_apply_take_keys_the_active_armature(tmp_path):
    take = _take(tmp_path)
    result = run_bpy(f"""
import blender_addon
blender_addon.register()
bpy.ops.import_anim.acclaim(filepath={str(ASSETS / "cmu" / "02.asf")!r})
arm = bpy.context.active_object
r = bpy.ops.mocap.apply_take(filepath={str(take / "capture.amc")!r})
emit({{"result": list(r), "same": bpy.context.active_object == arm,
      "action": arm.animation_data.action.name, "end": bpy.context.scene.frame_end,
      "armatures": len([o for o in bpy.data.objects if o.type == 'ARMATURE'])}})
""")
    assert result["result"] == ["FINISHED"] and result["same"]
    assert result["action"] == "take1" and result["end"] == 20 and result["armatures"] == 1


def test_apply_take_without_skeleton_reports_an_error(tmp_path):
    (tmp_path / "capture.amc").write_text("1\nroot 0 0 0 0 0 0\n")
    result = run_bpy(f"""
import blender_addon
blender_addon.register()
try:
    bpy.ops.mocap.apply_take(filepath={str(tmp_path / "capture.amc")!r})
    emit({{"raised": False}})
except RuntimeError as exc:
    emit({{"raised": True, "message": str(exc)}})
""")
    assert result["raised"] and "actor.asf" in result["message"]


def test_capture_reports_pipeline_errors_in_blender(tmp_path):
    result = run_bpy(f"""
import blender_addon
blender_addon.register()
try:
    bpy.ops.mocap.capture(model={str(tmp_path / "no_model")!r},
                          cameras={str(ASSETS / "calib" / "pose2sim_Calib_scene.toml")!r},
                          input_kind='MASKS', input_path={str(tmp_path)!r}, out={str(tmp_path / "take")!r})
    emit({{"raised": False}})
except RuntimeError as exc:
    emit({{"raised": True, "message": str(exc)}})
""")
    assert result["raised"] and "Capture failed" in result["message"]
    assert "Traceback" not in result["message"]


def test_capture_refuses_a_take_folder_by_the_pipelines_rule_before_starting(tmp_path):
    users_folder(tmp_path / "mine")
    (tmp_path / "take.bvh").write_text("HIERARCHY")
    result = run_bpy(f"""
import blender_addon
blender_addon.register()
messages = []
for out, overwrite in (({str(tmp_path / "mine")!r}, False), ({str(tmp_path / "mine")!r}, True),
                       ({str(tmp_path / "take.bvh")!r}, True)):
    try:
        bpy.ops.mocap.capture(model={str(tmp_path / "no_model")!r},
                              cameras={str(ASSETS / "calib" / "pose2sim_Calib_scene.toml")!r},
                              input_kind='MASKS', input_path={str(tmp_path)!r}, out=out, overwrite=overwrite)
        messages.append("ran")
    except RuntimeError as exc:
        messages.append(str(exc))
emit(messages)
""")
    assert all("Capture refused" in m for m in result), result
    assert "not made by 'capture'" in result[0] and "remove it yourself" in result[1]
    assert "take.bvh is a file, expected a folder" in result[2]
    assert (tmp_path / "mine" / "notes.txt").read_text() == "my notes"
    assert (tmp_path / "take.bvh").read_text() == "HIERARCHY"


def test_capture_operator_asks_for_refinement_by_default(tmp_path):
    result = run_bpy(f"""
import blender_addon
from blender_addon import ops_capture
blender_addon.register()
props = {{p.identifier: p.default for p in bpy.ops.mocap.capture.get_rna_type().properties
          if p.identifier in ("refine", "refine_passes", "refine_search")}}
cmd = ops_capture.capture_command("py", "M", "C.toml", "MASKS", {str(tmp_path)!r}, "T", refine=True, refine_passes=2)
quick = ops_capture.capture_command("py", "M", "C.toml", "MASKS", {str(tmp_path)!r}, "T", refine=True,
                                    refine_search=False)
plain = ops_capture.capture_command("py", "M", "C.toml", "MASKS", {str(tmp_path)!r}, "T")
person = ops_capture.capture_command("py", "M", "C.toml", "FRAMES", {str(tmp_path)!r}, "T", background="P",
                                     segmentation="PERSON")
emit({{"props": props, "cmd": cmd, "quick": quick, "plain": plain, "person": person}})
""")
    assert result["props"] == {"refine": True, "refine_passes": 3, "refine_search": True}
    assert result["cmd"][-3:] == ["--refine", "--refine-passes", "2"]
    assert result["quick"][-4:] == ["--refine", "--refine-passes", "3", "--no-refine-search"]
    assert "--refine" not in result["plain"]
    assert "--fps" not in result["plain"]  # the frame rate comes from the videos unless set
    person = result["person"]
    assert person[person.index("--segmentation") + 1] == "person" and "--background" not in person


def test_apply_take_onto_an_armature_it_cannot_drive_says_why_in_the_panels_words(tmp_path):
    take = _take(tmp_path)
    other = tmp_path / "other.asf"
    skel = read_asf(ASSETS / "cmu" / "02.asf")
    # another actor's skeleton: the same bones but the left hand's (and what hangs on it)
    gone = {"lhand", "lfingers", "lthumb"}
    bones = {n: b for n, b in skel.bones.items() if n not in gone}
    children = {p: [c for c in kids if c not in gone] for p, kids in skel.children.items() if p not in gone}
    write_asf(dataclasses.replace(skel, bones=bones, children={p: k for p, k in children.items() if k}), other)
    result = run_bpy(f"""
import blender_addon
blender_addon.register()
messages = []
bpy.ops.object.armature_add()  # a rig made in Blender: one bone called "Bone"
bpy.context.active_object.name = "MyRig"
bpy.ops.import_anim.acclaim(filepath={str(other)!r})
for name in ("MyRig", bpy.context.active_object.name):
    bpy.context.view_layer.objects.active = bpy.data.objects[name]
    try:
        bpy.ops.mocap.apply_take(filepath={str(take / "capture.amc")!r})
        messages.append("applied")
    except RuntimeError as exc:
        messages.append(str(exc))
emit({{"messages": messages, "actions": len(bpy.data.actions),
      "armatures": len([o for o in bpy.data.objects if o.type == 'ARMATURE'])}})
""")
    plain, foreign = result["messages"]
    assert "The armature 'MyRig' was not built from an ASF skeleton by this add-on" in plain
    assert "Build Actor" in plain and "import the ASF" in plain
    assert "build_armature" not in plain and "stored_skeleton" not in plain
    assert "has another skeleton than the take's" in foreign and "3 of the take's 30 bones missing" in foreign
    assert result["actions"] == 0 and result["armatures"] == 2  # nothing keyed, nothing added


def test_capture_dialog_offers_the_background_from_the_take_and_dropping_bystanders(tmp_path):
    result = run_bpy(f"""
import blender_addon
from blender_addon import ops_capture
blender_addon.register()
rna = bpy.ops.mocap.capture.get_rna_type().properties
take = ops_capture.capture_command("py", "M", "C.toml", "FRAMES", {str(tmp_path)!r}, "T", segmentation="TAKE",
                                   carve=True)
masks = ops_capture.capture_command("py", "M", "C.toml", "MASKS", {str(tmp_path)!r}, "T", segmentation="TAKE",
                                    carve=True)
try:
    ops_capture.capture_command("py", "M", "C.toml", "FRAMES", {str(tmp_path)!r}, "T", background="P",
                                segmentation="TAKE")
    both = "accepted"
except Exception as exc:
    both = str(exc)
emit({{"items": [i.identifier for i in rna["segmentation"].enum_items], "carve": rna["carve"].default,
      "take": take, "masks": masks, "both": both}})
""")
    assert "TAKE" in result["items"] and result["carve"] is False
    assert "--background-take" in result["take"] and "--carve" in result["take"]
    assert "--background" not in result["take"] and "--background-frames" not in result["take"]
    # ready-made masks need no background and are not carved
    assert "--background-take" not in result["masks"] and "--carve" not in result["masks"]
    assert "Learn from the Take" in result["both"] and "Clean Plates" in result["both"]


def test_capture_dialog_offers_learning_the_background_from_the_first_frames(tmp_path):
    result = run_bpy(f"""
import blender_addon
from blender_addon import ops_capture
blender_addon.register()
prop = bpy.ops.mocap.capture.get_rna_type().properties["background_frames"]
learn = ops_capture.capture_command("py", "M", "C.toml", "FRAMES", {str(tmp_path)!r}, "T", background_frames=24)
plates = ops_capture.capture_command("py", "M", "C.toml", "FRAMES", {str(tmp_path)!r}, "T", background="P")
try:
    ops_capture.capture_command("py", "M", "C.toml", "FRAMES", {str(tmp_path)!r}, "T", background="P",
                                background_frames=24)
    both = "accepted"
except Exception as exc:
    both = str(exc)
messages = []
try:
    bpy.ops.mocap.capture(model="M", cameras="C.toml", input_kind='FRAMES', input_path={str(tmp_path)!r},
                          out={str(tmp_path / "take")!r}, background="P", background_frames=24)
except RuntimeError as exc:
    messages.append(str(exc))
emit({{"default": prop.default, "min": prop.hard_min, "learn": learn, "plates": plates, "both": both,
      "operator": messages}})
""")
    assert result["default"] == 0 and result["min"] == 0
    learn = result["learn"]
    assert learn[learn.index("--background-frames") + 1] == "24" and "--background" not in learn
    assert "--background-frames" not in result["plates"]
    assert "not both" in result["both"]
    assert len(result["operator"]) == 1 and "Capture refused" in result["operator"][0]
    assert not (tmp_path / "take").exists()
