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


def test_a_camera_with_columns_missing_is_placed_and_its_strip_is_unknown(trained, tmp_path):
    """One camera's footage lacks its first 4 columns. Registered against a picture of the
    room, it is placed back into the calibrated frame; the strip without pixels is unknown,
    so the masks are empty there and the camera still agrees with the capture."""
    import numpy as np

    from pipeline.cameras.calibration import load_calibration, save_calibration

    rig = tmp_path / "quarter.toml"
    save_calibration(rig, [c.scaled(0.25) for c in load_calibration(CALIB)])
    rng = np.random.default_rng(3)
    room = np.full((480, 272, 3), 90, np.uint8)
    for _ in range(80):  # furniture: sharp-edged blocks of colour
        x, y = rng.integers(0, 272), rng.integers(0, 480)
        w, h = rng.integers(8, 60, size=2)
        colour = tuple(int(v) for v in rng.integers(0, 255, 3))
        cv2.rectangle(room, (int(x), int(y)), (int(x + w), int(y + h)), colour, -1)
    cv2.imwrite(str(tmp_path / "room.png"), room)
    _ok(
        run_cli(
            "render", "--actor", trained / "actor", "--cameras", rig, "--out", tmp_path / "rgb",
            "--motion", ASSETS / "cmu" / "02_01.amc", "--frames", "100:160:6", "--scale", "1", "--rgb",
            "--background", tmp_path / "room.png",
        )
    )  # fmt: skip
    data = open_dataset(tmp_path / "rgb")
    cams = data.camera_names
    (tmp_path / "plates").mkdir()
    for cam in cams:
        (tmp_path / "frames" / cam).mkdir(parents=True)
        cv2.imwrite(str(tmp_path / "plates" / f"{cam}.png"), room)
        for fid, image in zip(data.frame_ids, data.rgb(cam)):
            image = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)[:, 4:] if cam == cams[0] else image[..., ::-1]
            cv2.imwrite(str(tmp_path / "frames" / cam / f"{int(fid):05d}.png"), image)
    take = tmp_path / "take"
    _ok(
        run_cli(
            "capture", trained / "model", "--cameras", rig, "--frames", tmp_path / "frames",
            "--background", tmp_path / "plates", "--reference", f"{cams[0]}={tmp_path / 'room.png'}",
            "--out", take, "--fps", "20",
        )
    )  # fmt: skip
    quality = json.loads((take / "quality.json").read_text())
    placed = quality["footage"]["cameras"][cams[0]]
    # 4 calibrated columns are 1 at the working scale (the model's quarter of this rig)
    assert placed["decision"] == "placed" and placed["offset"] == [4.0, 0.0], placed
    assert placed["valid_region"] == [1, 0, *placed["working_size"]], placed
    masks = [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in sorted((take / "masks" / cams[0]).glob("*.png"))]
    assert masks and not any(m[:, :1].any() for m in masks) and all(m[:, 1:].any() for m in masks)
    iou = quality["summary"]["iou"]
    assert iou[cams[0]] > 0.6 and iou[cams[0]] > min(iou[c] for c in cams[1:]) - 0.1, iou
