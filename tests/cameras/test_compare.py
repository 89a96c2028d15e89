"""Whether a camera moved: centre, optical axis and focal length against a recorded camera."""

import cv2
import numpy as np
import pytest

from pipeline.cameras import TOLERANCES_TEXT, camera_change, check_unmoved
from pipeline.cameras.camera import Camera
from pipeline.core import PipelineError


def _rig(seed=3):
    rng = np.random.default_rng(seed)
    cams = []
    for i, (w, h) in enumerate([(640, 480), (1088, 1920), (1920, 1080)]):
        K = [[rng.uniform(500, 1500), 0, w / 2], [0, rng.uniform(500, 1500), h / 2], [0, 0, 1]]
        R = cv2.Rodrigues(rng.normal(size=3))[0]
        cams.append(Camera(f"cam{i}", (w, h), K, rng.normal(0, 0.02, 5), R, rng.normal(0, 2, 3)))
    return cams


def _moved(cam, shift=(0, 0, 0), turn_deg=0.0, zoom=1.0):
    """``cam`` with its centre shifted by ``shift`` (m), turned ``turn_deg`` about its own x
    axis, and its focal lengths × ``zoom``."""
    turn = cv2.Rodrigues(np.array([np.radians(turn_deg), 0.0, 0.0]))[0]
    R = turn @ cam.R
    centre = cam.centre + np.asarray(shift, float)
    K = cam.K.copy()
    K[0, 0] *= zoom
    K[1, 1] *= zoom
    return cam.replace(K=K, R=R, t=-R @ centre)


def test_a_camera_at_another_resolution_has_not_moved():
    for cam in _rig():
        change = camera_change(cam.scaled(0.0625), cam)
        assert change.centre_m < 1e-9 and change.axis_deg < 1e-6
        assert change.focal < 0.01  # only the rounding of the small image's size
        assert change.beyond() == []


def test_each_change_is_measured_and_named():
    cam = _rig()[1]
    # moved well inside the 5 cm limit: a shift of exactly 5 cm falls either side of it
    # with the rounding of the camera's centre
    change = camera_change(cam, _moved(cam, shift=(0.03, -0.035, 0.0), turn_deg=2.5, zoom=1.03))
    assert change.centre_m == pytest.approx(np.hypot(0.03, 0.035), abs=1e-9)
    assert change.axis_deg == pytest.approx(2.5, abs=1e-6)
    assert change.focal == pytest.approx(0.03, abs=1e-9)
    words = change.beyond()
    assert len(words) == 2 and "turned 2.50°" in words[0] and "focal length by 3.0%" in words[1]
    assert change.beyond(centre_m=0.045)[0].startswith("moved 4.6 cm")


def test_a_turn_about_the_optical_axis_alone_is_not_a_change_of_axis():
    # rolling the camera about its axis keeps the axis; the check is of where it looks
    cam = _rig()[0]
    roll = cv2.Rodrigues(np.array([0.0, 0.0, 0.3]))[0]
    rolled = cam.replace(R=roll @ cam.R, t=roll @ cam.t)
    assert camera_change(cam, rolled).axis_deg < 1e-6


def test_check_refuses_the_first_moved_camera_by_name_unless_forced():
    rig = _rig()
    now = [rig[0], _moved(rig[1], shift=(0.2, 0, 0)), _moved(rig[2], zoom=0.9)]
    with pytest.raises(PipelineError, match=r"camera 'cam1' moved 20\.0 cm \(limit 5 cm\).*--force"):
        check_unmoved(rig, now)
    record = check_unmoved(rig, now, force=True)
    assert record["status"] == "changed"
    assert [c["camera"] for c in record["cameras"]] == ["cam0", "cam1", "cam2"]
    assert len(record["notes"]) == 2 and "'cam1'" in record["notes"][0] and "'cam2'" in record["notes"][1]
    assert record["tolerances"] == {"centre_m": 0.05, "axis_deg": 1.0, "focal": 0.02}
    with pytest.raises(PipelineError, match="records cameras cam0, cam1, cam2; the calibration gives cam0, cam2"):
        check_unmoved(rig, [rig[0], rig[2]])
    small = check_unmoved(rig, [_moved(c, shift=(0.01, 0, 0), turn_deg=0.5, zoom=1.01) for c in rig])
    assert small["status"] == "unchanged" and small["notes"] == []


def test_nothing_recorded_is_not_checked_and_says_so():
    record = check_unmoved(None, _rig())
    assert record["status"] == "not checked" and "not checked" in record["notes"][0]


@pytest.mark.parametrize(
    "under, over",
    [
        ({"shift": (0, 0.049, 0)}, {"shift": (0, 0.051, 0)}),
        ({"turn_deg": 0.99}, {"turn_deg": 1.01}),
        ({"zoom": 1.019}, {"zoom": 0.979}),
    ],
)
def test_the_stated_limits_are_the_ones_applied(under, over):
    assert "5 cm" in TOLERANCES_TEXT and "1°" in TOLERANCES_TEXT and "2%" in TOLERANCES_TEXT
    cam = _rig()[2]
    assert check_unmoved([cam], [_moved(cam, **under)])["status"] == "unchanged"
    with pytest.raises(PipelineError, match="camera 'cam2'"):
        check_unmoved([cam], [_moved(cam, **over)])
