"""Footage reading: synchronisation by frame number, gaps, sizes, unreadable files, videos."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from pipeline.cameras.camera import Camera
from pipeline.capture.footage import (
    QualityRecord,
    frame_number_of,
    open_image_folders,
    open_videos,
    parse_camera_files,
    read_background_plates,
)
from pipeline.core.errors import FileFormatError, PipelineError


def _cameras(size=(80, 60), names=("c1", "c2")):
    K = [[100.0, 0, size[0] / 2 - 0.5], [0, 100.0, size[1] / 2 - 0.5], [0, 0, 1]]
    return [Camera(n, size, K, np.zeros(5), np.eye(3), [0, 0, 3.0]) for n in names]


def _frame_image(frame, cam_index, size=(80, 60)):
    """An image that encodes its frame and camera so reads can be checked."""
    img = np.zeros((size[1], size[0], 3), np.uint8)
    img[..., 0] = frame % 256
    img[..., 1] = 40 * (cam_index + 1)
    img[..., 2] = 200
    return img


def _write(path, image):
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), image)


def test_frame_number_from_names():
    assert frame_number_of("cam1_0042.png") == 42
    assert frame_number_of("000007.jpg") == 7
    assert frame_number_of("frame12_v3_0100.png") == 100
    assert frame_number_of("background.png") is None


def test_folders_synchronised_with_gaps_and_different_lengths(tmp_path):
    cams = _cameras()
    for f in range(1, 11):
        _write(tmp_path / "c1" / f"{f:04d}.png", _frame_image(f, 0))
    for f in range(1, 8):  # shorter camera, and frame 4 missing
        if f != 4:
            _write(tmp_path / "c2" / f"img_{f}.png", _frame_image(f, 1))
    footage = open_image_folders(cams, tmp_path)
    assert footage.frame_numbers() == list(range(1, 11))
    seen = []
    for frame, images in footage:
        seen.append(frame)
        assert images["c1"][0, 0, 0] == frame and images["c1"][0, 0, 1] == 40
        if frame <= 7 and frame != 4:
            assert images["c2"][0, 0, 0] == frame and images["c2"][0, 0, 1] == 80
        else:
            assert images["c2"] is None
    assert seen == list(range(1, 11))
    q = footage.quality
    assert q.frames_with("missing") == [4, 8, 9, 10]
    assert q.has(4, "c2", "missing") and not q.has(4, "c1")
    assert q.counts() == {"missing": 4}
    # A second pass starts again and rebuilds the record.
    assert [f for f, _ in footage.frames(limit=3)] == [1, 2, 3]
    assert footage.quality.counts() == {}


def test_missing_camera_folder_is_named(tmp_path):
    cams = _cameras()
    _write(tmp_path / "c1" / "0001.png", _frame_image(1, 0))
    with pytest.raises(PipelineError, match="'c2'.*no folder"):
        open_image_folders(cams, tmp_path)


def test_empty_camera_folder_and_duplicate_frame(tmp_path):
    cams = _cameras(names=("c1",))
    (tmp_path / "c1").mkdir()
    (tmp_path / "c1" / "notes.txt").write_text("x")
    with pytest.raises(PipelineError, match="no numbered images"):
        open_image_folders(cams, tmp_path)
    _write(tmp_path / "c1" / "0001.png", _frame_image(1, 0))
    _write(tmp_path / "c1" / "1.jpg", _frame_image(1, 0))
    with pytest.raises(FileFormatError, match="frame 1 appears twice"):
        open_image_folders(cams, tmp_path)


def test_unreadable_file_is_reported_as_missing(tmp_path):
    cams = _cameras(names=("c1",))
    _write(tmp_path / "c1" / "0001.png", _frame_image(1, 0))
    (tmp_path / "c1" / "0002.png").write_bytes(b"not a png at all")
    (tmp_path / "c1" / "0003.png").write_bytes(b"")
    _write(tmp_path / "c1" / "0004.png", _frame_image(4, 0))
    footage = open_image_folders(cams, tmp_path)
    frames = {f: imgs["c1"] for f, imgs in footage}
    assert frames[2] is None and frames[3] is None and frames[4] is not None
    assert footage.quality.frames_with("unreadable") == [2, 3]
    detail = footage.quality.flags[2]["c1"][0][1]
    assert "0002.png" in detail


def test_same_aspect_rescaled_other_aspect_rejected(tmp_path):
    cams = _cameras(size=(80, 60), names=("c1",))
    _write(tmp_path / "c1" / "0001.png", _frame_image(1, 0, size=(40, 30)))
    footage = open_image_folders(cams, tmp_path)
    ((frame, images),) = list(footage)
    assert images["c1"].shape == (60, 80, 3)
    assert footage.quality.has(1, "c1", "rescaled")

    _write(tmp_path / "c1" / "0002.png", _frame_image(2, 0, size=(60, 80)))  # rotated
    with pytest.raises(FileFormatError, match=r"60x80.*80x60.*rotated"):
        list(open_image_folders(cams, tmp_path))


def test_working_scale_gives_scaled_cameras_and_images(tmp_path):
    cams = _cameras(size=(80, 60), names=("c1",))
    _write(tmp_path / "c1" / "0001.png", _frame_image(1, 0))
    footage = open_image_folders(cams, tmp_path, scale=0.5)
    assert footage.cameras[0].size == (40, 30)
    # The scaled camera's K follows the pixel-centre convention of Camera.scaled.
    assert np.allclose(footage.cameras[0].K, cams[0].scaled(0.5).K)
    ((_, images),) = list(footage)
    assert images["c1"].shape == (30, 40, 3)
    assert footage.quality.counts() == {}  # an intentional working scale is not a problem


def test_masks_are_binary(tmp_path):
    cams = _cameras(names=("c1",))
    mask = np.zeros((60, 80), np.uint8)
    mask[10:30, 20:50] = 250
    mask[40:45, 5:10] = 90  # dark grey is background
    _write(tmp_path / "c1" / "0001.png", mask)
    ((_, images),) = list(open_image_folders(cams, tmp_path, kind="masks"))
    out = images["c1"]
    assert out.dtype == np.uint8 and out.ndim == 2
    assert set(np.unique(out)) == {0, 255}
    assert (out == 255).sum() == 20 * 30


def _write_video(path, frames, size=(80, 60)):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25, size)
    assert writer.isOpened()
    for f in frames:
        writer.write(_frame_image(f * 20, 0, size))
    writer.release()


def test_videos_stream_and_differ_in_length(tmp_path):
    cams = _cameras()
    _write_video(tmp_path / "a.avi", range(6))
    _write_video(tmp_path / "b.avi", range(4))
    videos = parse_camera_files([f"c1={tmp_path / 'a.avi'}", f"c2={tmp_path / 'b.avi'}"])
    footage = open_videos(cams, videos)
    assert footage.frame_numbers() == list(range(6))
    assert footage.fps == pytest.approx(25)
    out = list(footage)
    assert [f for f, _ in out] == list(range(6))
    for f, images in out:
        # MJPG is lossy: the encoded value survives to within a few levels.
        assert abs(int(images["c1"][30, 40, 0]) - f * 20) <= 6
        assert (images["c2"] is None) == (f >= 4)
    assert footage.quality.frames_with("missing") == [4, 5]


def test_video_arguments_are_checked(tmp_path):
    cams = _cameras()
    _write_video(tmp_path / "a.avi", range(2))
    with pytest.raises(PipelineError, match="CAMERA=FILE"):
        parse_camera_files(["c1"])
    with pytest.raises(PipelineError, match="twice"):
        parse_camera_files(["c1=a", "c1=b"])
    with pytest.raises(PipelineError, match="'c9'.*not in the calibration"):
        open_videos(cams, {"c9": tmp_path / "a.avi"})
    with pytest.raises(PipelineError, match="no video for camera 'c2'"):
        open_videos(cams, {"c1": tmp_path / "a.avi"})
    with pytest.raises(FileFormatError, match="does not exist"):
        open_videos(cams, {"c1": tmp_path / "a.avi", "c2": tmp_path / "nope.avi"})
    (tmp_path / "bad.avi").write_bytes(b"\x00" * 100)
    with pytest.raises(FileFormatError, match="cannot open"):
        open_videos(cams, {"c1": tmp_path / "a.avi", "c2": tmp_path / "bad.avi"})


def test_background_plates(tmp_path):
    cams = _cameras()
    _write(tmp_path / "c1.png", _frame_image(3, 0))
    with pytest.raises(PipelineError, match="'c2'.*background plate"):
        read_background_plates(cams, tmp_path)
    _write(tmp_path / "c2.jpg", _frame_image(3, 1, size=(160, 120)))
    plates = read_background_plates(cams, tmp_path, scale=0.5)
    assert plates["c1"].shape == (30, 40, 3) and plates["c2"].shape == (30, 40, 3)


def test_quality_record_json():
    q = QualityRecord()
    q.add(3, "c1", "missing")
    q.add(3, "c1", "empty", "no foreground")
    q.add(5, "c2", "empty")
    q.note("something")
    d = q.to_dict()
    assert d["counts"] == {"empty": 2, "missing": 1}
    assert d["frames"]["3"]["c1"][1] == {"flag": "empty", "detail": "no foreground"}
    assert q.frames_with("empty") == [3, 5]
    assert q.camera_flags(4, "c1") == []
