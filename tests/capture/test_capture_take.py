"""train → predict → capture on a small actor, rig and take, through the real CLI."""

import json
import shutil

import cv2
import numpy as np
from support import ASSETS, WALK_BACKGROUND_BGR, render_colour_walk, run_bpy, run_cli

from pipeline.capture.take_footage import mask_path
from pipeline.render.dataset import open_dataset

CALIB = ASSETS / "calib" / "pose2sim_Calib_scene.toml"


def _ok(proc):
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    return proc


def _evaluate(root, estimate):
    proc = _ok(run_cli("evaluate", "--asf", root / "test" / "actor.asf", root / "test" / "poses.amc", estimate))
    return json.loads(proc.stdout)


def test_predict_scores_a_held_out_take(trained):
    _ok(
        run_cli(
            "predict",
            trained / "model",
            trained / "test",
            "--out",
            trained / "est.amc",
            "--quality",
            trained / "q.json",
        )
    )
    report = _evaluate(trained, trained / "est.amc")
    assert report["frames"] == open_dataset(trained / "test").n_frames
    # In-between frames of a take seen in training: neighbours are close in pose.
    assert report["bone_axis_deg"] < 8.0
    quality = json.loads((trained / "q.json").read_text())
    assert len(quality["distance_ratio"]) == report["frames"]


def test_model_baselines_train_and_load(trained):
    _ok(run_cli("train", trained / "train", "--out", trained / "model_knn", "--method", "pca-knn"))
    _ok(run_cli("predict", trained / "model_knn", trained / "test", "--out", trained / "knn.amc"))
    assert _evaluate(trained, trained / "knn.amc")["bone_axis_deg"] < 15.0
    proc = run_cli("train", trained / "train", "--out", trained / "bad", "--method", "ridge", "--k-lle", "3")
    assert proc.returncode == 2 and "--k-lle" in proc.stderr


def _write_masks(dataset, folder, drop=None, blank=None, resize=None, limit=None):
    for cam in dataset.camera_names:
        (folder / cam).mkdir(parents=True)
        for fid, mask in list(zip(dataset.frame_ids, dataset.masks(cam)))[:limit]:
            if drop == (cam, int(fid)):
                continue
            if blank == (cam, int(fid)):
                mask = np.zeros_like(mask)
            if resize:
                mask = cv2.resize(mask, None, fx=resize, fy=resize, interpolation=cv2.INTER_NEAREST)
            cv2.imwrite(str(folder / cam / f"{int(fid):05d}.png"), mask)


def test_capture_from_masks_with_gaps_and_a_blend(trained, tmp_path):
    test = open_dataset(trained / "test")
    fid = int(test.frame_ids[5])
    cams = test.camera_names
    _write_masks(test, tmp_path / "masks", drop=(cams[1], fid), blank=(cams[2], int(test.frame_ids[7])), resize=2.0)
    blend = tmp_path / "scene.blend"
    take = tmp_path / "take"
    proc = _ok(
        run_cli(
            "capture",
            trained / "model",
            "--cameras",
            CALIB,
            "--masks",
            tmp_path / "masks",
            "--out",
            take,
            "--blend",
            blend,
            "--fps",
            "20",
        )
    )
    summary = json.loads(proc.stdout)
    assert summary["frames"] == test.n_frames and summary["views_missing"] == 2
    for name in ("capture.amc", "capture_raw.amc", "actor.asf", "capture.bvh", "quality.json"):
        assert (take / name).is_file()
    assert len(list((take / "masks" / cams[1]).glob("*.png"))) == test.n_frames - 1
    quality = json.loads((take / "quality.json").read_text())
    # masks written at twice the calibrated size: an exact uniform scale, recorded
    assert quality["footage"]["cameras"][cams[0]]["decision"] == "scaled"
    assert quality["footage"]["fps"] == 20 and quality["footage"]["fps_source"] == "given"
    frame = next(f for f in quality["frames"] if f["frame"] == fid)
    assert frame["cameras"][cams[1]]["silhouette"] is False and "missing" in frame["cameras"][cams[1]]["flags"]
    raw = _evaluate(trained, take / "capture_raw.amc")
    assert raw["bone_axis_deg"] < 10.0
    info = run_bpy(f"""
bpy.ops.wm.open_mainfile(filepath={str(blend)!r})
rigs = [o for o in bpy.data.objects if o.type == 'ARMATURE']
emit({{"rigs": len(rigs), "meshes": len([o for o in bpy.data.objects if o.type == 'MESH']),
      "cameras": len([o for o in bpy.data.objects if o.type == 'CAMERA']),
      "action": rigs[0].animation_data.action.name, "actions": len(bpy.data.actions)}})
""")
    assert info["rigs"] == 1 and info["meshes"] == 1 and info["cameras"] == 4
    # Capturing again into the same .blend updates it: same rig, one more action.
    _ok(
        run_cli(
            "capture",
            trained / "model",
            "--cameras",
            CALIB,
            "--masks",
            tmp_path / "masks",
            "--out",
            tmp_path / "take2",
            "--blend",
            blend,
            "--smooth",
            "0",
        )
    )
    again = run_bpy(f"""
bpy.ops.wm.open_mainfile(filepath={str(blend)!r})
emit({{"rigs": len([o for o in bpy.data.objects if o.type == 'ARMATURE']), "actions": len(bpy.data.actions)}})
""")
    assert again["rigs"] == 1 and again["actions"] == info["actions"] + 1


def test_capture_refuses_bad_input_cleanly(trained, tmp_path):
    test = open_dataset(trained / "test")
    _write_masks(test, tmp_path / "masks")
    shutil.rmtree(tmp_path / "masks" / test.camera_names[3])
    proc = run_cli(
        "capture", trained / "model", "--cameras", CALIB, "--masks", tmp_path / "masks", "--out", tmp_path / "t"
    )
    assert proc.returncode == 2 and test.camera_names[3] in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "t").exists()
    proc = run_cli(
        "capture", tmp_path / "nomodel", "--cameras", CALIB, "--masks", tmp_path / "masks", "--out", tmp_path / "t"
    )
    assert proc.returncode == 2 and "nomodel" in proc.stderr
    (trained / "model" / "training.json").rename(tmp_path / "training.json")
    try:
        proc = run_cli("predict", trained / "model", trained / "test", "--out", tmp_path / "x.amc")
        assert proc.returncode == 2 and "training.json" in proc.stderr
    finally:
        (tmp_path / "training.json").rename(trained / "model" / "training.json")


def test_capture_from_colour_videos_and_learned_background(trained, tmp_path):
    """Colour footage as one video per camera; the background is learned from its first frames."""
    data = render_colour_walk(trained / "actor", CALIB, tmp_path / "rgb", "100:160:3")
    videos = []
    for cam in data.camera_names:
        frames = data.rgb(cam)
        path = tmp_path / f"{cam}.avi"
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 20, (frames.shape[2], frames.shape[1]))
        for _ in range(5):  # a clean plate: the empty scene before the actor walks in
            writer.write(np.full_like(frames[0], WALK_BACKGROUND_BGR))
        for image in frames:
            writer.write(cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
        writer.release()
        videos.append(f"{cam}={path}")
    proc = _ok(
        run_cli(
            "capture",
            trained / "model",
            "--cameras",
            CALIB,
            "--videos",
            *videos,
            "--background-frames",
            "5",
            "--out",
            tmp_path / "take",
            "--fps",
            "40",
        )
    )
    summary = json.loads(proc.stdout)
    assert summary["frames"] == data.n_frames + 5
    quality = json.loads((tmp_path / "take" / "quality.json").read_text())
    # --fps wins over the videos' own 20 fps, and both are recorded
    assert quality["footage"]["fps"] == 40 and quality["footage"]["video_fps"][data.camera_names[0]] == 20
    empty_plate_frames = [f for f in quality["frames"][:5]]
    assert all(not any(c["silhouette"] for c in f["cameras"].values()) for f in empty_plate_frames)
    seen = [f for f in quality["frames"][5:] if all(c["silhouette"] for c in f["cameras"].values())]
    assert len(seen) >= 0.9 * data.n_frames


def test_capture_carves_out_a_bystander_that_one_camera_sees(trained, tmp_path):
    """A second person walks beside the performer in one camera only: the background
    subtraction keeps her, --carve drops her there and leaves that view unflagged."""
    EMPTY = 5
    data = render_colour_walk(trained / "actor", CALIB, tmp_path / "rgb", "100:220:4")
    cams = data.camera_names
    by_cam = cams[1]
    videos, bystander = [], {}
    for cam in cams:
        frames = data.rgb(cam).copy()
        if cam == by_cam:
            masks = data.masks(cam) > 0
            shift = frames.shape[2] // 3
            for i in range(len(frames)):
                j = len(frames) - 1 - i  # she walks the other way
                put = np.roll(masks[j], shift, axis=1) & ~masks[i]
                put[:, :shift] = False  # no wrapping round the image
                frames[i][put] = np.roll(data.rgb(cam)[j], shift, axis=1)[put]
                bystander[i] = put
        path = tmp_path / f"{cam}.avi"
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25, (frames.shape[2], frames.shape[1]))
        for _ in range(EMPTY):  # the empty scene before the two walk in
            writer.write(np.full_like(frames[0], WALK_BACKGROUND_BGR))
        for image in frames:
            writer.write(cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
        writer.release()
        videos.append(f"{cam}={path}")
    assert np.mean([b.sum() for b in bystander.values()]) > 0.5 * (data.masks(by_cam) > 0).sum(axis=(1, 2)).mean()
    args = ["capture", trained / "model", "--cameras", CALIB, "--videos", *videos, "--background-frames", str(EMPTY)]
    _ok(run_cli(*args, "--carve", "--out", tmp_path / "take"))
    _ok(run_cli(*args, "--out", tmp_path / "uncarved"))

    def bystander_kept(take):
        kept = []
        for i, put in bystander.items():
            mask = cv2.imread(str(mask_path(take / "masks", by_cam, i + EMPTY)), cv2.IMREAD_GRAYSCALE)
            mask = cv2.resize(mask, (put.shape[1], put.shape[0]), interpolation=cv2.INTER_NEAREST) > 0
            kept.append((mask & put).sum() / max(1, put.sum()))
        return float(np.mean(kept))

    assert bystander_kept(tmp_path / "uncarved") > 0.8  # the subtraction alone keeps her
    assert bystander_kept(tmp_path / "take") < 0.1
    quality = json.loads((tmp_path / "take" / "quality.json").read_text())
    failed = [f for f in quality["frames"][EMPTY:] if "segmentation_failed" in f["cameras"][by_cam].get("flags", [])]
    assert len(failed) <= 0.1 * len(bystander)
    assert quality["summary"]["iou"][by_cam] > 0.5


def test_capture_handles_an_all_white_mask_and_refuses_a_wrong_aspect(trained, tmp_path):
    test = open_dataset(trained / "test")
    cams = test.camera_names
    _write_masks(test, tmp_path / "masks")
    white = np.full(test.masks(cams[0])[0].shape, 255, np.uint8)
    cv2.imwrite(str(tmp_path / "masks" / cams[0] / f"{int(test.frame_ids[3]):05d}.png"), white)
    proc = _ok(
        run_cli(
            "capture", trained / "model", "--cameras", CALIB, "--masks", tmp_path / "masks", "--out", tmp_path / "take"
        )
    )
    quality = json.loads((tmp_path / "take" / "quality.json").read_text())
    frame = next(f for f in quality["frames"] if f["frame"] == int(test.frame_ids[3]))
    assert "too_large" in frame["cameras"][cams[0]]["flags"]
    assert json.loads(proc.stdout)["frames"] == test.n_frames
    wide = tmp_path / "wide"
    _write_masks(test, wide)
    for path in (wide / cams[2]).glob("*.png"):
        image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        cv2.imwrite(str(path), cv2.resize(image, (image.shape[1] * 2, image.shape[0])))
    proc = run_cli("capture", trained / "model", "--cameras", CALIB, "--masks", wide, "--out", tmp_path / "t2")
    assert proc.returncode == 2 and cams[2] in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "t2").exists()


def test_the_refiner_searches_limbs_over_the_models_training_poses(trained):
    from pipeline.capture.apply_model import refiner_for_model
    from pipeline.learn.training import open_model

    model = open_model(trained / "model")
    refiner = refiner_for_model(model, part_candidates=30)
    # arms and legs, each with distinct configurations of the training poses
    assert len(refiner.parts_) == 4
    n_poses = len(model.estimator.node_rotations_)
    for cols, values, moving, _ in refiner.parts_:
        assert len(values) == min(30, n_poses) and len(np.unique(values.round(6), axis=0)) == len(values)
        assert 0 < moving.sum() < len(moving)
    assert refiner_for_model(model, part_candidates=0).parts_ == []
    off = refiner_for_model(model, search=False)  # predict/capture --no-refine-search
    assert off.parts_ == [] and not off.search_orientation and off.heading_window == 0


def test_predict_with_refinement_improves_a_poor_estimate(trained, tmp_path):
    # Pirouette frames were never trained on: the retrieved poses are far off, and fitting
    # them to the silhouettes must bring them closer.
    _ok(
        run_cli(
            "render",
            "--actor",
            trained / "actor",
            "--cameras",
            CALIB,
            "--out",
            tmp_path / "few",
            "--motion",
            ASSETS / "cmu" / "pirouette.amc",
            "--frames",
            "100:400:100",
            "--scale",
            "0.0625",
        )
    )
    _ok(
        run_cli(
            "predict",
            trained / "model_knn" if (trained / "model_knn").exists() else trained / "model",
            tmp_path / "few",
            "--out",
            tmp_path / "plain.amc",
        )
    )
    _ok(
        run_cli(
            "predict",
            trained / "model_knn" if (trained / "model_knn").exists() else trained / "model",
            tmp_path / "few",
            "--out",
            tmp_path / "refined.amc",
            "--refine",
        )
    )

    def score(path):
        proc = _ok(run_cli("evaluate", "--asf", tmp_path / "few" / "actor.asf", tmp_path / "few" / "poses.amc", path))
        return json.loads(proc.stdout)

    _ok(
        run_cli(
            "predict",
            trained / "model",
            tmp_path / "few",
            "--out",
            tmp_path / "quick.amc",
            "--refine",
            "--refine-passes",
            "1",
            "--no-refine-search",
            "--refine-starts",
            "2",
        )
    )
    plain, refined = score(tmp_path / "plain.amc"), score(tmp_path / "refined.amc")
    assert refined["frames"] == plain["frames"] == score(tmp_path / "quick.amc")["frames"] == 4
    assert plain["bone_axis_deg"] > 10.0
    assert refined["bone_axis_deg"] < plain["bone_axis_deg"] - 2.0
    bad = run_cli(
        "predict",
        trained / "model",
        tmp_path / "few",
        "--out",
        tmp_path / "none.amc",
        "--refine",
        "--refine-passes",
        "0",
    )
    assert bad.returncode == 2 and "passes" in bad.stderr and "Traceback" not in bad.stderr
    assert not (tmp_path / "none.amc").exists()


def test_capture_refuses_footage_that_does_not_match_its_calibration(trained, tmp_path):
    """Videos 8 columns narrower than the calibration, videos at other rates or lengths,
    unknown cameras: one line naming the camera and what to do, no traceback, no take."""
    test = open_dataset(trained / "test")
    cams = test.camera_names

    def videos(size_of, fps_of=lambda c: 30, frames_of=lambda c: 2):
        out = []
        for cam in cams:
            path = tmp_path / f"{cam}_{size_of(cam)[0]}_{fps_of(cam)}_{frames_of(cam)}.avi"
            writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps_of(cam), size_of(cam))
            for _ in range(frames_of(cam)):
                writer.write(np.full((size_of(cam)[1], size_of(cam)[0], 3), 90, np.uint8))
            writer.release()
            out.append(f"{cam}={path}")
        return out

    def refused(*extra, words):
        proc = run_cli(
            "capture",
            trained / "model",
            "--cameras",
            CALIB,
            "--background-frames",
            "1",
            "--out",
            tmp_path / "t",
            *extra,
        )
        assert proc.returncode == 2, proc.stderr[-2000:]
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
        for word in words:
            assert word in lines[0], lines[0]
        assert not (tmp_path / "t").exists()

    exact = videos(lambda c: (136, 240))  # the calibration's 1088x1920 at 1/8: an exact scale
    narrow = videos(lambda c: (1080, 1920) if c == cams[1] else (136, 240))
    refused("--videos", *narrow, words=[cams[1], "1080x1920", "1088x1920", f"--reference {cams[1]}=FILE"])
    rates = videos(lambda c: (136, 240), fps_of=lambda c: 60 if c == cams[2] else 30)
    refused("--videos", *rates, words=[cams[2], "60 fps", "30 fps"])
    lengths = videos(lambda c: (136, 240), frames_of=lambda c: 3 if c == cams[0] else 2)
    refused("--videos", *lengths, words=[f"{cams[0]} has 3 frames", "--trim"])
    refused("--videos", *exact, "--offset", "nocam=2", words=["'nocam'", cams[0]])
    refused("--videos", *exact, "--offset", f"{cams[0]}=x", words=["--offset expects CAMERA=FRAMES"])
