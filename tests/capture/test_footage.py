"""Footage reading: synchronisation by frame number, gaps, sizes, unreadable files, videos."""

from __future__ import annotations

import json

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
    parse_camera_offsets,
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


def test_uniform_scale_accepted_other_aspect_rejected(tmp_path):
    cams = _cameras(size=(80, 60), names=("c1",))
    _write(tmp_path / "c1" / "0001.png", _frame_image(1, 0, size=(40, 30)))
    footage = open_image_folders(cams, tmp_path)
    ((frame, images),) = list(footage)
    assert images["c1"].shape == (60, 80, 3)
    record = footage.describe()["cameras"]["c1"]
    assert record["decision"] == "scaled" and record["scale"] == 2.0 and record["valid_region"] == [0, 0, 80, 60]

    _write(tmp_path / "c1" / "0002.png", _frame_image(2, 0, size=(60, 80)))  # rotated
    with pytest.raises(FileFormatError, match=r"'c1'.*60x80.*80x60.*rotated"):
        list(open_image_folders(cams, tmp_path))


def test_a_stretch_within_one_percent_is_no_longer_accepted(tmp_path):
    """79x60 against 80x60 used to be stretched; without a reference it is now refused."""
    cams = _cameras(size=(400, 300), names=("c1",))
    _write(tmp_path / "c1" / "0001.png", _frame_image(1, 0, size=(396, 300)))
    with pytest.raises(FileFormatError, match=r"camera 'c1'.*396x300.*400x300.*--reference c1=FILE"):
        open_image_folders(cams, tmp_path)
    _write(tmp_path / "c1" / "0001.png", _frame_image(1, 0, size=(300, 300)))  # far too narrow
    with pytest.raises(FileFormatError, match=r"'c1'.*300x300.*not a uniform scale"):
        open_image_folders(cams, tmp_path)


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
    with pytest.raises(PipelineError, match=r"c1 has 6 frames \(0–5\), c2 has 4 frames \(0–3\).*--trim"):
        open_videos(cams, videos)
    footage = open_videos(cams, videos, trim=True)
    assert footage.frame_numbers() == list(range(4))
    assert footage.fps == pytest.approx(25)
    out = list(footage)
    assert [f for f, _ in out] == list(range(4))
    for f, images in out:
        # MJPG is lossy: the encoded value survives to within a few levels.
        assert abs(int(images["c1"][30, 40, 0]) - f * 20) <= 6
        assert images["c2"] is not None
    assert footage.quality.counts() == {}
    record = footage.describe()
    assert record["trim"] is True and record["frame_range"] == [0, 3]
    assert record["cameras"]["c1"]["frames"] == 6 and record["fps_source"] == "videos"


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


# --- size decisions by registration, frame rates, offsets -----------------------------------


def _room(size, seed=0):
    """A textured static room: overlapping flat shapes (furniture, posters) with sharp
    edges at every scale, on a smooth shading."""
    rng = np.random.default_rng(seed)
    w, h = size
    yy, xx = np.mgrid[0:h, 0:w]
    room = 90 + 40 * np.sin(xx / w * 3 + rng.uniform(0, 6)) * np.cos(yy / h * 2)
    for _ in range(int(w * h / 1500)):
        x, y = rng.integers(0, w), rng.integers(0, h)
        rw, rh = rng.integers(3, max(4, w // 6)), rng.integers(3, max(4, h // 6))
        room[y : y + rh, x : x + rw] = rng.uniform(0, 255)
    grey = cv2.GaussianBlur(room.astype(np.float32), (0, 0), 0.7).clip(0, 255).astype(np.uint8)
    return np.dstack([grey, np.roll(grey, 7, axis=1), 255 - grey])


def _with_person(image, t):
    """The room with a moving dark blob (the person) at time t."""
    out = image.copy()
    h, w = out.shape[:2]
    cv2.circle(out, (int(w * (0.2 + 0.06 * t)), int(h * 0.5)), max(6, h // 8), (30, 30, 30), -1)
    return out


CAL = (400, 300)


def _room_cameras(names=("c1",)):
    return _cameras(size=CAL, names=names)


def _write_frames(folder, images):
    for i, image in enumerate(images):
        _write(folder / f"{i:04d}.png", image)


@pytest.mark.parametrize(
    ("left", "right", "top", "bottom"),
    [(0, 6, 0, 0), (6, 0, 0, 0), (2, 5, 0, 0), (0, 0, 4, 1), (0, 0, 0, 3), (-3, -1, 0, 0)],
)
def test_a_crop_is_placed_by_registration_without_resampling(tmp_path, left, right, top, bottom):
    """Footage missing ``left``/``right`` columns (negative: extra ones, a pad) of the
    calibrated view; a reference video of the same room at the calibrated size places it."""
    cams = _room_cameras()
    W, H = CAL
    big = _room((W + 8, H + 8), seed=3)  # the room beyond the calibrated view, for the pads
    view = big[4 : 4 + H, 4 : 4 + W]
    crop = big[4 + top : 4 + H - bottom, 4 + left : 4 + W - right]
    frames = [_with_person(crop, t) for t in range(7)]
    _write_frames(tmp_path / "take" / "c1", frames)
    ref = tmp_path / "ref.avi"
    writer = cv2.VideoWriter(str(ref), cv2.VideoWriter_fourcc(*"MJPG"), 25, CAL)
    for t in range(5):
        writer.write(_with_person(view, 9 - t))  # the person elsewhere
    writer.release()
    footage = open_image_folders(cams, tmp_path / "take", references={"c1": ref})
    record = footage.describe()["cameras"]["c1"]
    assert record["decision"] == "placed" and record["scale"] == 1.0
    assert record["offset"] == [left if left or right else 0, top if top or bottom else 0]
    x0, y0 = max(0, left), max(0, top)
    x1, y1 = W - max(0, right), H - max(0, bottom)
    assert footage.valid_region("c1") == (x0, y0, x1, y1)
    assert record["score"] - record["runner_up"] > 0.1
    _, images = next(iter(footage))
    out = images["c1"]
    assert out.shape == (H, W, 3)
    # the real pixels at their place, untouched; zeros where the footage has none
    np.testing.assert_array_equal(out[y0:y1, x0:x1], frames[0][y0 - top : y1 - top, x0 - left : x1 - left])
    assert not out[:, :x0].any() and not out[:, x1:].any() and not out[:y0].any() and not out[y1:].any()
    # at a working scale the valid region shrinks to the pixels made only of real ones
    half = open_image_folders(cams, tmp_path / "take", scale=0.5, references={"c1": ref})
    assert half.cameras[0].size == (200, 150)
    hx0, hy0, hx1, hy1 = half.valid_region("c1")
    assert (hx0, hy0, hx1, hy1) == (-(-x0 // 2), -(-y0 // 2), x1 // 2, y1 // 2)


def test_a_rescaled_export_with_other_rows_is_placed_at_its_scale(tmp_path):
    """Portrait footage scaled uniformly by 394/400 that shows 4 calibrated rows more at
    the top (and 5 at the bottom): the kind of export a 1080-wide video of a 1088-wide one is."""
    W, H = 400, 600
    cams = _cameras(size=(W, H), names=("c1",))
    big = _room((W + 20, H + 20), seed=5)
    view = big[10 : 10 + H, 10 : 10 + W]
    f, oy = W / 394.0, -4.0  # calibrated pixels per footage pixel; footage row 0 at calibrated -4
    M = np.array([[f, 0, 0.5 * f - 0.5 + 10], [0, f, 0.5 * f - 0.5 + 10 + oy]])
    footage_view = cv2.warpAffine(big, M, (394, H), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
    _write_frames(tmp_path / "take" / "c1", [_with_person(footage_view, t) for t in range(5)])
    _write(tmp_path / "ref.png", view)
    footage = open_image_folders(cams, tmp_path / "take", references={"c1": tmp_path / "ref.png"})
    record = footage.describe()["cameras"]["c1"]
    assert record["decision"] == "placed" and record["scale"] == pytest.approx(f)
    assert record["offset"][0] == 0 and record["offset"][1] == pytest.approx(oy, abs=0.3)
    assert record["score"] - record["runner_up"] > 0.2
    assert footage.valid_region("c1") == (0, 0, W, H)
    _, images = next(iter(footage))
    diff = np.abs(images["c1"][20:-20, 250:-20].astype(int) - view[20:-20, 250:-20].astype(int))
    assert np.median(diff) < 6  # the person is on the left; the room lines up


def test_an_unexplained_mismatch_is_refused_naming_the_camera(tmp_path):
    cams = _room_cameras()
    crop = _room(CAL, seed=3)[:, 3:]
    _write_frames(tmp_path / "take" / "c1", [_with_person(crop, t) for t in range(3)])
    _write(tmp_path / "other_room.png", _room(CAL, seed=11))
    with pytest.raises(FileFormatError, match=r"camera 'c1'.*397x300.*400x300.*other_room.png.*no clear placement"):
        open_image_folders(cams, tmp_path / "take", references={"c1": tmp_path / "other_room.png"})
    _write(tmp_path / "small.png", _room((300, 300), seed=3))
    with pytest.raises(FileFormatError, match=r"'c1'.*reference is 300x300.*400x300"):
        open_image_folders(cams, tmp_path / "take", references={"c1": tmp_path / "small.png"})
    with pytest.raises(PipelineError, match=r"--reference is given for camera 'c7'.*cameras: c1"):
        open_image_folders(cams, tmp_path / "take", references={"c7": tmp_path / "small.png"})
    # masks cannot be registered
    _write_frames(tmp_path / "masks" / "c1", [np.zeros((300, 397), np.uint8)])
    with pytest.raises(FileFormatError, match=r"'c1'.*masks cannot be placed"):
        open_image_folders(cams, tmp_path / "masks", kind="masks", references={"c1": tmp_path / "small.png"})


def test_background_plates_follow_the_same_rule(tmp_path):
    cams = _room_cameras()
    room = _room(CAL, seed=3)
    _write(tmp_path / "plates" / "c1.png", room[:, :-5])
    with pytest.raises(FileFormatError, match=r"c1.png.*camera 'c1'.*395x300.*--reference c1=FILE"):
        read_background_plates(cams, tmp_path / "plates")
    _write(tmp_path / "ref.png", _with_person(room, 2))
    record = {}
    plates = read_background_plates(cams, tmp_path / "plates", references={"c1": tmp_path / "ref.png"}, record=record)
    assert record["c1"]["decision"] == "placed" and record["c1"]["valid_region"] == [0, 0, 395, 300]
    np.testing.assert_array_equal(plates["c1"][:, :395], room[:, :395])
    assert not plates["c1"][:, 395:].any()


def _rate_video(path, fps, values, size=(80, 60)):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, size)
    for v in values:
        writer.write(np.full((size[1], size[0], 3), v, np.uint8))
    writer.release()


def test_frame_rate_from_the_videos_given_or_refused(tmp_path):
    cams = _cameras()
    _rate_video(tmp_path / "a.avi", 60, [10] * 3)
    _rate_video(tmp_path / "b.avi", 59.94, [10] * 3)
    _rate_video(tmp_path / "c.avi", 30, [10] * 3)
    both = {"c1": tmp_path / "a.avi", "c2": tmp_path / "b.avi"}
    footage = open_videos(cams, both)
    assert footage.fps == pytest.approx(60) and footage.fps_source == "videos"
    given = open_videos(cams, both, fps=50)
    assert given.fps == 50 and given.describe()["fps_source"] == "given"
    assert given.describe()["video_fps"]["c2"] == pytest.approx(59.94)
    for fps in (None, 30):
        with pytest.raises(PipelineError, match=r"c1 60 fps, c2 30 fps.*'c2' runs at 30 fps"):
            open_videos(cams, {"c1": tmp_path / "a.avi", "c2": tmp_path / "c.avi"}, fps=fps)
    with pytest.raises(PipelineError, match="--fps must be positive"):
        open_videos(cams, both, fps=0)
    # image folders carry no rate: the documented default, said so
    _write(tmp_path / "f" / "c1" / "0001.png", _frame_image(1, 0))
    _write(tmp_path / "f" / "c2" / "0001.png", _frame_image(1, 1))
    folders = open_image_folders(cams, tmp_path / "f")
    assert folders.fps == 120.0 and folders.fps_source == "default"
    list(folders)
    assert any("120 fps assumed" in n for n in folders.quality.notes)
    assert open_image_folders(cams, tmp_path / "f", fps=25).describe()["fps"] == 25


def test_start_offsets_line_the_cameras_up(tmp_path):
    """c2 started 2 frames before c1: its frame n + 2 shows what c1's frame n shows."""
    cams = _cameras()
    _rate_video(tmp_path / "a.avi", 25, [20 * e for e in range(8)])  # c1: events 0..7
    _rate_video(tmp_path / "b.avi", 25, [0, 0] + [20 * e for e in range(8)])  # c2: two frames early
    videos = {"c1": tmp_path / "a.avi", "c2": tmp_path / "b.avi"}
    with pytest.raises(PipelineError, match=r"c1 has 8 frames \(0–7\), c2 has 10 frames \(0–9\)"):
        open_videos(cams, videos)
    with pytest.raises(PipelineError, match=r"c1 has 8 frames \(0–7\), c2 has 10 frames \(-2–7\)"):
        open_videos(cams, videos, offsets={"c2": 2})
    footage = open_videos(cams, videos, offsets={"c2": 2}, trim=True)
    out = list(footage)
    assert [f for f, _ in out] == list(range(8))
    for f, images in out:
        assert abs(int(images["c1"][30, 40, 0]) - 20 * f) <= 6
        assert abs(int(images["c2"][30, 40, 0]) - 20 * f) <= 6
    assert footage.describe()["offsets"] == {"c1": 0, "c2": 2}
    with pytest.raises(PipelineError, match=r"--offset is given for camera 'c5'.*cameras: c1, c2"):
        open_videos(cams, videos, offsets={"c5": 1})
    # folders: the same rule on the numbers in the file names
    for f in range(1, 6):
        _write(tmp_path / "f" / "c1" / f"{f:04d}.png", _frame_image(f, 0))
        _write(tmp_path / "f" / "c2" / f"{f + 3:04d}.png", _frame_image(f, 1))
    folders = open_image_folders(cams, tmp_path / "f", offsets={"c2": 3})
    pairs = [(f, imgs["c1"][0, 0, 0], imgs["c2"][0, 0, 0]) for f, imgs in folders]
    assert pairs == [(f, f, f) for f in range(1, 6)]


def test_camera_options_are_parsed(tmp_path):
    assert parse_camera_offsets(["c1=3", "c2=-1"]) == {"c1": 3, "c2": -1}
    with pytest.raises(PipelineError, match="--offset expects CAMERA=FRAMES"):
        parse_camera_offsets(["c1=1.5"])
    with pytest.raises(PipelineError, match="--offset names camera 'c1' twice"):
        parse_camera_offsets(["c1=1", "c1=2"])
    with pytest.raises(PipelineError, match="--reference expects CAMERA=FILE"):
        parse_camera_files(["c1"], "--reference")


def test_the_footage_record_is_json(tmp_path):
    cams = _cameras()
    _write_video(tmp_path / "a.avi", range(3))
    footage = open_videos(cams, {"c1": tmp_path / "a.avi", "c2": tmp_path / "a.avi"}, offsets={"c2": 0})
    record = json.loads(json.dumps(footage.describe()))
    assert record["cameras"]["c1"]["decision"] == "exact" and record["frame_range"] == [0, 2]
