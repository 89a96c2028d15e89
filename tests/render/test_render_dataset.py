"""The ``render`` command end to end: the dataset it writes, the joints of its poses inside
its silhouettes (bundled and unseen actor and rig), resuming after kill -9, corrupt
chunks, refused settings changes, out-of-view flags, placements, workers and colour.

Small on purpose: a few frames at 1/8 of the calibrated resolution.
"""

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from support import ASSETS, REPO, assert_refused, run_cli
from support.scenes import look_at, random_rig

from pipeline.actor.build import load_actor
from pipeline.cameras.calibration import load_calibration, save_calibration
from pipeline.cameras.camera import Camera
from pipeline.core import MARKER, made_by
from pipeline.core.axes import asf_to_world
from pipeline.core.errors import PipelineError
from pipeline.motion.acclaim import load_motion
from pipeline.motion.kinematics import forward_kinematics, root_translation
from pipeline.motion.training_poses import poses_from_motions, sample_synthetic_poses
from pipeline.render import dataset as ds
from pipeline.render.render_dataset import load_backgrounds
from pipeline.scan.body_variants import unseen_actor
from pipeline.scan.pointcloud import write_obj

RIG = ASSETS / "calib" / "pose2sim_Calib_scene.toml"
WALK = ASSETS / "cmu" / "02_01.amc"
HD_SIZES = ((1920, 1080), (1088, 1920), (1280, 720), (1440, 1080))


@pytest.fixture(scope="module")
def male(tmp_path_factory):
    out = tmp_path_factory.mktemp("actors") / "male"
    proc = run_cli(
        "actor",
        "build",
        "--mesh",
        ASSETS / "actors" / "male.obj",
        "--asf",
        ASSETS / "cmu" / "02.asf",
        "--out",
        out,
        "--no-blend",
    )
    assert proc.returncode == 0, proc.stderr
    return out


@pytest.fixture(scope="module")
def unseen(tmp_path_factory):
    """An actor the code has not seen: the female mesh with raised arms, longer legs, a
    non-uniform scale, Z-up and turned; fitted to another CMU template (subject 12)."""
    tmp = tmp_path_factory.mktemp("unseen")
    vertices, faces, _ = unseen_actor("female", lift_deg=30.0, leg_factor=1.06, scale=(1.1, 0.94, 1.05), yaw_deg=-50.0)
    write_obj(tmp / "unseen.obj", vertices, faces)
    proc = run_cli(
        "actor",
        "build",
        "--mesh",
        tmp / "unseen.obj",
        "--asf",
        ASSETS / "cmu" / "12.asf",
        "--out",
        tmp / "actor",
        "--no-blend",
    )
    assert proc.returncode == 0, proc.stderr
    return tmp / "actor"


def write_rig(path, cameras):
    save_calibration(path, cameras)
    return path


def render(*args, expect=0):
    proc = run_cli("render", *args)
    assert proc.returncode == expect, proc.stdout + proc.stderr
    return proc


def all_masks(dataset):
    return [dataset.masks(c) for c in dataset.camera_names]


def assert_same_dataset(a, b):
    assert a.camera_names == b.camera_names and a.image_sizes == b.image_sizes
    np.testing.assert_array_equal(a.frame_ids, b.frame_ids)
    for ma, mb in zip(all_masks(a), all_masks(b)):
        np.testing.assert_array_equal(ma, mb)
    np.testing.assert_array_equal(a.flags(), b.flags())
    np.testing.assert_array_equal(a.placements, b.placements)
    assert (a.path / "poses.amc").read_text() == (b.path / "poses.amc").read_text()
    assert (a.path / "cameras.json").read_text() == (b.path / "cameras.json").read_text()


def chunk_times(path):
    return {p.name: p.stat().st_mtime_ns for p in sorted((Path(path) / "chunks").glob("chunk_*.npz"))}


def world_points_of(dataset):
    """From the dataset's own files, per frame in world coordinates: the bone end points
    that the out-of-view flag is about, and the joints (where bones start)."""
    pose = forward_kinematics(dataset.skeleton, dataset.poses)
    offsets = dataset.placements[:, None, :]
    return asf_to_world(pose.ends) + offsets, asf_to_world(pose.starts) + offsets


def check_joints_in_silhouettes(dataset, min_views):
    """Every joint that projects into the image lies in the silhouette, within 1.5 px (the
    hands, fingers and toes are a pixel or less wide at 1/8 scale); returns the views
    fully in view."""
    ends, joints = world_points_of(dataset)
    flags = dataset.flags()
    checked, inside_fraction = 0, []
    for c, (cam, name) in enumerate(zip(dataset.cameras(), dataset.camera_names)):
        masks = dataset.masks(name)
        assert masks.shape == (dataset.n_frames, cam.height, cam.width)
        for f in range(dataset.n_frames):
            uv = cam.project(ends[f])
            in_view = (cam.in_image(uv) & (cam.to_camera(ends[f])[:, 2] > 0)).all()
            assert in_view == (not flags[f, c] & ds.FLAG_OUT_OF_VIEW)
            uv = cam.project(joints[f])
            seen = cam.in_image(uv) & (cam.to_camera(joints[f])[:, 2] > 0)
            if not seen.any():
                continue
            distance = cv2.distanceTransform((masks[f] == 0).astype(np.uint8), cv2.DIST_L2, 5)
            px = np.rint(uv[seen]).astype(int)
            d = distance[px[:, 1], px[:, 0]]
            assert d.max() <= 1.5, (name, f, d.max())
            inside_fraction.append(float((d == 0).mean()))
            checked += in_view
    assert checked >= min_views
    assert np.mean(inside_fraction) > 0.9
    return checked


@pytest.mark.parametrize("case", ["bundled", "unseen"])
def test_dataset_layout_poses_and_joints_inside_silhouettes(case, male, unseen, tmp_path):
    if case == "bundled":
        actor, rig, amc, frames = male, RIG, WALK, "1:121:40"
    else:  # another actor, template, motion and a random rig of 3-5 cameras
        rng = np.random.default_rng(11)
        cams = random_rig(int(rng.integers(0, 1000)), int(rng.integers(3, 6)), sizes=HD_SIZES, focal=(0.55, 0.8))
        actor, rig = unseen, write_rig(tmp_path / "rig.json", cams)
        amc, frames = ASSETS / "cmu" / "backflip.amc", "1:181:60"
    out = tmp_path / "ds"
    proc = render(
        "--actor",
        actor,
        "--cameras",
        rig,
        "--out",
        out,
        "--motion",
        amc,
        "--frames",
        frames,
        "--synthetic",
        5,
        "--chunk-size",
        3,
        "--seed",
        4,
    )
    assert "dataset" in proc.stdout
    dataset = ds.open_dataset(out)
    cams = load_calibration(rig)
    assert dataset.camera_names == [c.name for c in cams]
    assert dataset.image_sizes == [c.scaled(1 / 8).size for c in cams]
    # The stored poses are the requested ones (retargeted motion frames + sampled poses).
    a = load_actor(actor)
    expected = poses_from_motions(a.skeleton, [amc], frames=frames)
    n = expected.n_frames + 5
    assert expected.n_frames == 4
    synthetic = sample_synthetic_poses(a.skeleton, 5, bind=a.bind, seed=4, first_id=5)
    assert dataset.n_frames == n and dataset.manifest["n_chunks"] == 3
    np.testing.assert_array_equal(dataset.frame_ids, np.arange(1, n + 1))
    assert dataset.placements.shape == (n, 3) and dataset.flags().shape == (n, len(cams))
    assert dataset.sources[0] == f"{Path(amc).name}:1" and dataset.sources[4:] == ["synthetic"] * 5
    for name, values in dataset.poses.channels.items():
        want = np.concatenate([expected.motion.channels[name], synthetic.motion.channels[name]])
        np.testing.assert_allclose(values, want, atol=1e-5)
    np.testing.assert_allclose(dataset.placements, np.concatenate([expected.offsets, synthetic.offsets]), atol=1e-9)
    with pytest.raises(PipelineError, match="rendered without --rgb"):
        dataset.rgb(0)
    check_joints_in_silhouettes(dataset, min_views=9)


@pytest.fixture(scope="module")
def reference(male, tmp_path_factory):
    """A dataset rendered in one go; the arguments that made it (without --out)."""
    args = [
        "--actor",
        male,
        "--cameras",
        RIG,
        "--motion",
        WALK,
        "--frames",
        "1:300:10",
        "--synthetic",
        50,
        "--chunk-size",
        8,
    ]
    out = tmp_path_factory.mktemp("reference") / "ds"
    render(*args, "--out", out)
    return args, ds.open_dataset(out)


def test_a_killed_render_resumes_and_equals_one_go(reference, tmp_path):
    args, ref = reference
    out = tmp_path / "ds"
    command = [sys.executable, "-m", "pipeline", "render", *map(str, args), "--out", str(out)]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(command, cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    first = out / "chunks" / "chunk_00000.npz"
    deadline = time.monotonic() + 300
    try:
        while not first.exists():
            assert proc.poll() is None, "render exited before writing its first chunk"
            assert time.monotonic() < deadline, "no chunk within the timeout"
            time.sleep(0.005)
    finally:
        proc.kill()  # SIGKILL: no cleanup of any kind
        proc.wait()
    assert not json.loads((out / "manifest.json").read_text())["complete"]
    before = chunk_times(out)
    n_chunks = ref.manifest["n_chunks"]
    assert 1 <= len(before) < n_chunks
    with pytest.raises(ds.FileFormatError, match="incomplete"):
        ds.open_dataset(out)
    again = render(*args, "--out", out)
    assert f"resuming: {len(before)} of {n_chunks} chunks already rendered" in again.stdout
    after = chunk_times(out)
    assert len(after) == n_chunks
    assert all(after[name] == t for name, t in before.items())  # finished chunks untouched
    assert not list((out / "chunks").glob(".*.tmp"))
    assert_same_dataset(ds.open_dataset(out), ref)

    # A truncated chunk is found and rendered again; the others are kept.
    victim = out / "chunks" / "chunk_00002.npz"
    victim.write_bytes(victim.read_bytes()[: victim.stat().st_size // 2])
    before = chunk_times(out)
    again = render(*args, "--out", out)
    assert f"resuming: {n_chunks - 1} of {n_chunks}" in again.stdout
    after = chunk_times(out)
    changed = [name for name in after if after[name] != before[name]]
    assert changed == [victim.name]
    assert_same_dataset(ds.open_dataset(out), ref)


def test_other_settings_are_refused_unless_overwrite(reference, tmp_path):
    args, ref = reference
    out = tmp_path / "ds"
    shutil.copytree(ref.path, out)
    before = chunk_times(out)
    proc = render(*args, "--out", out, "--scale", 0.0625, expect=2)
    assert "other settings" in proc.stderr and "scale" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert chunk_times(out) == before
    proc = render(*args[:-2], "--chunk-size", 8, "--synthetic", 51, "--out", out, expect=2)
    assert "poses" in proc.stderr
    render(*args, "--out", out, "--scale", 0.0625, "--overwrite")
    small = ds.open_dataset(out)
    assert small.image_sizes == [(68, 120)] * 4 and small.n_frames == ref.n_frames
    # A folder that is not a dataset is not written into either.
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    proc = render(*args, "--out", other, expect=2)
    assert "was not made by 'render'" in proc.stderr and (other / "notes.txt").exists()
    proc = render(*args, "--out", other, "--overwrite", expect=2)
    assert "remove it yourself" in proc.stderr and (other / "notes.txt").read_text() == "mine"


def test_an_actor_built_again_in_the_same_folder_is_not_resumed_as_the_old_one(male, tmp_path):
    """The actor folder's contents are part of the settings, not only its path: silhouettes
    of the actor that was there before are not kept for the one there now."""
    actor = tmp_path / "actor"
    shutil.copytree(male, actor)
    args = ["--actor", actor, "--cameras", RIG, "--motion", WALK, "--frames", "1:300:50", "--out", tmp_path / "ds"]
    render(*args)
    first = all_masks(ds.open_dataset(tmp_path / "ds"))
    proc = run_cli("actor", "build", "--mesh", ASSETS / "actors" / "female.obj", "--asf", ASSETS / "cmu" / "02.asf",
                   "--out", actor, "--overwrite", "--no-blend")  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    proc = render(*args, expect=2)
    assert "other settings" in proc.stderr and "actor_files" in proc.stderr
    again = render(*args, "--overwrite")
    assert "resuming" not in again.stdout
    assert not np.array_equal(all_masks(ds.open_dataset(tmp_path / "ds")), first)


def test_an_earlier_versions_dataset_resumes_but_is_never_replaced(reference, tmp_path):
    """A dataset without the marker (rendered by a version from before markers) is
    resumed, since that only adds what is missing, but --overwrite does not clear it."""
    args, ref = reference
    out = tmp_path / "ds"
    shutil.copytree(ref.path, out)
    assert made_by(out) == "render"
    (out / MARKER).unlink()
    before = chunk_times(out)
    assert_refused(render(*args, "--out", out, "--scale", 0.0625, "--overwrite", expect=2), "remove it yourself")
    assert chunk_times(out) == before
    render(*args, "--out", out)
    assert chunk_times(out) == before and made_by(out) == "render"
    (tmp_path / "ds.npz").write_text("a file")
    assert_refused(render(*args, "--out", tmp_path / "ds.npz", expect=2), "is a file, expected a folder")
    empty = tmp_path / "empty"
    empty.mkdir()
    render(*args, "--out", empty)
    assert_same_dataset(ds.open_dataset(empty), ref)


@pytest.mark.parametrize("flag, value", [("--scale", "0"), ("--workers", "0"), ("--chunk-size", "0"), ("--mix", "-1")])
def test_render_refuses_numbers_out_of_range_in_one_line(male, tmp_path, flag, value):
    proc = run_cli("render", "--actor", male, "--cameras", RIG, "--out", tmp_path / "ds", "--synthetic", 5, flag, value)
    assert_refused(proc, f"argument {flag}:")
    assert not (tmp_path / "ds").exists()


def test_two_workers_give_the_same_dataset(reference, tmp_path):
    args, ref = reference
    render(*args, "--out", tmp_path / "ds", "--workers", 2)
    assert_same_dataset(ds.open_dataset(tmp_path / "ds"), ref)


def test_mask_rows_read_chunks_as_asked_and_keep_few(reference):
    """Frames read by row, forwards then backwards (as the refinement's passes read them):
    the same masks as the whole-camera arrays, each chunk read about once per pass, and
    never more than the cached chunks in memory."""
    _, ref = reference
    n, chunks = ref.n_frames, ref.manifest["n_chunks"]
    assert chunks >= 4
    order = [ref.camera_names[-1], ref.camera_names[0]]
    whole = [ref.masks(c) for c in order]
    rows = ref.mask_rows(order, cached_chunks=2)
    assert len(rows) == n and rows.chunk_reads == 0
    resident = []
    for f in [*range(n), *range(n - 1, -1, -1)]:
        row = rows[f]
        assert len(row) == 2 and all(np.array_equal(row[c], whole[c][f]) for c in range(2))
        resident.append(rows.resident_chunks)
    assert max(resident) == 2
    assert rows.chunk_reads == 2 * chunks - 2  # the last two chunks stay cached at the turn
    with pytest.raises(IndexError):
        rows[n]
    with pytest.raises(PipelineError, match="no camera 'nope'"):
        ref.mask_rows(["nope"])


def test_views_without_the_actor_are_flagged_not_fatal(male, tmp_path):
    size, K = (640, 480), [[500, 0, 320], [0, 500, 240], [0, 0, 1]]
    rig = [
        Camera("front", size, K, [-0.1, 0.01, 0, 0], *look_at([0, -4.0, 1.2], [0, 0, 0.9])),
        Camera("away", size, K, [], *look_at([0, -4.0, 1.2], [0, -8.0, 1.2])),  # actor behind
        Camera("close", size, K, [], *look_at([0, -0.9, 1.2], [0, 0, 1.2])),  # crops the actor
        Camera("aside", size, K, [], *look_at([3.0, -4.0, 1.2], [6.0, 0.0, 1.0])),
    ]
    out = tmp_path / "ds"
    proc = render(
        "--actor",
        male,
        "--cameras",
        write_rig(tmp_path / "rig.json", rig),
        "--out",
        out,
        "--synthetic",
        4,
        "--chunk-size",
        2,
    )
    assert "flagged:" in proc.stdout
    dataset = ds.open_dataset(out)
    flags = dataset.flags()
    front, away, close, aside = flags.T
    assert (front == 0).all()
    assert (away == ds.FLAG_OUT_OF_VIEW | ds.FLAG_EMPTY).all()
    assert (dataset.masks("away") == 0).all()
    assert ((close & ds.FLAG_OUT_OF_VIEW) != 0).all() and ((close & ds.FLAG_TOUCHES_BORDER) != 0).all()
    assert ((aside & ds.FLAG_OUT_OF_VIEW) != 0).all()
    assert (dataset.masks("close") > 0).mean() > 0.2


def test_motion_placement_follows_the_root_translation(male, tmp_path):
    # Cameras around the walk's path (not around the origin).
    skeleton, walk = load_motion(WALK)
    rows = [0, 90, 180, 270]
    root = asf_to_world(root_translation(skeleton, walk) * skeleton.scale)[rows]
    centre = root.mean(axis=0) * [1, 1, 0]
    rig = [
        Camera(
            f"c{i}",
            (960, 720),
            [[800, 0, 480], [0, 800, 360], [0, 0, 1]],
            [],
            *look_at(centre + [4.5 * np.cos(a), 4.5 * np.sin(a), 1.5], centre + [0, 0, 0.9]),
        )
        for i, a in enumerate((0.3, 2.0, 4.0))
    ]
    args = [
        "--actor",
        male,
        "--cameras",
        write_rig(tmp_path / "rig.json", rig),
        "--motion",
        WALK,
        "--frames",
        "1:271:90",
        "--chunk-size",
        2,
    ]
    render(*args, "--out", tmp_path / "motion", "--placement", "motion")
    moved = ds.open_dataset(tmp_path / "motion")
    np.testing.assert_allclose(moved.placements, 0.0)
    # The actor's root follows the take (retargeted onto the actor's leg length: the
    # horizontal path is the take's, the height the actor's own).
    assert np.ptp(root[:, :2], axis=0).max() > 0.5
    np.testing.assert_allclose(moved.world_roots[:, :2], root[:, :2], atol=0.1)
    check_joints_in_silhouettes(moved, min_views=12)
    render(*args, "--out", tmp_path / "centre")
    centred = ds.open_dataset(tmp_path / "centre")
    np.testing.assert_allclose(centred.world_roots[:, :2], 0.0, atol=1e-9)
    # Same poses, only moved: the silhouettes differ.
    assert not np.array_equal(moved.masks(0), centred.masks(0))


def test_rgb_frames_over_per_camera_backgrounds(male, tmp_path):
    cams = random_rig(21, 3, sizes=HD_SIZES, focal=(0.55, 0.8))
    rig = write_rig(tmp_path / "rig.json", cams)
    plates = tmp_path / "plates"
    plates.mkdir()
    rng = np.random.default_rng(5)
    for cam in cams:  # at half the calibrated size: resized to the render's
        image = rng.integers(0, 256, (cam.height // 2, cam.width // 2, 3), dtype=np.uint8)
        cv2.imwrite(str(plates / f"{cam.name}.png"), image)
    args = ["--actor", male, "--cameras", rig, "--synthetic", 3, "--chunk-size", 2]
    render(*args, "--out", tmp_path / "rgb", "--rgb", "--background", plates)
    render(*args, "--out", tmp_path / "masks")
    coloured, plain = ds.open_dataset(tmp_path / "rgb"), ds.open_dataset(tmp_path / "masks")
    backgrounds = load_backgrounds(plates, [c.scaled(1 / 8) for c in cams])
    for c, name in enumerate(coloured.camera_names):
        frames, masks = coloured.rgb(name), coloured.masks(name)
        w, h = coloured.image_sizes[c]
        assert frames.shape == (3, h, w, 3) and frames.dtype == np.uint8
        np.testing.assert_array_equal(masks, plain.masks(name))
        outside = masks == 0
        np.testing.assert_array_equal(frames[outside], np.broadcast_to(backgrounds[c], frames.shape)[outside])
        assert (masks > 0).sum() > 300
        assert (frames[masks > 0] != np.broadcast_to(backgrounds[c], frames.shape)[masks > 0]).any(-1).mean() > 0.9
    # Bad or missing backgrounds are reported before anything is rendered.
    (plates / "cam1.png").unlink()
    proc = render(*args, "--out", tmp_path / "bad", "--rgb", "--background", plates, expect=2)
    assert "cam1" in proc.stderr and not (tmp_path / "bad").exists()
    proc = render(*args, "--out", tmp_path / "bad", "--background", "#102030", expect=2)
    assert "--rgb" in proc.stderr


def test_background_specs():
    cams = [Camera("a", (8, 6), np.diag([5.0, 5.0, 1.0])), Camera("b", (4, 4), np.diag([5.0, 5.0, 1.0]))]
    (grey,) = {tuple(map(tuple, b.reshape(-1, 3)))[0] for b in load_backgrounds("#102030", cams)}
    assert grey == (16, 32, 48)
    assert [b.shape for b in load_backgrounds("1,2,3", cams)] == [(6, 8, 3), (4, 4, 3)]
    for bad in ("#12345", "1,2", "300,0,0", "no-such-file.png"):
        with pytest.raises(PipelineError, match="--background"):
            load_backgrounds(bad, cams)


def test_pose_identity_ignores_last_bit_rounding_but_not_real_changes():
    """The same take loaded twice may differ in the last bit (BLAS rounding); a resumed
    render must still recognise its poses, and a real change must still be seen."""
    from pipeline.motion.acclaim import Motion
    from pipeline.motion.training_poses import PoseSet
    from pipeline.render.render_dataset import pose_bytes

    skel, walk = load_motion(ASSETS / "cmu" / "02_01.amc")
    motion = walk.select(np.arange(0, 40, 4))
    base = PoseSet(skel, motion, np.zeros((motion.n_frames, 3)), [str(i) for i in motion.frame_ids])
    ulp = {k: np.nextafter(v, np.inf) for k, v in motion.channels.items()}
    nudged = PoseSet(skel, Motion(motion.frame_ids.copy(), ulp), base.offsets + 1e-17, base.sources)
    assert pose_bytes(nudged) == pose_bytes(base)
    moved = {k: v.copy() for k, v in motion.channels.items()}
    moved["lhumerus"][3, 0] += 1e-6
    changed = PoseSet(skel, Motion(motion.frame_ids.copy(), moved), base.offsets, base.sources)
    assert pose_bytes(changed) != pose_bytes(base)
