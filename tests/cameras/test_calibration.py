import json

import cv2
import numpy as np
import pytest

from pipeline.cameras.calibration import detect_format, format_toml, load_calibration, save_calibration
from pipeline.cameras.camera import Camera
from pipeline.core.errors import FileFormatError

BUNDLED = "calib/pose2sim_Calib_scene.toml"


def synthetic_rig(seed=0, n=3):
    rng = np.random.default_rng(seed)
    cams = []
    for i in range(n):
        w, h = [(640, 480), (480, 800), (1920, 1080)][i % 3]
        K = [
            [rng.uniform(400, 1500), 0, rng.uniform(0.4, 0.6) * w],
            [0, rng.uniform(400, 1500), rng.uniform(0.4, 0.6) * h],
            [0, 0, 1],
        ]
        cams.append(
            Camera(
                f"cam_{i}", (w, h), K, rng.normal(0, 0.05, 5), cv2.Rodrigues(rng.normal(size=3))[0], rng.normal(size=3)
            )
        )
    return cams


def test_bundled_pose2sim_toml(assets):
    cams = load_calibration(assets / BUNDLED)
    assert [c.name for c in cams] == [f"int_cam0{i}_img" for i in range(1, 5)]
    cam = cams[0]
    assert cam.size == (1088, 1920)
    assert cam.K[0, 0] == pytest.approx(1671.5012042021037)
    assert cam.dist.size == 4
    np.testing.assert_allclose(cam.rvec, [1.678784562972848, 1.031972654261743, -0.3910235872501538])
    # Every camera looks at the capture volume: the world origin is in front of it and
    # projects inside its image.
    for c in cams:
        assert c.to_camera([0, 0, 1.0])[2] > 1.0
        assert c.in_image(c.project([0, 0, 1.0]))


@pytest.mark.parametrize("target", ["out.toml", "out.json", "easymocap_dir", "x/intri.yml"])
def test_round_trip_every_format(tmp_path, target):
    cams = synthetic_rig()
    save_calibration(tmp_path / target, cams)
    back = load_calibration(tmp_path / target)
    assert [c.name for c in back] == [c.name for c in cams]
    for a, b in zip(cams, back):
        assert a.allclose(b, atol=1e-12), (a, b)


def test_bundled_rig_round_trips_through_every_format(assets, tmp_path):
    cams = load_calibration(assets / BUNDLED)
    for target in ("a.toml", "b.json", "c"):
        save_calibration(tmp_path / target, cams)
        assert all(a.allclose(b, 1e-12) for a, b in zip(cams, load_calibration(tmp_path / target)))


def test_anipose_style_toml_with_section_names(tmp_path):
    path = tmp_path / "calibration.toml"
    path.write_text("""
[cam_0]
name = "A"
size = [ 640, 480,]
matrix = [ [ 500.0, 0.0, 320.0,], [ 0.0, 500.0, 240.0,], [ 0.0, 0.0, 1.0,],]
distortions = [ -0.1, 0.01, 0.0, 0.0, 0.0,]
rotation = [ 0.1, 0.2, 0.3,]
translation = [ 1.0, 2.0, 3.0,]

[cam_1]
size = [ 640, 480,]
matrix = [ [ 500.0, 0.0, 320.0,], [ 0.0, 500.0, 240.0,], [ 0.0, 0.0, 1.0,],]
distortions = [ 0.0, 0.0, 0.0, 0.0, 0.0,]
rotation = [ 0.0, 0.0, 0.0,]
translation = [ 0.0, 0.0, 3.0,]

[metadata]
adjusted = false
""")
    cams = load_calibration(path)
    assert [c.name for c in cams] == ["A", "cam_1"]
    np.testing.assert_allclose(cams[0].R, cv2.Rodrigues(np.array([0.1, 0.2, 0.3]))[0])


def _bundled_text(assets):
    return (assets / BUNDLED).read_text()


@pytest.mark.parametrize(
    "edit, message",
    [
        (
            lambda s: s.replace("rotation = [ 1.678784562972848, 1.031972654261743, -0.3910235872501538]\n", ""),
            "int_cam01_img.*missing key.*rotation",
        ),
        (lambda s: s.replace("[ 1671.5012042021037,", "[ -1671.5,"), "int_cam01_img.*focal length"),
        (
            lambda s: s.replace("size = [ 1088.0, 1920.0]", "size = [ 1088.0]", 1),
            "int_cam01_img.*size must have shape 2",
        ),
        (
            lambda s: s.replace("distortions = [ -0.05310342256182765,", "distortions = [", 1),
            "int_cam01_img.*distortion must have 4, 5, 8, 12 or 14",
        ),
        (
            lambda s: s.replace("translation = [ 0.2609476905995074, ", "translation = [ ", 1),
            "int_cam01_img.*translation must have shape 3",
        ),
        (lambda s: s.replace("fisheye = false", "fisheye = true", 1), "int_cam01_img.*fisheye"),
        (lambda s: s.replace("[int_cam02_img]", "[int_cam02_img", 1), "not valid TOML"),
    ],
)
def test_toml_errors_name_file_and_camera(assets, tmp_path, edit, message):
    path = tmp_path / "Calib.toml"
    path.write_text(edit(_bundled_text(assets)))
    with pytest.raises(FileFormatError, match=message) as info:
        load_calibration(path)
    assert str(path) in str(info.value)


def test_json_rejects_non_rotation_and_wrong_version(tmp_path):
    path = tmp_path / "c.json"
    save_calibration(path, synthetic_rig(n=2))
    doc = json.loads(path.read_text())
    doc["cameras"][1]["R"] = [[1, 0, 0], [0, 1, 0], [0, 0.5, 1]]
    path.write_text(json.dumps(doc))
    with pytest.raises(FileFormatError, match="'cam_1'.*not a rotation"):
        load_calibration(path)
    doc["version"] = 99
    path.write_text(json.dumps(doc))
    with pytest.raises(FileFormatError, match="version 99"):
        load_calibration(path)


def test_easymocap_reads_rot_matrix_names_and_needs_a_size(tmp_path):
    cams = synthetic_rig(n=2)
    save_calibration(tmp_path, cams, kind="easymocap")
    # An extri.yml with only Rot_ (matrix), as some EasyMocap tools write it.
    fs = cv2.FileStorage(str(tmp_path / "extri.yml"), cv2.FILE_STORAGE_WRITE)
    fs.startWriteStruct("names", cv2.FileNode_SEQ)
    for c in cams:
        fs.write("", c.name)
    fs.endWriteStruct()
    for c in cams:
        fs.write(f"Rot_{c.name}", c.R)
        fs.write(f"T_{c.name}", c.t.reshape(3, 1))
    fs.release()
    assert all(a.allclose(b, 1e-12) for a, b in zip(cams, load_calibration(tmp_path)))
    # No H_/W_: the size must come from the caller.
    fs = cv2.FileStorage(str(tmp_path / "intri.yml"), cv2.FILE_STORAGE_WRITE)
    fs.startWriteStruct("names", cv2.FileNode_SEQ)
    fs.write("", cams[0].name)
    fs.endWriteStruct()
    fs.write(f"K_{cams[0].name}", cams[0].K)
    fs.release()
    with pytest.raises(FileFormatError, match="intri.yml.*'cam_0'.*image size"):
        load_calibration(tmp_path / "intri.yml")
    (cam,) = load_calibration(tmp_path, image_size=(320, 200))
    assert cam.size == (320, 200) and cam.dist.size == 5 and not cam.has_distortion


def test_easymocap_errors(tmp_path):
    save_calibration(tmp_path, synthetic_rig(n=1), kind="easymocap")
    text = (tmp_path / "extri.yml").read_text()
    (tmp_path / "extri.yml").write_text(text.replace("T_cam_0", "X_cam_0"))
    with pytest.raises(FileFormatError, match="extri.yml.*'cam_0'.*missing T_cam_0"):
        load_calibration(tmp_path)
    (tmp_path / "extri.yml").unlink()
    with pytest.raises(FileFormatError, match="extri.yml"):
        load_calibration(tmp_path)


def test_detect_format_and_unknown_suffix(tmp_path):
    assert detect_format(tmp_path) == "easymocap"
    assert detect_format(tmp_path / "Calib.toml") == "toml"
    assert detect_format(tmp_path / "a.json") == "json"
    (tmp_path / "calib.txt").write_text("fx = 1")
    with pytest.raises(FileFormatError, match="unknown calibration format"):
        load_calibration(tmp_path / "calib.txt")


def test_toml_quotes_names_that_are_not_bare_keys(tmp_path):
    cams = [c.replace(name=n) for c, n in zip(synthetic_rig(n=2), ["cam 1", "cam.2"])]
    text = format_toml(cams)
    assert '["cam 1"]' in text
    path = tmp_path / "q.toml"
    path.write_text(text)
    assert [c.name for c in load_calibration(path)] == ["cam 1", "cam.2"]


def test_missing_file_is_a_file_format_error(tmp_path):
    with pytest.raises(FileFormatError, match="missing.toml: no such file"):
        load_calibration(tmp_path / "missing.toml")
