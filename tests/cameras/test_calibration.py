import json

import cv2
import numpy as np
import pytest

from pipeline.cameras.calibration import detect_format, format_toml, load_calibration, save_calibration
from pipeline.cameras.camera import Camera
from pipeline.core.errors import FileFormatError, PipelineError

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


# --- Qualisys -------------------------------------------------------------------------------

QUALISYS = "calib/pose2sim_Calib.qca.txt"  # the same physical rig as BUNDLED, calibrated by QTM


def qualisys_xml(cams, per_px=32.0, crop=(16, 8), inactive=(), extra=""):
    """A QTM export of ``cams``, written with QTM's conventions inverted: sensor units of
    ``per_px`` per video pixel, the video cropped by ``crop`` (left, top) pixels from the
    full field of view, the camera pose as its position in mm and its rotation in a frame
    that looks down −z with +y up."""
    flip = np.diag([1.0, -1.0, -1.0])
    parts = ['<?xml version="1.0"?>\n<!-- exported -->\n<calibration type="regular">\n <cameras>']
    for cam in cams:
        w, h = cam.size
        left, top = crop
        full_w, full_h = w + 2 * left, h + 2 * top
        rot = flip @ cam.R
        pos = -cam.R.T @ cam.t * 1000.0
        k1, k2, p1, p2, k3 = cam.dist
        r = " ".join(f'r{i + 1}{j + 1}="{rot[i, j]!r}"' for i in range(3) for j in range(3))
        parts.append(
            f'  <camera active="{0 if cam.name in inactive else 1}" serial="{cam.name}" viewrotation="0">'
            f'<fov_video left="{left}" top="{top}" right="{left + w - 1}" bottom="{top + h - 1}"/>'
            f'<fov_video_max left="0" top="0" right="{full_w - 1}" bottom="{full_h - 1}"/>'
            f'<transform x="{pos[0]!r}" y="{pos[1]!r}" z="{pos[2]!r}" {r}/>'
            f'<intrinsic focalLengthU="{cam.K[0, 0] * per_px!r}" focalLengthV="{cam.K[1, 1] * per_px!r}" '
            f'centerPointU="{(cam.K[0, 2] + left) * per_px!r}" centerPointV="{(cam.K[1, 2] + top) * per_px!r}" '
            f'sensorMinU="0" sensorMaxU="{(full_w - 1) * per_px!r}" sensorMinV="0" '
            f'sensorMaxV="{(full_h - 1) * per_px!r}" skew="0" radialDistortion1="{k1!r}" '
            f'radialDistortion2="{k2!r}" radialDistortion3="{k3!r}" tangentalDistortion1="{p1!r}" '
            f'tangentalDistortion2="{p2!r}" {extra}/></camera>'
        )
    parts.append(" </cameras>\n</calibration>\n")
    return "\n".join(parts)


def test_qualisys_export_of_the_bundled_rig_agrees_with_its_other_calibration(assets):
    qtm = load_calibration(assets / QUALISYS)
    other = load_calibration(assets / BUNDLED)
    assert [c.name for c in qtm] == ["cam01", "cam02", "cam03", "cam04"]
    for a, b in zip(qtm, other):
        assert a.size == b.size == (1088, 1920)
        centre_a, centre_b = -a.R.T @ a.t, -b.R.T @ b.t
        assert np.linalg.norm(centre_a - centre_b) < 0.2, a.name
        axis_deg = np.degrees(np.arccos(np.clip(a.R[2] @ b.R[2], -1.0, 1.0)))
        assert axis_deg < 3.0, a.name
        assert a.K[0, 0] == pytest.approx(b.K[0, 0], rel=0.02)
        assert np.abs(a.K[:2, 2] - b.K[:2, 2]).max() < 60  # principal points of two calibrations
        assert a.dist[:2] == pytest.approx(b.dist[:2], abs=0.15)


def test_qualisys_conventions_give_back_the_cameras_they_were_written_from(tmp_path):
    cams = synthetic_rig(seed=3)
    path = tmp_path / "Calib.qca.txt"
    path.write_text(qualisys_xml(cams))
    back = load_calibration(path)
    assert [c.name for c in back] == [c.name for c in cams]
    for a, b in zip(cams, back):
        assert a.allclose(b, atol=1e-9), (a, b)
        points = np.random.default_rng(0).normal(0, 1, (20, 3)) + (-a.R.T @ a.t) + a.R[2] * 5
        np.testing.assert_allclose(a.project(points), b.project(points), atol=1e-6)


@pytest.mark.parametrize("name", ["rig.xml", "calibration.txt", "Calib"])
def test_qualisys_is_recognised_by_its_root_element_not_its_name(assets, tmp_path, name):
    path = tmp_path / name
    path.write_bytes((assets / QUALISYS).read_bytes())
    assert detect_format(path) == "qualisys"
    assert [c.name for c in load_calibration(path)] == ["cam01", "cam02", "cam03", "cam04"]
    (tmp_path / "other.xml").write_text('<?xml version="1.0"?><calibrationx/>')
    with pytest.raises(FileFormatError, match="unknown calibration format"):
        load_calibration(tmp_path / "other.xml")


def test_qualisys_leaves_out_inactive_cameras(tmp_path):
    cams = synthetic_rig(seed=1)
    path = tmp_path / "c.qca.txt"
    path.write_text(qualisys_xml(cams, inactive={"cam_1"}))
    assert [c.name for c in load_calibration(path)] == ["cam_0", "cam_2"]


@pytest.mark.parametrize(
    "edit, message",
    [
        (
            lambda t: t.replace('focalLengthU="', 'focalLengthX="', 2).replace('focalLengthX="', 'focalLengthU="', 1),
            "camera 'cam_1': <intrinsic> has no 'focalLengthU'",
        ),
        (lambda t: t.replace('viewrotation="0"', 'viewrotation="90"', 1), "camera 'cam_0': viewrotation 90"),
        (lambda t: t.replace(' x="', ' x="many', 1), "camera 'cam_0': transform.x is not a number"),
        (lambda t: t.replace("</cameras>", "</camera>"), "not valid XML"),
        (lambda t: t.replace('active="1"', 'active="0"'), "no active <camera>"),
    ],
)
def test_qualisys_errors_name_the_file_and_the_camera(tmp_path, edit, message):
    path = tmp_path / "bad.qca.txt"
    path.write_text(edit(qualisys_xml(synthetic_rig(seed=2))))
    with pytest.raises(FileFormatError, match="bad.qca.txt") as info:
        load_calibration(path)
    assert message in str(info.value)


def test_qualisys_is_read_not_written(tmp_path):
    with pytest.raises(PipelineError, match="read, not written"):
        save_calibration(tmp_path / "out.qca.txt", synthetic_rig(), kind="qualisys")
