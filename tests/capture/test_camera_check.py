"""A model records the cameras it was trained with, and ``capture`` refuses a calibration
whose cameras moved since (``--force`` goes on, with a warning in quality.json); a model
from before cameras were recorded still loads and captures, unchecked."""

import json
import shutil

import cv2
import numpy as np
from support import ASSETS, assert_refused, run_cli

from pipeline.cameras import TOLERANCES_TEXT, load_calibration
from pipeline.cameras.calibration import save_calibration
from pipeline.learn import open_model
from pipeline.render.dataset import open_dataset

CALIB = ASSETS / "calib" / "pose2sim_Calib_scene.toml"


def _ok(proc):
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    return proc


def _write_masks(dataset, folder, limit=4):
    for cam in dataset.camera_names:
        (folder / cam).mkdir(parents=True)
        for fid, mask in list(zip(dataset.frame_ids, dataset.masks(cam)))[:limit]:
            cv2.imwrite(str(folder / cam / f"{int(fid):05d}.png"), mask)
    return folder


def _calibration_with(path, index, shift=(0.0, 0.0, 0.0), turn_deg=0.0):
    """The bundled calibration with camera ``index`` moved by ``shift`` (m) and turned
    ``turn_deg`` about its own x axis."""
    cams = load_calibration(CALIB)
    cam = cams[index]
    R = cv2.Rodrigues(np.array([np.radians(turn_deg), 0.0, 0.0]))[0] @ cam.R
    cams[index] = cam.replace(R=R, t=-R @ (cam.centre + np.asarray(shift)))
    save_calibration(path, cams)
    return path, cam.name


def _capture(model, calib, masks, out, *extra):
    return run_cli("capture", model, "--cameras", calib, "--masks", masks, "--out", out, "--smooth", "0", *extra)


def test_the_model_records_its_cameras_at_its_image_size(trained):
    model = open_model(trained / "model")
    rendered = {c.name: c for c in open_dataset(trained / "train").cameras()}
    recorded = model.recorded_cameras
    assert [c.name for c in recorded] == model.camera_names
    for cam, size in zip(recorded, model.info["image_sizes"]):
        assert list(cam.size) == list(size)
        assert cam.allclose(rendered[cam.name], atol=1e-12)
    assert json.loads((trained / "model" / "training.json").read_text())["format_version"] == 2


def test_a_moved_camera_is_refused_before_the_footage_is_read(trained, tmp_path):
    calib, name = _calibration_with(tmp_path / "moved_Calib.toml", 2, shift=(0.0, 0.12, 0.0))
    # no footage at all: the refusal comes first
    line = assert_refused(_capture(trained / "model", calib, tmp_path / "none", tmp_path / "take"), repr(name))
    assert "moved 12.0 cm (limit 5 cm)" in line and "--force" in line
    assert not (tmp_path / "take").exists()
    calib, name = _calibration_with(tmp_path / "turned_Calib.toml", 0, turn_deg=3.0)
    line = assert_refused(_capture(trained / "model", calib, tmp_path / "none", tmp_path / "take"), repr(name))
    assert "turned 3.00° (limit 1°)" in line and "moved" not in line
    help_text = " ".join(_ok(run_cli("capture", "--help")).stdout.split())
    assert TOLERANCES_TEXT in help_text


def test_force_captures_and_the_warning_is_in_quality_json(trained, tmp_path):
    calib, name = _calibration_with(tmp_path / "moved_Calib.toml", 1, shift=(0.1, 0.0, 0.0))
    masks = _write_masks(open_dataset(trained / "test"), tmp_path / "masks")
    _ok(_capture(trained / "model", calib, masks, tmp_path / "take", "--force"))
    quality = json.loads((tmp_path / "take" / "quality.json").read_text())
    assert quality["summary"]["frames"] == 4
    check = quality["camera_check"]
    assert check["status"] == "changed"
    moved = {c["camera"]: c["centre_m"] for c in check["cameras"]}
    assert abs(moved.pop(name) - 0.1) < 1e-6 and max(moved.values()) < 1e-6
    warnings = [n for n in quality["notes"] if n.startswith("warning:")]
    assert len(warnings) == 1 and repr(name) in warnings[0] and "--force" in warnings[0]

    _ok(_capture(trained / "model", CALIB, masks, tmp_path / "same"))
    same = json.loads((tmp_path / "same" / "quality.json").read_text())
    assert same["camera_check"]["status"] == "unchanged"
    assert not any(n.startswith("warning:") for n in same["notes"])


def test_a_model_from_before_cameras_were_recorded_loads_and_captures(trained, tmp_path):
    old = tmp_path / "old_model"
    shutil.copytree(trained / "model", old)
    info = json.loads((old / "training.json").read_text())
    del info["calibration"]
    info["format_version"] = 1
    (old / "training.json").write_text(json.dumps(info, indent=2) + "\n")
    assert open_model(old).recorded_cameras is None
    masks = _write_masks(open_dataset(trained / "test"), tmp_path / "masks")
    # not even a moved camera can be told apart: capture goes on and says it did not check
    calib, _ = _calibration_with(tmp_path / "moved_Calib.toml", 1, shift=(0.1, 0.0, 0.0))
    _ok(_capture(old, calib, masks, tmp_path / "take"))
    quality = json.loads((tmp_path / "take" / "quality.json").read_text())
    assert quality["summary"]["frames"] == 4 and quality["camera_check"]["status"] == "not checked"
    assert any("not checked" in n for n in quality["notes"])
    info["format_version"] = 3
    (old / "training.json").write_text(json.dumps(info) + "\n")
    assert_refused(_capture(old, CALIB, masks, tmp_path / "take3"), "training.json", "versions 1 to 2")


def test_datasets_rendered_in_different_calibrations_are_not_trained_together(trained, tmp_path):
    """The same camera names in a rig where one camera stands 10 cm elsewhere: one model
    of both would record the first rig only, so training refuses, naming the camera."""
    calib, name = _calibration_with(tmp_path / "moved.toml", 2, shift=(0.1, 0.0, 0.0))
    args = ["--actor", trained / "actor", "--frames", "1:300:60", "--motion", ASSETS / "cmu" / "02_01.amc"]
    _ok(run_cli("render", *args, "--cameras", calib, "--out", tmp_path / "moved", "--scale", "0.0625"))
    proc = run_cli("train", trained / "train", tmp_path / "moved", "--out", tmp_path / "model", "--k-lle", "12")
    assert_refused(proc, name, "moved 10.0 cm", "different calibrations")
    assert not (tmp_path / "model").exists()
    # the same rig rendered again trains with the first
    _ok(run_cli("render", *args, "--cameras", CALIB, "--out", tmp_path / "same", "--scale", "0.0625"))
    _ok(run_cli("train", trained / "train", tmp_path / "same", "--out", tmp_path / "model", "--k-lle", "12"))
