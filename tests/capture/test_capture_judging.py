"""A capture judged without ground truth: a model trained on three of the rig's cameras
captures a take, and the fourth camera, which the model does not use, scores it in
quality.json by how well the posed actor's silhouette matches the one seen there."""

import json

import cv2
from support import ASSETS, run_cli

from pipeline.render.dataset import open_dataset

CALIB = ASSETS / "calib" / "pose2sim_Calib_scene.toml"


def _ok(proc):
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    return proc


def _write_masks(dataset, folder, reorder=None):
    """The dataset's masks as DIR/<camera>/<frame>.png; ``reorder`` = (camera, frames)
    gives that camera another frame's mask in each frame (a view out of step)."""
    for cam in dataset.camera_names:
        (folder / cam).mkdir(parents=True)
        masks = list(dataset.masks(cam))
        if reorder and reorder[0] == cam:
            masks = [masks[i] for i in reorder[1]]
        for fid, mask in zip(dataset.frame_ids, masks):
            cv2.imwrite(str(folder / cam / f"{int(fid):05d}.png"), mask)


def test_a_camera_the_model_does_not_use_judges_the_capture(trained, tmp_path):
    test = open_dataset(trained / "test")
    cams = test.camera_names
    used, held = cams[:3], cams[3]
    _ok(run_cli("train", trained / "train", "--out", tmp_path / "model3", "--cameras", *used, "--k-lle", "12"))
    assert json.loads((tmp_path / "model3" / "training.json").read_text())["cameras"] == used

    _write_masks(test, tmp_path / "masks")
    n = test.n_frames
    _write_masks(test, tmp_path / "shifted", reorder=(held, [(i + n // 2) % n for i in range(n)]))
    reports = {}
    for name in ("masks", "shifted"):
        take = tmp_path / f"take_{name}"
        _ok(run_cli("capture", tmp_path / "model3", "--cameras", CALIB, "--masks", tmp_path / name, "--out", take))
        reports[name] = json.loads((take / "quality.json").read_text())
        assert sorted(p.name for p in (take / "masks").iterdir()) == sorted(cams)
        overlays = sorted((take / "overlays").glob("*.jpg"))
        assert len(overlays) == 4
        strip = cv2.imread(str(overlays[0]))
        assert strip.shape[0] == test.image_sizes[0][1] * 4  # masks are segmented at 1/4 of the calibrated size

    good = reports["masks"]
    assert good["summary"]["unused_cameras"] == [held]
    iou = good["summary"]["iou"]
    assert set(iou) == {*cams, "overall"}
    # the capture explains the views it used, and a view it never saw nearly as well
    assert min(iou[c] for c in used) > 0.6, iou
    assert iou[held] > 0.5, iou
    frame = good["frames"][3]["cameras"]
    assert frame[held]["used"] is False and 0.0 <= frame[held]["iou"] <= 1.0
    assert all(0.0 <= frame[c]["iou"] <= 1.0 for c in used)
    # the same capture against a held-out view out of step with the take scores worse there
    # (the used views are identical, so the capture is too)
    shifted = reports["shifted"]["summary"]["iou"]
    assert abs(shifted[used[0]] - iou[used[0]]) < 1e-9
    assert shifted[held] < iou[held] - 0.1, (iou[held], shifted[held])


def test_training_on_a_camera_the_dataset_lacks_is_one_clear_line(trained, tmp_path):
    proc = run_cli("train", trained / "train", "--out", tmp_path / "bad", "--cameras", "nosuchcam")
    assert proc.returncode == 2
    assert "nosuchcam" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "bad").exists()
