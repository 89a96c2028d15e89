"""The extension zip in a Blender that has nothing else: built with its wheels, installed by
Blender's own extension operator, then Add Calibrated Cameras, Build Actor and Capture.

"Stock Blender" here is a fresh virtual environment holding only the bpy module and what
bpy itself depends on (numpy among them, as Blender ships numpy), linked from this
environment: SciPy, scikit-learn and OpenCV can come from the extension's wheels only.
The Blender user folders live in the test's temporary HOME.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import textwrap
import zipfile

import numpy as np
from support import ASSETS, REPO, RESULT_MARK, linked_venv

from pipeline.cameras.calibration import load_calibration

CALIB = ASSETS / "calib" / "pose2sim_Calib_scene.toml"
WHEEL_CACHE = REPO / "build" / "wheels"  # downloaded once, reused (gitignored)


def run_stock(python, home, script, timeout=900):
    """``script`` in the bpy-only interpreter with the user folders in ``home``; the
    value it ``emit``s."""
    code = (
        "import json, sys\nimport bpy\n"
        f"def emit(value):\n    print({RESULT_MARK!r} + json.dumps(value), flush=True)\n" + textwrap.dedent(script)
    )
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "BLENDER_"))}
    env.update(HOME=str(home), BLENDER_USER_RESOURCES=str(home / "blender"), PYTHONDONTWRITEBYTECODE="1")
    proc = subprocess.run([str(python), "-c", code], cwd=home, env=env, capture_output=True, text=True, timeout=timeout)
    results = [ln[len(RESULT_MARK) :] for ln in proc.stdout.splitlines() if ln.startswith(RESULT_MARK)]
    assert proc.returncode == 0 and results, f"--- stdout\n{proc.stdout[-5000:]}\n--- stderr\n{proc.stderr[-5000:]}"
    return json.loads(results[-1])


_SESSION = """
import importlib.util, os, subprocess
from pathlib import Path
outside = [m for m in ("scipy", "sklearn", "cv2", "skimage") if importlib.util.find_spec(m)]
assert not outside, f"importable without the extension: {outside}"

bpy.ops.extensions.package_install_files(filepath=ZIP, repo="user_default", enable_on_install=True)
ext = sys.modules["bl_ext.user_default.silhouette_mocap.blender_addon"]
child = sys.modules["bl_ext.user_default.silhouette_mocap.blender_addon.child_process"]
out = {"root": str(child.package_root()), "wheels": child.wheels_site_packages()}

for o in list(bpy.data.objects):  # the start-up scene's cube, light and camera
    bpy.data.objects.remove(o)
scene = bpy.context.scene
assert bpy.ops.mocap.add_calibrated_cameras(filepath=CALIB) == {"FINISHED"}
out["cameras"] = {o.name: list(o.matrix_world.translation) for o in scene.objects if o.type == "CAMERA"}
out["lens"] = [o.data.lens for o in scene.objects if o.type == "CAMERA"]
out["resolution"] = [scene.render.resolution_x, scene.render.resolution_y]

bpy.ops.wm.obj_import(filepath=MESH)  # +Y up in the file, Blender's default for OBJ
body = bpy.context.active_object
bpy.context.view_layer.objects.active = body
out["build"] = list(bpy.ops.mocap.build_actor(directory=str(Path(WORK) / "actor"), asf_path=""))
rig = bpy.context.active_object
def drives(o):
    return any(m.type == "ARMATURE" and m.object == rig for m in o.modifiers)
skinned = [o for o in scene.objects if o.type == "MESH" and drives(o)]
out["rig"] = {"type": rig.type, "bones": len(rig.data.bones), "skinned": [len(o.vertex_groups) for o in skinned]}

# A tiny model of the built actor, trained by the pipeline on Blender's Python and the
# extension's wheels alone, and masks to capture from.
python = sys.executable
env = child.environment(python)
def pipeline(*args):
    proc = subprocess.run([python, "-m", "pipeline", *args], cwd=out["root"], env=env, capture_output=True, text=True)
    assert proc.returncode == 0, env["PYTHONPATH"] + proc.stdout[-2000:] + proc.stderr[-3000:]
pipeline("render", "--actor", str(Path(WORK) / "actor"), "--cameras", CALIB, "--out", str(Path(WORK) / "train"),
         "--frames", "1:200:10", "--motion", WALK, "--scale", "0.0625")
pipeline("train", str(Path(WORK) / "train"), "--out", str(Path(WORK) / "model"), "--k-lle", "8", "--k-gen", "4")
masks = Path(WORK) / "masks"
write = f'''
import cv2
from pathlib import Path
from pipeline.render.dataset import open_dataset
d = open_dataset({str(Path(WORK) / "train")!r})
for cam in d.camera_names:
    (Path({str(masks)!r}) / cam).mkdir(parents=True)
    for fid, mask in list(zip(d.frame_ids, d.masks(cam)))[:6]:
        cv2.imwrite(str(Path({str(masks)!r}) / cam / f"{{int(fid):05d}}.png"), mask)
'''
assert subprocess.run([python, "-c", write], cwd=out["root"], env=env).returncode == 0
# The person segmenter's model (inside mediapipe's wheel) and the scan's packages load too.
others = '''
import numpy as np, skimage.measure, fast_simplification
from pipeline.capture.person_segmentation import PersonSegmenter
print(PersonSegmenter().probability("cam", np.zeros((120, 160, 3), np.uint8)).shape)
'''
proc = subprocess.run([python, "-c", others], cwd=out["root"], env=env, capture_output=True, text=True)
out["segmenter"] = proc.stdout.strip().splitlines()[-1:] or proc.stderr[-2000:]

for o in list(bpy.context.view_layer.objects.selected):
    o.select_set(False)
bpy.context.view_layer.objects.active = None
out["capture"] = list(bpy.ops.mocap.capture(
    model=str(Path(WORK) / "model"), cameras=CALIB, input_kind="MASKS", input_path=str(masks),
    out=str(Path(WORK) / "take"), refine=True, refine_passes=1, refine_search=False))
take = bpy.context.active_object
from bpy_extras import anim_utils
bag = anim_utils.action_get_channelbag_for_slot(take.animation_data.action, take.animation_data.action_slot)
out["take"] = {"type": take.type, "action": take.animation_data.action.name,
               "keys": sorted({int(k.co[0]) for fc in bag.fcurves for k in fc.keyframe_points}),
               "curves": len(bag.fcurves)}
quality = json.loads((Path(WORK) / "take" / "quality.json").read_text())
out["iou"] = quality["summary"]["iou"]["overall"]
emit(out)
"""


def test_the_zip_installs_and_captures_in_a_blender_with_nothing_else(tmp_path):
    dist = tmp_path / "dist"
    build = subprocess.run(
        [sys.executable, str(REPO / "tools" / "build_extension.py"), "--stage", str(tmp_path / "stage")]
        + ["--cache", str(WHEEL_CACHE), "--out", str(dist)],
        capture_output=True,
        text=True,
        timeout=1200,
    )
    assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-3000:]
    (zip_path,) = dist.glob("silhouette_mocap-*.zip")
    names = zipfile.ZipFile(zip_path).namelist()
    wheels = [n for n in names if n.startswith("wheels/")]
    assert any("scipy-" in n for n in wheels) and any("opencv_python_headless-" in n for n in wheels)
    assert not any(re.search(r"/(numpy|opencv_contrib_python)-", n) for n in wheels), wheels
    assert "assets/cmu/02.asf" in names and "assets/cmu/ATTRIBUTION.md" in names

    python = linked_venv(tmp_path / "stock", "bpy")  # bpy, numpy, requests…: nothing else
    home = tmp_path / "home"
    (home / "work").mkdir(parents=True)
    script = _SESSION
    for name, value in {
        "ZIP": zip_path,
        "CALIB": CALIB,
        "MESH": ASSETS / "actors" / "female.obj",
        "WALK": ASSETS / "cmu" / "02_01.amc",
        "WORK": home / "work",
    }.items():
        script = f"{name} = {str(value)!r}\n" + script
    result = run_stock(python, home, script)

    assert result["root"].startswith(str(home / "blender" / "extensions"))
    assert result["wheels"] and result["wheels"][0].startswith(str(home / "blender" / "extensions" / ".local"))
    calib = load_calibration(CALIB)
    assert sorted(result["cameras"]) == sorted(c.name for c in calib)
    for cam in calib:  # each camera where its calibration puts it: centre = -Rᵀt
        assert np.allclose(result["cameras"][cam.name], -cam.R.T @ cam.t, atol=1e-4), cam.name
    assert result["resolution"] == list(calib[0].size) and min(result["lens"]) > 0

    assert result["build"] == ["FINISHED"]
    assert result["rig"]["type"] == "ARMATURE" and result["rig"]["bones"] >= 25
    assert result["rig"]["skinned"] and result["rig"]["skinned"][0] >= 25

    assert result["segmenter"] == ["(120, 160)"], result["segmenter"]
    assert result["capture"] == ["FINISHED"]
    take = result["take"]
    assert take["type"] == "ARMATURE" and take["action"] == "take" and take["curves"] > 50
    assert len(take["keys"]) == 6, take["keys"]
    # the refined actor covers the silhouettes it was captured from (0.84 when written)
    assert result["iou"] > 0.6, result["iou"]
