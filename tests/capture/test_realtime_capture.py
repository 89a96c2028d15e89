"""The real-time capture (``capture --realtime``) against the default one on the same colour
footage, its refusals, and the pieces that make it fast: the threaded silhouette stream,
the root solved in all cameras at once, the shadow test on the candidates' box."""

import json
import threading

import cv2
import numpy as np
import pytest
from support import ASSETS, WALK_BACKGROUND_BGR, render_colour_walk, run_cli

from pipeline.cameras import load_calibration
from pipeline.capture.footage import open_image_folders
from pipeline.capture.root_tracking import RootRefiner, _CameraStack, observations_from_points
from pipeline.capture.segmentation import BackgroundSegmenter, iou, silhouette_stream
from pipeline.core import PipelineError
from pipeline.motion import read_amc, read_asf
from pipeline.motion.metrics import evaluate_motions
from pipeline.render.dataset import open_dataset

CALIB = ASSETS / "calib" / "pose2sim_Calib_scene.toml"


def _ok(proc):
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    return proc


@pytest.fixture(scope="module")
def footage(trained, tmp_path_factory):
    """Colour frames of the held-out walk over a flat background, and its clean plates."""
    root = tmp_path_factory.mktemp("realtime")
    data = render_colour_walk(trained / "actor", CALIB, root / "rgb", "100:190:3")
    (root / "plates").mkdir()
    for cam in data.camera_names:
        (root / "frames" / cam).mkdir(parents=True)
        for fid, image in zip(data.frame_ids, data.rgb(cam)):
            cv2.imwrite(str(root / "frames" / cam / f"{int(fid):06d}.png"), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
        plate = np.zeros_like(data.rgb(cam)[0])
        plate[:] = WALK_BACKGROUND_BGR
        cv2.imwrite(str(root / "plates" / f"{cam}.png"), plate)
    return root, data


def _capture(trained, footage_root, out, *extra):
    return run_cli(
        "capture",
        trained / "model",
        "--cameras",
        CALIB,
        "--frames",
        footage_root / "frames",
        "--background",
        footage_root / "plates",
        "--fps",
        "30",
        "--out",
        out,
        *extra,
    )


def test_the_realtime_capture_agrees_with_the_default_one(trained, footage, tmp_path):
    root, data = footage
    _ok(_capture(trained, root, tmp_path / "default"))
    proc = _ok(_capture(trained, root, tmp_path / "realtime", "--realtime"))
    summary = json.loads(proc.stdout)
    assert summary["frames"] == data.n_frames and summary["iou"] is None
    quality = json.loads((tmp_path / "realtime" / "quality.json").read_text())
    assert quality["realtime"] is True and any("--realtime" in note for note in quality["notes"])
    assert set(quality["timing"]) == {"loading_s", "frames_s", "smoothing_and_writing_s", "judging_s"}
    assert not (tmp_path / "realtime" / "overlays").exists()
    default = json.loads((tmp_path / "default" / "quality.json").read_text())
    assert default["realtime"] is False and default["summary"]["iou"]["overall"] is not None

    # the masks, segmented at half the resolution, cover the same person
    values = []
    for cam in data.camera_names:
        for path in sorted((tmp_path / "default" / "masks" / cam).iterdir()):
            full = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
            half = cv2.imread(str(tmp_path / "realtime" / "masks" / cam / path.name), cv2.IMREAD_GRAYSCALE)
            assert half.shape[0] < full.shape[0]
            values.append(iou(full, cv2.resize(half, full.shape[::-1], interpolation=cv2.INTER_LINEAR) > 127))
    assert len(values) == data.n_frames * len(data.camera_names)
    assert np.mean(values) > 0.85, np.mean(values)

    # and the motions are close: the same frames, bones within a few degrees, the root within a few cm
    skeleton = read_asf(tmp_path / "default" / "actor.asf")
    a = read_amc(tmp_path / "default" / "capture.amc", skeleton)
    b = read_amc(tmp_path / "realtime" / "capture.amc", skeleton)
    assert list(a.frame_ids) == list(b.frame_ids)
    assert evaluate_motions(skeleton, a, b)["bone_axis_deg"] < 8.0
    assert np.median(np.linalg.norm(_root(a, skeleton) - _root(b, skeleton), axis=1)) < 0.05


def _root(motion, skeleton):
    """The root translation per frame, metres."""
    order = [c.lower() for c in skeleton.root.order]
    return motion.channels["root"][:, [order.index(k) for k in ("tx", "ty", "tz")]] * skeleton.scale


def test_realtime_refuses_what_it_does_not_do(trained, footage, tmp_path):
    root, _ = footage
    for extra, named in ((["--refine"], "--refine"), (["--workers", "2"], "--workers")):
        proc = _capture(trained, root, tmp_path / "t", "--realtime", *extra)
        assert proc.returncode == 2, proc.stderr
        assert "--realtime" in proc.stderr and named in proc.stderr and "Traceback" not in proc.stderr
        assert not (tmp_path / "t").exists()


def _footage(root):
    cams = load_calibration(CALIB)
    return open_image_folders([c.scaled(0.0625) for c in cams], root / "frames", "images")


def _plates(root, names):
    return {n: cv2.imread(str(root / "plates" / f"{n}.png")) for n in names}


def test_the_threaded_stream_gives_the_unthreaded_masks_and_flags(footage):
    root, data = footage
    names = data.camera_names
    plain_footage = _footage(root)
    # GrabCut included: its random start is seeded per call, not left to the thread's state
    plain = list(silhouette_stream(plain_footage, _plates(root, names), segmenter=BackgroundSegmenter()))
    threaded_footage = _footage(root)
    threaded = list(silhouette_stream(threaded_footage, _plates(root, names), segmenter=BackgroundSegmenter(), ahead=3))
    assert [f for f, _ in threaded] == [f for f, _ in plain] and len(plain) == data.n_frames
    for (_, a), (_, b) in zip(plain, threaded):
        assert all(np.array_equal(a[n], b[n]) for n in names)
    assert threaded_footage.quality.to_dict() == plain_footage.quality.to_dict()


def test_an_error_in_a_segmenting_thread_reaches_the_caller_and_the_threads_end(footage):
    root, data = footage
    before = threading.active_count()
    plates = _plates(root, data.camera_names)
    name = data.camera_names[1]
    plates[name] = cv2.resize(plates[name], None, fx=0.5, fy=0.5)  # the wrong size for its footage
    with pytest.raises(PipelineError, match=name):
        list(silhouette_stream(_footage(root), plates=plates, ahead=3))
    assert threading.active_count() == before
    # a caller that stops early stops the threads too
    stream = silhouette_stream(_footage(root), plates=_plates(root, data.camera_names), ahead=3)
    next(stream)
    stream.close()
    assert threading.active_count() == before


def test_the_stacked_root_solve_is_the_per_camera_one():
    cams = load_calibration(CALIB)
    rng = np.random.default_rng(3)
    body = rng.normal(size=(300, 3)) * [0.2, 0.2, 0.8]
    truth = np.array([0.3, -0.2, 0.9])
    world = body + truth
    stack = _CameraStack(cams)
    for cam, uv in zip(cams, stack.project(world)):
        np.testing.assert_allclose(uv, cam.project(world), atol=1e-9)
    obs = observations_from_points(cams, world)
    obs[cams[2].name].box[:] += 40  # one view that disagrees: dropped by both
    start = truth + [0.1, 0.05, -0.1]
    plain = RootRefiner().fit(cams, obs, body, start)
    stacked = RootRefiner(stacked=True).fit(cams, obs, body, start)
    assert plain.dropped == stacked.dropped == [cams[2].name]
    np.testing.assert_allclose(stacked.position, plain.position, atol=1e-6)
    np.testing.assert_allclose(plain.position, truth, atol=1e-4)
    assert stacked.residuals.keys() == plain.residuals.keys()
    for name in plain.residuals:
        assert abs(stacked.residuals[name] - plain.residuals[name]) < 1e-6


def test_the_shadow_test_on_the_candidates_box_is_the_whole_images():
    """A textured plate with a cast shadow (the plate dimmed, smoothly) and a dark cloth
    of the plate's hue (not dimmed: its own texture): the test restricted to the
    candidates' box decides every candidate as the whole image's test does."""
    rng = np.random.default_rng(5)
    height, width = 240, 136
    plate = np.clip(120 + 40 * rng.standard_normal((height, width, 3)), 0, 255).astype(np.float32)
    plate = cv2.GaussianBlur(plate, (0, 0), 1.0)
    frame = plate.copy()
    yy, xx = np.mgrid[:height, :width]
    shade = 1.0 - 0.45 * np.exp(-(((yy - 150) / 25.0) ** 2 + ((xx - 60) / 18.0) ** 2))
    frame *= shade[..., None]
    frame[60:100, 80:110] = 0.6 * plate[60:100, 80:110].mean(axis=(0, 1)) + 4 * rng.standard_normal((40, 30, 3))
    seg = BackgroundSegmenter(refine=None).fit_plates({"c": np.clip(plate, 0, 255).astype(np.uint8)})
    bg, img = seg._prepared("c", np.clip(frame, 0, 255).astype(np.uint8))
    sigma2 = np.square(bg.sigma(seg.noise_floor, seg.edge_shake))
    candidates = np.zeros((height, width), bool)
    candidates[50:190, 30:120] = True  # the shadow and the cloth, in a box that is not the image
    whole = seg.shadow_residual(img, bg, sigma2) < seg.shadow_texture_limit
    boxed = seg._textureless(img, bg, sigma2, candidates)
    assert whole[candidates].any() and not whole[candidates].all()
    assert np.array_equal(boxed[candidates], whole[candidates])
    assert not whole[60:100, 80:110].any() and whole[140:160, 50:70].all()


def test_skinning_only_the_kept_points_gives_the_same_points(trained):
    from pipeline.capture.apply_model import BodyPoints
    from pipeline.learn import open_model

    model = open_model(trained / "model")
    rng = np.random.default_rng(2)
    rotations = np.stack(
        [np.stack([cv2.Rodrigues(rng.normal(scale=0.3, size=3))[0] for _ in model.bone_names]) for _ in range(5)]
    )
    whole, kept = BodyPoints(model)(rotations), BodyPoints(model, skin_kept=True)(rotations)
    assert len(whole) == len(kept) == 5
    for a, b in zip(whole, kept):
        assert a.shape == b.shape and len(a) > 100
        np.testing.assert_allclose(b, a, atol=1e-9)


def test_realtime_from_ready_made_masks(trained, tmp_path):
    test = open_dataset(trained / "test")
    for cam in test.camera_names:
        (tmp_path / "masks" / cam).mkdir(parents=True)
        for fid, mask in zip(test.frame_ids, test.masks(cam)):
            cv2.imwrite(str(tmp_path / "masks" / cam / f"{int(fid):05d}.png"), mask)
    args = ["capture", trained / "model", "--cameras", CALIB, "--masks", tmp_path / "masks", "--fps", "30"]
    _ok(run_cli(*args, "--out", tmp_path / "default"))
    _ok(run_cli(*args, "--out", tmp_path / "realtime", "--realtime"))
    cam = test.camera_names[0]
    first = sorted((tmp_path / "default" / "masks" / cam).iterdir())[0].name
    full = cv2.imread(str(tmp_path / "default" / "masks" / cam / first), cv2.IMREAD_GRAYSCALE)
    half = cv2.imread(str(tmp_path / "realtime" / "masks" / cam / first), cv2.IMREAD_GRAYSCALE)
    assert (half.shape[0] * 2, half.shape[1] * 2) == full.shape
    skeleton = read_asf(tmp_path / "default" / "actor.asf")
    a = read_amc(tmp_path / "default" / "capture.amc", skeleton)
    b = read_amc(tmp_path / "realtime" / "capture.amc", skeleton)
    assert evaluate_motions(skeleton, a, b)["bone_axis_deg"] < 8.0
