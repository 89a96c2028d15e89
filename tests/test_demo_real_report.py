"""The demo's real-take report: per-camera IoU with every camera used and with each left out,
read from the takes' quality.json files, and their overlays collected."""

import json

import cv2
import numpy as np

from pipeline.demo import REAL, real_steps, write_real_report


def _take(folder, iou):
    (folder / "overlays").mkdir(parents=True)
    cv2.imwrite(str(folder / "overlays" / "000010.jpg"), np.zeros((8, 8, 3), np.uint8))
    quality = {"summary": {"iou": iou}, "footage": {"cameras": {c: {"decision": "exact"} for c in REAL["cameras"]}}}
    (folder / "quality.json").write_text(json.dumps(quality))


def test_the_report_holds_each_cameras_iou_used_and_left_out(tmp_path):
    cams = REAL["cameras"]
    _take(tmp_path / "take", {**{c: 0.7 + 0.02 * i for i, c in enumerate(cams)}, "overall": 0.75})
    for i, cam in enumerate(cams):
        _take(tmp_path / f"take_without_{cam}", {**dict.fromkeys(cams, 0.9), cam: 0.5 + 0.1 * i, "overall": 0.8})
    (tmp_path / "actor").mkdir()
    fit = {"length": {"neck": 1.18}, "thickness": {"legs": 1.13}, "iou_before": 0.69, "iou": 0.75}
    fit["camera_corrections"] = {"cam02": {"turn_deg": 0.123, "move_mm": 9.5}}
    (tmp_path / "actor" / "fit_report.json").write_text(json.dumps({"proportions": fit}))
    result = write_real_report(tmp_path)
    assert result["actor_fit"] == fit
    assert result["held_out_iou"] == {c: 0.5 + 0.1 * i for i, c in enumerate(cams)}
    assert abs(result["mean_held_out_iou"] - 0.65) < 1e-9
    assert json.loads((tmp_path / "iou.json").read_text())["iou"]["overall"] == 0.75
    page = (tmp_path / "report.html").read_text()
    assert "without_cam03_000010.jpg" in page and "take_000010.jpg" in page
    assert "1.18" in page and "0.69 before" in page and "cam02: 0.123 deg, 9.5 mm" in page
    assert (tmp_path / "figures" / "take_000010.jpg").is_file()


def test_the_real_steps_leave_each_camera_out_once(tmp_path):
    steps = real_steps(tmp_path)
    held_out = next(s for s in steps if "three cameras" in s.name)
    assert sorted(p.parent.name for p in held_out.outputs) == [f"take_without_{c}" for c in sorted(REAL["cameras"])]
    # the actor is fitted to the T-pose trial before the take's training set is rendered
    names = [s.name for s in steps]
    fit = next(i for i, n in enumerate(names) if "fit the actor" in n)
    assert fit < next(i for i, n in enumerate(names) if "fitted actor's training" in n)
    assert steps[fit].outputs[0].parent == tmp_path / "real" / "actor"
    # and the rig as the fit corrected it is what the later steps work in
    assert tmp_path / "real" / "actor" / "calibration.toml" in steps[fit].outputs
