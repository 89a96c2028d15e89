import cv2
import numpy as np
import pytest
from support import ASSETS, run_bpy

from pipeline.cameras.calibration import load_calibration, save_calibration
from pipeline.cameras.camera import Camera

BUNDLED = ASSETS / "calib" / "pose2sim_Calib_scene.toml"

# In the child: import a calibration with the operator, then for every camera compare
# Blender's own projection (world_to_camera_view at that camera's resolution) with
# OpenCV's pinhole projection over a grid of world points filling the whole image.
_PROJECTION_CHECK = """
import sys
import numpy as np
from bpy_extras.object_utils import world_to_camera_view
from mathutils import Vector
import blender_addon
from blender_addon import cameras_blender
from pipeline.cameras.calibration import load_calibration
bpy.ops.wm.read_factory_settings(use_empty=True)
blender_addon.register()
path, exported = sys.argv[1], sys.argv[2]
scene = bpy.context.scene
assert bpy.ops.mocap.add_calibrated_cameras(filepath=path) == {"FINISHED"}
cams = load_calibration(path)
objs = cameras_blender.scene_cameras(scene)
rng = np.random.default_rng(0)
out = {"names": [o.name for o in objs], "err": [], "res": []}
for cam, obj in zip(cams, objs):
    cameras_blender.use_camera(scene, obj)
    w, h = cam.size
    out["res"].append([scene.render.resolution_x, scene.render.resolution_y])
    # Pixel centres from corner to corner (and a little beyond), at random depths.
    u, v = np.meshgrid(np.linspace(-0.5, w - 0.5, 23), np.linspace(-0.5, h - 0.5, 31))
    px = np.stack([u.ravel(), v.ravel()], 1)
    xy = (px - cam.K[[0, 1], [2, 2]]) / cam.K[[0, 1], [0, 1]]
    depth = rng.uniform(0.5, 20.0, len(px))
    pc = np.concatenate([xy, np.ones((len(px), 1))], 1) * depth[:, None]
    world = (pc - cam.t) @ cam.R
    ref = cam.undistorted().project(world)
    got = []
    for p in world:
        ndc = world_to_camera_view(scene, obj, Vector(p))
        got.append([ndc.x * w - 0.5, (1.0 - ndc.y) * h - 0.5])
    out["err"].append(float(np.abs(np.array(got) - ref).max()))
    out["span"] = [float(ref[:, 0].min()), float(ref[:, 0].max())]
assert bpy.ops.mocap.export_calibrated_cameras(filepath=exported) == {"FINISHED"}
emit(out)
"""


def _check_rig(path, tmp_path):
    exported = tmp_path / "exported_Calib.toml"
    result = run_bpy(_PROJECTION_CHECK, args=[path, exported])
    original = load_calibration(path)
    assert [list(c.size) for c in original] == result["res"]
    assert max(result["err"]) <= 0.5, result["err"]
    # Far tighter than the spec in practice: only float32 rounding in Blender is left.
    assert max(result["err"]) < 0.05, result["err"]
    back = load_calibration(exported)
    assert [c.name for c in back] == [c.name for c in original]
    for a, b in zip(original, back):
        assert a.allclose(b, atol=1e-9), (a, b)


@pytest.mark.bpy
def test_bundled_rig_projects_like_opencv_in_blender(tmp_path):
    _check_rig(BUNDLED, tmp_path)


@pytest.mark.bpy
def test_qualisys_export_projects_like_opencv_in_blender(tmp_path):
    _check_rig(ASSETS / "calib" / "pose2sim_Calib.qca.txt", tmp_path)


@pytest.mark.bpy
def test_random_rig_projects_like_opencv_in_blender(tmp_path):
    rng = np.random.default_rng(42)
    cams = []
    for i, (w, h) in enumerate([(640, 480), (480, 640), (1920, 1080), (1088, 1920), (333, 517)]):
        fy = rng.uniform(0.5, 2.0) * max(w, h)
        fx = fy * rng.uniform(0.75, 1.35)  # non-square pixels
        K = [[fx, 0, w * rng.uniform(0.3, 0.7)], [0, fy, h * rng.uniform(0.3, 0.7)], [0, 0, 1]]
        R = cv2.Rodrigues(rng.normal(size=3))[0]
        cams.append(Camera(f"cam{i}", (w, h), K, rng.normal(0, 0.05, 5), R, rng.normal(size=3)))
    path = tmp_path / "random_Calib.toml"
    save_calibration(path, cams)
    _check_rig(path, tmp_path)


@pytest.mark.bpy
def test_moved_camera_exports_its_new_pose_and_blender_cameras_are_left_out(tmp_path):
    out = tmp_path / "moved.json"
    result = run_bpy(
        """
import sys
import numpy as np
import blender_addon
from blender_addon import cameras_blender
blender_addon.register()
scene = bpy.context.scene
bpy.ops.mocap.add_calibrated_cameras(filepath=sys.argv[1])
obj = cameras_blender.scene_cameras(scene)[0]
obj.location.z += 0.25
bpy.context.view_layer.update()
# the factory-startup camera has no calibration: it is not one of the rig's
assert bpy.ops.mocap.export_calibrated_cameras(filepath=sys.argv[2]) == {"FINISHED"}
try:
    bpy.ops.mocap.add_calibrated_cameras(filepath=sys.argv[3])
    bad = "accepted"
except RuntimeError as exc:  # an operator that reports an error raises in scripts
    bad = str(exc)
emit({"bad": bad, "n_cameras": len(cameras_blender.scene_cameras(scene)),
      "default": [o.name for o in scene.objects if o.type == "CAMERA" and "mocap_calibration" not in o]})
""",
        args=[BUNDLED, out, tmp_path / "missing.toml"],
    )
    assert "missing.toml" in result["bad"] and "no such file" in result["bad"]
    assert result["n_cameras"] == 5 and result["default"] == ["Camera"]
    original = load_calibration(BUNDLED)
    back = load_calibration(out)
    assert [c.name for c in back] == [c.name for c in original]
    np.testing.assert_allclose(back[0].centre, original[0].centre + [0, 0, 0.25], atol=1e-5)
    np.testing.assert_allclose(back[0].R, original[0].R, atol=1e-6)
    np.testing.assert_allclose(back[0].K, original[0].K)
    assert back[1].allclose(original[1], atol=1e-9)


@pytest.mark.bpy
def test_a_scene_with_only_blenders_cameras_has_nothing_to_export(tmp_path):
    result = run_bpy(
        """
import sys
import blender_addon
blender_addon.register()
try:
    bpy.ops.mocap.export_calibrated_cameras(filepath=sys.argv[1])
    emit({"raised": False})
except RuntimeError as exc:
    emit({"raised": True, "message": str(exc)})
""",
        args=[tmp_path / "none.toml"],
    )
    assert result["raised"] and "no calibrated cameras to export" in result["message"]
    assert "Add Calibrated Cameras" in result["message"]
    assert not (tmp_path / "none.toml").exists()


@pytest.mark.bpy
def test_cameras_added_again_are_updated_in_place(tmp_path):
    # the same rig recalibrated: one camera moved, another with a longer lens
    cams = load_calibration(BUNDLED)
    moved = cams[0].replace(t=cams[0].t + cams[0].R @ np.array([0.0, 0.0, -0.3]))
    K = cams[2].K.copy()
    K[0, 0] *= 1.1
    K[1, 1] *= 1.1
    again = [moved, cams[1], cams[2].replace(K=K), cams[3]]
    recalibrated = tmp_path / "again_Calib.toml"
    save_calibration(recalibrated, again)
    exported = tmp_path / "exported.json"
    result = run_bpy(
        """
import sys
import blender_addon
blender_addon.register()
scene = bpy.context.scene
calibrated = lambda: {o.name: o.as_pointer() for o in scene.objects if "mocap_calibration" in o}
bpy.ops.mocap.add_calibrated_cameras(filepath=sys.argv[1])
first = calibrated()
lens = bpy.data.objects[sys.argv[4]].data.lens
bpy.ops.mocap.add_calibrated_cameras(filepath=sys.argv[2])
second = calibrated()
assert bpy.ops.mocap.export_calibrated_cameras(filepath=sys.argv[3]) == {"FINISHED"}
emit({"first": first, "second": second, "lens": [lens, bpy.data.objects[sys.argv[4]].data.lens],
      "cameras": len([o for o in bpy.data.objects if o.type == "CAMERA"]),
      "collections": len(bpy.data.collections)})
""",
        args=[BUNDLED, recalibrated, exported, cams[2].name],
    )
    assert result["first"] == result["second"] and len(result["second"]) == 4
    assert result["cameras"] == 5  # the four calibrated and Blender's own
    assert result["collections"] == 2  # the factory "Collection" and one for the rig
    assert result["lens"][1] == pytest.approx(result["lens"][0] * 1.1, rel=1e-5)
    back = load_calibration(exported)
    assert [c.name for c in back] == [c.name for c in again]
    for a, b in zip(again, back):
        assert a.allclose(b, atol=1e-6), (a, b)
