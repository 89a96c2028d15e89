"""Export Take BVH and FBX in real bpy: the files read back agree with the action's keys."""

import numpy as np
from support import ASSETS, run_bpy

from pipeline.core.rotations import quaternion_to_matrix
from pipeline.motion import armature_pose as ap
from pipeline.motion import read_bvh

# An armature keyed with 40 frames of the CMU walk, as the panel's Import Acclaim makes it.
KEYED = f"""
import numpy as np
from pathlib import Path
import blender_addon
from pipeline.motion.acclaim import read_amc, read_asf, write_amc
blender_addon.register()
bpy.ops.wm.read_factory_settings(use_empty=True)
skel = read_asf({str(ASSETS / "cmu" / "02.asf")!r})
TMP = Path(__import__("sys").argv[1])
write_amc(read_amc({str(ASSETS / "cmu" / "02_01.amc")!r}, skel).select(np.arange(100, 140)), skel, TMP / "walk.amc")
bpy.ops.import_anim.acclaim(filepath=str(TMP / "walk.amc"), asf_filepath={str(ASSETS / "cmu" / "02.asf")!r}, fps=60)
arm = bpy.context.active_object
"""


def test_bvh_export_reads_back_onto_the_actions_keys(tmp_path):
    result = run_bpy(
        KEYED
        + """
r = bpy.ops.export_anim.mocap_bvh(filepath=str(TMP / "take.bvh"))
keys, rest = {}, {}
for pb in arm.pose.bones:
    rest[pb.name] = [list(row) for row in pb.bone.matrix_local.to_3x3()]
    keys[pb.name] = []
    for f in range(1, 41):
        bpy.context.scene.frame_set(f)
        keys[pb.name].append(list(pb.rotation_quaternion))
emit({"result": list(r), "keys": keys, "rest": rest})
""",
        args=[tmp_path],
    )
    assert result["result"] == ["FINISHED"]
    bvh = read_bvh(tmp_path / "take.bvh")
    assert bvh.n_frames == 40 and abs(bvh.frame_time - 1 / 60) < 1e-6
    assert set(bvh.names) == set(result["keys"])
    worst = 0.0
    A = ap.ASF_TO_BLENDER
    for name, keyed in result["keys"].items():
        B = np.array(result["rest"][name])
        # a BVH joint rotation L (ASF space, parent-relative) is the pose bone's B⁻¹·A·L·Aᵀ·B
        expected = np.linalg.inv(B) @ A @ bvh.local_rotations(name) @ A.T @ B
        got = quaternion_to_matrix(np.array(keyed))
        cos = np.clip((np.trace(np.swapaxes(expected, 1, 2) @ got, axis1=1, axis2=2) - 1) / 2, -1, 1)
        worst = max(worst, float(np.degrees(np.arccos(cos)).max()))
    assert worst < 0.01, worst
    root = bvh.positions("root")
    assert np.ptp(root[:, 2]) > 0.1  # the walk moves forwards: the root channels are there


def test_bvh_export_never_replaces_a_file_unless_the_browser_chose_it(tmp_path):
    (tmp_path / "take.bvh").write_text("my BVH")
    result = run_bpy(
        KEYED
        + """
messages = []
try:
    bpy.ops.export_anim.mocap_bvh(filepath=str(TMP / "take.bvh"))
except RuntimeError as exc:
    messages.append(str(exc))
kept = (TMP / "take.bvh").read_text()
r = bpy.ops.export_anim.mocap_bvh(filepath=str(TMP / "take.bvh"), replace_existing=True)
bpy.ops.object.armature_add()
try:
    bpy.ops.export_anim.mocap_bvh(filepath=str(TMP / "other.bvh"))
except RuntimeError as exc:
    messages.append(str(exc))
emit({"messages": messages, "kept": kept, "replaced": list(r)})
""",
        args=[tmp_path],
    )
    refused, no_take = result["messages"]
    assert "take.bvh exists" in refused and "file browser" in refused and result["kept"] == "my BVH"
    assert result["replaced"] == ["FINISHED"] and (tmp_path / "take.bvh").read_text().startswith("HIERARCHY")
    assert "has no take" in no_take and not (tmp_path / "other.bvh").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["take.bvh", "walk.amc"]


def test_fbx_export_imports_back_with_the_same_bone_rotations(tmp_path):
    result = run_bpy(
        KEYED
        + """
def world(obj, frame, names):
    bpy.context.scene.frame_set(frame)
    return {n: [list(row) for row in (obj.matrix_world @ obj.pose.bones[n].matrix)] for n in names}

names = ["lfemur", "rhumerus", "thorax", "root"]
r = bpy.ops.export_scene.mocap_fbx(filepath=str(TMP / "take.fbx"))
before = {f: world(arm, f, names) for f in (1, 25)}
selected = [o.name for o in bpy.context.selected_objects]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.fbx(filepath=str(TMP / "take.fbx"), anim_offset=0)
imported = next(o for o in bpy.data.objects if o.type == "ARMATURE")
after = {f: world(imported, f, names) for f in (1, 25)}
emit({"result": list(r), "before": before, "after": after, "selected": selected,
      "range": list(imported.animation_data.action.frame_range)})
""",
        args=[tmp_path],
    )
    assert result["result"] == ["FINISHED"] and result["selected"] == ["walk"]
    assert result["range"] == [1.0, 40.0]
    for frame in ("1", "25"):
        for name, matrix in result["before"][frame].items():
            a, b = np.array(matrix), np.array(result["after"][frame][name])
            assert np.abs(a[:3, 3] - b[:3, 3]).max() < 1e-3, (frame, name)  # the bone's head, metres
            # its axes (the importer may scale them): the rotation agrees within 0.1°
            ra = a[:3, :3] / np.linalg.norm(a[:3, :3], axis=0)
            rb = b[:3, :3] / np.linalg.norm(b[:3, :3], axis=0)
            cos = np.clip((np.trace(ra.T @ rb) - 1) / 2, -1, 1)
            assert np.degrees(np.arccos(cos)) < 0.1, (frame, name)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["take.fbx", "walk.amc"]
