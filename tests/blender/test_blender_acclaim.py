"""Acclaim import/export in real Blender (each test one bpy child process).

Joint positions are compared with pipeline FK mapped to Blender axes (x, −z, y): the
evaluated pose-bone heads/tails after ``frame_set`` must agree with FK to 1 mm, and an
export round trip must reproduce FK to 0.1 mm.
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from support import ASSETS, run_bpy
from support.motions import SYNTHETIC_ASF, random_motion, random_motion_text, scrambled_skeleton_text

from pipeline.motion import acclaim, kinematics

CMU = ASSETS / "cmu"
BUNDLED_TAKES = ["02_01.amc", "backflip.amc", "charleston1.amc", "pirouette.amc"]

# Prepended to every child script: register the add-on, and measure Blender joints vs FK.
CHILD = """
import sys
import numpy as np
import blender_addon
from blender_addon import acclaim_blender as ab
from pipeline.motion import acclaim, kinematics, armature_pose as ap
blender_addon.register()
ARGS = sys.argv[1:]

def joint_error(obj, skeleton, motion, indices, frame_start=1, global_scale=1.0):
    '''Max distance (m) between evaluated bone heads/tails and FK, over ``indices``.'''
    pose = kinematics.forward_kinematics(skeleton, motion, scale=skeleton.scale * global_scale)
    real = np.linalg.norm(pose.ends[0] - pose.starts[0], axis=1) > 0
    worst = 0.0
    for f in indices:
        bpy.context.scene.frame_set(int(frame_start + f))
        for j, name in enumerate(pose.names):
            pb = obj.pose.bones[name]
            head = np.array(obj.matrix_world @ pb.head)
            worst = max(worst, np.abs(head - ap.ASF_TO_BLENDER @ pose.starts[f, j]).max())
            if real[j]:
                tail = np.array(obj.matrix_world @ pb.tail)
                worst = max(worst, np.abs(tail - ap.ASF_TO_BLENDER @ pose.ends[f, j]).max())
    return float(worst)
"""


def _synthetic_take(directory, seed, n_frames=30, extra_dof=""):
    directory.mkdir(parents=True, exist_ok=True)
    asf = directory / "synthetic.asf"
    text = SYNTHETIC_ASF.format(length_unit=0.45)
    asf.write_text(text.replace("dof tx rz ty ry", "dof tx rz ty ry" + extra_dof))
    skeleton = acclaim.read_asf(asf)
    motion = random_motion(skeleton, n_frames, seed=seed)
    amc = directory / "synthetic.amc"
    acclaim.write_amc(motion, skeleton, amc, degrees=False)
    return amc


def _positions(amc):
    skeleton, motion = acclaim.load_motion(amc)
    pose = kinematics.forward_kinematics(skeleton, motion)
    return skeleton, motion, pose


def _assert_same_motion(original, exported, tol=1e-4):
    skel_a, motion_a, pose_a = _positions(original)
    skel_b, motion_b, pose_b = _positions(exported)
    assert pose_b.names == pose_a.names
    assert {n: b.dofs for n, b in skel_b.bones.items()} == {n: b.dofs for n, b in skel_a.bones.items()}
    np.testing.assert_array_equal(motion_b.frame_ids, motion_a.frame_ids)
    assert np.abs(pose_b.starts - pose_a.starts).max() < tol
    assert np.abs(pose_b.ends - pose_a.ends).max() < tol
    for name, bone in skel_a.bones.items():
        if "l" in bone.dofs:
            i = bone.dofs.index("l")
            np.testing.assert_allclose(motion_b.channels[name][:, i], motion_a.channels[name][:, i], atol=1e-5)


def test_imported_armature_follows_pipeline_fk(tmp_path):
    synthetic = _synthetic_take(tmp_path / "syn", seed=4)
    result = run_bpy(
        CHILD
        + """
scene = bpy.context.scene
amc = ARGS[0]
assert bpy.ops.import_anim.acclaim(filepath=amc, frame_start=10, fps=60) == {"FINISHED"}
obj = bpy.context.active_object
skeleton, motion = acclaim.load_motion(amc)
out = {"cmu_error": joint_error(obj, skeleton, motion, [0, 57, 200, motion.n_frames - 1], 10)}
bag = ab._action_fcurves(obj)
out["keys"] = sorted({len(fc.keyframe_points) for fc in bag.values()})
out["first_key"] = min(fc.keyframe_points[0].co[0] for fc in bag.values())
out["interpolation"] = sorted({kp.interpolation for fc in bag.values() for kp in fc.keyframe_points})
out["modes"] = sorted({pb.rotation_mode for pb in obj.pose.bones})
out["bones"] = sorted(b.name for b in obj.data.bones)
out["asf_names"] = sorted(["root", *skeleton.bones])
out["fps"] = scene.render.fps / scene.render.fps_base
out["range"] = [scene.frame_start, scene.frame_end]
out["n_frames"] = motion.n_frames
out["has_asf_text"] = "acclaim_asf" in obj.data

assert bpy.ops.import_anim.acclaim(filepath=ARGS[1], global_scale=2.0) == {"FINISHED"}
obj = bpy.context.active_object
skeleton, motion = acclaim.load_motion(ARGS[1])
out["synthetic_error"] = joint_error(obj, skeleton, motion, range(motion.n_frames), 1, 2.0)
emit(out)
""",
        args=[CMU / "02_01.amc", synthetic],
    )
    assert result["cmu_error"] < 1e-3
    assert result["synthetic_error"] < 1e-3
    assert result["keys"] == [result["n_frames"]]  # one key per AMC frame on every curve
    assert result["first_key"] == 10
    assert result["interpolation"] == ["LINEAR"]
    assert result["modes"] == ["QUATERNION"]
    assert result["bones"] == result["asf_names"]
    assert result["fps"] == pytest.approx(60)
    assert result["range"] == [10, 10 + result["n_frames"] - 1]
    assert result["has_asf_text"]


def test_asf_alone_gives_the_rest_pose():
    result = run_bpy(
        CHILD
        + """
skeleton = acclaim.read_asf(ARGS[0])
assert bpy.ops.import_anim.acclaim(filepath=ARGS[0]) == {"FINISHED"}
obj = bpy.context.active_object
stored = ab.stored_skeleton(obj)
emit({
    "error": joint_error(obj, skeleton, ap.rest_motion(skeleton), [0], frame_start=0),
    "animated": bool(obj.animation_data and obj.animation_data.action),
    "stored_same": [(n, b.dofs, np.round(b.limits, 9).tolist(), b.length)
                    for n, b in stored.bones.items()]
                   == [(n, b.dofs, np.round(b.limits, 9).tolist(), b.length)
                       for n, b in skeleton.bones.items()],
    "head_z": obj.pose.bones["head"].tail.z,
    "toe_z": obj.pose.bones["ltoes"].tail.z,
    "forward": obj.pose.bones["ltoes"].tail.y,
})
""",
        args=[CMU / "12.asf"],
    )
    assert result["error"] < 1e-6
    assert not result["animated"]
    assert result["stored_same"]
    # Z is up (the root sits at the pelvis) and the body is metres tall.
    assert result["head_z"] > 0 > result["toe_z"]
    assert 1.4 < result["head_z"] - result["toe_z"] < 2.0
    assert result["forward"] < 0  # ASF +z (the CMU front) is Blender −y


def test_limits_become_limit_rotation_constraints():
    result = run_bpy(
        CHILD
        + """
from pipeline.core.rotations import euler_to_matrix, matrix_to_euler
assert bpy.ops.import_anim.acclaim(filepath=ARGS[0], use_limits=True) == {"FINISHED"}
obj = bpy.context.active_object
skeleton = ab.stored_skeleton(obj)
rest = ab.rest_from_armature(obj, skeleton)
constrained = sorted(pb.name for pb in obj.pose.bones
                     if any(c.type == "LIMIT_ROTATION" for c in pb.constraints))
c = obj.pose.bones["lfemur"].constraints[0]
ranges = sorted([round(c.max_x - c.min_x, 5), round(c.max_y - c.min_y, 5), round(c.max_z - c.min_z, 5)])

def evaluated_channels(name, values):
    '''Pose the bone with ASF channel values, evaluate, read the channels back.'''
    j = rest.index(name)
    bone = skeleton.bones[name]
    axis = kinematics.axis_matrix(skeleton, name)
    local = axis @ euler_to_matrix(values, bone.rotation_order) @ axis.T
    quat, _ = ap.pose_from_local(rest, np.tile(local, (1, len(rest.names), 1, 1)), np.zeros((1, 3)))
    pb = obj.pose.bones[name]
    pb.rotation_quaternion = quat[0, j]
    bpy.context.view_layer.update()
    p = rest.index(rest.parents[j])
    parent = np.array(obj.pose.bones[rest.parents[j]].matrix)[:3, :3]
    basis = np.linalg.inv(parent @ rest.matrices[p].T @ rest.matrices[j]) @ np.array(pb.matrix)[:3, :3]
    back = ap._from_bone(rest.matrices[j:j + 1], basis[None, None])[0, 0]
    pb.rotation_quaternion = (1, 0, 0, 0)
    return matrix_to_euler(axis.T @ back @ axis, bone.rotation_order).tolist()

lo, hi = np.array(skeleton.bones["lfemur"].limits).T
inside = (lo + hi) / 2
outside = inside.copy()
outside[0] = hi[0] + 0.4  # past the rx maximum
knee_lo = float(skeleton.bones["ltibia"].limits[0][0])
emit({
    "constrained": constrained,
    "expected": sorted(n for n, b in skeleton.bones.items() if b.limits or len(b.dofs) < 3),
    "space": c.owner_space,
    "ranges": ranges,
    "asf_ranges": sorted(np.round(hi - lo, 5).tolist()),
    "inside": [evaluated_channels("lfemur", inside), inside.tolist()],
    "outside": [evaluated_channels("lfemur", outside), [hi[0], inside[1], inside[2]]],
    "hinge": evaluated_channels("ltibia", np.array([knee_lo - 0.3])) + [knee_lo],
})
""",
        args=[CMU / "02.asf"],
    )
    assert result["constrained"] == result["expected"]
    assert result["space"] == "LOCAL"
    assert result["ranges"] == pytest.approx(result["asf_ranges"], abs=1e-4)
    got, want = result["inside"]
    np.testing.assert_allclose(got, want, atol=1e-4)  # within limits: untouched
    got, want = result["outside"]
    np.testing.assert_allclose(got, want, atol=1e-3)  # past a limit: clamped to it
    assert result["hinge"][0] == pytest.approx(result["hinge"][1], abs=1e-3)


def test_export_round_trip_of_bundled_takes(tmp_path):
    out = tmp_path / "out"
    settings = {
        "02_01.amc": (1.0, 1),
        "backflip.amc": (0.5, 5),
        "charleston1.amc": (1.0, 1),
        "pirouette.amc": (3.0, -20),
    }
    run_bpy(
        CHILD
        + """
import json
from pathlib import Path
src, out = Path(ARGS[0]), Path(ARGS[1])
for name, (scale, start) in json.loads(ARGS[2]).items():
    assert bpy.ops.import_anim.acclaim(filepath=str(src / name), global_scale=scale,
                                       frame_start=start) == {"FINISHED"}
    assert bpy.ops.export_anim.acclaim(filepath=str(out / name)) == {"FINISHED"}
    # … and the export, imported and exported again
    assert bpy.ops.import_anim.acclaim(filepath=str(out / name)) == {"FINISHED"}
    assert bpy.ops.export_anim.acclaim(filepath=str(out / ("again_" + name))) == {"FINISHED"}
emit(True)
""",
        args=[CMU, out, __import__("json").dumps(settings)],
    )
    for name in BUNDLED_TAKES:
        assert (out / name).with_suffix(".asf").is_file()
        _assert_same_motion(CMU / name, out / name)
        _assert_same_motion(CMU / name, out / ("again_" + name))


def test_export_round_trip_of_synthetic_skeletons(tmp_path):
    takes = [
        _synthetic_take(tmp_path / "a", seed=11, extra_dof=" l"),
        _synthetic_take(tmp_path / "b", seed=12, n_frames=5),
    ]
    # The CMU hierarchy with random joint axes and orders, dof order shuffled, radians.
    scrambled = tmp_path / "c"
    scrambled.mkdir()
    asf_text = scrambled_skeleton_text(CMU / "02.asf", seed=7, radians=True)
    (scrambled / "scrambled.asf").write_text(asf_text)
    (scrambled / "scrambled.amc").write_text(random_motion_text(asf_text, 40, seed=3, radians=True, first_frame=7))
    takes.append(scrambled / "scrambled.amc")
    out = tmp_path / "out"
    run_bpy(
        CHILD
        + """
from pathlib import Path
out = Path(ARGS[0])
for n, amc in enumerate(ARGS[1:]):
    assert bpy.ops.import_anim.acclaim(filepath=amc) == {"FINISHED"}
    assert bpy.ops.export_anim.acclaim(filepath=str(out / f"{n}.amc"), use_degrees=n % 2 == 0) == {"FINISHED"}
emit(True)
""",
        args=[out, *takes],
    )
    for n, amc in enumerate(takes):
        _assert_same_motion(amc, out / f"{n}.amc")


def test_export_reads_user_keyed_poses_in_any_rotation_mode(tmp_path):
    result = run_bpy(
        CHILD
        + """
from mathutils import Euler, Quaternion
assert bpy.ops.import_anim.acclaim(filepath=ARGS[0]) == {"FINISHED"}
obj = bpy.context.active_object
bones = obj.pose.bones
bones["lhumerus"].rotation_mode = "ZXY"
bones["lfemur"].rotation_mode = "AXIS_ANGLE"
bones["lfemur"].rotation_axis_angle = (0.7, 0.3, -0.2, 0.9)  # static: no keys
bones["upperback"].rotation_quaternion = Quaternion((0.9, 0.1, 0.3, -0.2)).normalized()
for frame, angles, shift in ((1, (0.3, -0.5, 1.1), (0.0, 0.0, 0.0)), (11, (-0.8, 0.4, 0.2), (0.3, -0.1, 0.2))):
    bones["lhumerus"].rotation_euler = Euler(angles, "ZXY")
    bones["lhumerus"].keyframe_insert("rotation_euler", frame=frame)
    bones["root"].location = shift
    bones["root"].keyframe_insert("location", frame=frame)
assert bpy.ops.export_anim.acclaim(filepath=ARGS[1]) == {"FINISHED"}
skeleton, motion = acclaim.load_motion(ARGS[1])
emit({"frames": motion.frame_ids.tolist(),
      "error": joint_error(obj, skeleton, motion, [0, 5, 7, 10], frame_start=1)})
""",
        args=[CMU / "02.asf", tmp_path / "edited.amc"],
    )
    assert result["frames"] == list(range(1, 12))
    assert result["error"] < 1e-4


def test_bad_files_are_operator_errors_not_crashes(tmp_path):
    bad_asf = tmp_path / "bad.asf"
    bad_asf.write_text(":version 1.10\n:root\n  order TX TY TZ\n")
    take = tmp_path / "take"
    take.mkdir()
    shutil.copy(CMU / "02.asf", take / "take.asf")
    (take / "take.amc").write_text(":FULLY-SPECIFIED\n:DEGREES\n1\nroot 0 0 0\n")
    orphan = tmp_path / "orphan"
    orphan.mkdir()
    (orphan / "lonely.amc").write_text("1\nroot 0 0 0 0 0 0\n")
    result = run_bpy(
        CHILD
        + """
def attempt(op, **kwargs):
    before = len(bpy.data.objects)
    try:
        return {"result": sorted(op(**kwargs)), "created": len(bpy.data.objects) - before}
    except RuntimeError as exc:
        return {"error": str(exc), "created": len(bpy.data.objects) - before}

out = {name: attempt(bpy.ops.import_anim.acclaim, filepath=path) for name, path in
       zip(["asf", "amc", "orphan", "missing", "binary"], ARGS[:5])}
bpy.ops.object.armature_add()
out["export"] = attempt(bpy.ops.export_anim.acclaim, filepath=ARGS[5])
out["menus"] = [blender_addon.ops_acclaim.menu_import in bpy.types.TOPBAR_MT_file_import._dyn_ui_initialize(),
                blender_addon.ops_acclaim.menu_export in bpy.types.TOPBAR_MT_file_export._dyn_ui_initialize()]
emit(out)
""",
        args=[
            bad_asf,
            take / "take.amc",
            orphan / "lonely.amc",
            tmp_path / "nothing.amc",
            _binary(tmp_path),
            tmp_path / "x.amc",
        ],
    )
    for key, needle in [
        ("asf", "bad.asf: missing section :bonedata"),
        ("amc", "take.amc:4: bone 'root' has 3 values"),
        ("orphan", "no ASF skeleton found"),
        ("missing", "nothing.amc: no such file"),
        ("binary", "binary.amc"),
        ("export", "was not built from an ASF skeleton"),
    ]:
        entry = result[key]
        assert "error" in entry, (key, entry)
        assert needle in entry["error"], (key, entry["error"])
        assert "Traceback" not in entry["error"]
        assert entry["created"] == 0
    assert result["menus"] == [True, True]


def _binary(tmp_path):
    path = tmp_path / "binary.amc"
    path.write_bytes(bytes(range(256)) * 4)
    shutil.copy(CMU / "02.asf", tmp_path / "binary.asf")
    return path
