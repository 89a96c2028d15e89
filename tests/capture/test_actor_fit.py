"""``actor fit``: a performer built otherwise than the actor (longer legs and neck, thinner
arms, a stouter trunk) is filmed; the take captured with the actor's model reshapes the
actor towards the performer, and the reshaped actor explains the masks better."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest
from support import ASSETS, assert_refused, run_bpy, run_cli

from pipeline.actor.build import load_actor
from pipeline.actor.proportions import BodyShape, reshaped_actor
from pipeline.cameras import load_calibration
from pipeline.capture.actor_fit import BodyShapeFit, camera_correction, corrected_camera
from pipeline.core import asf_to_world
from pipeline.motion.acclaim import load_motion
from pipeline.render import RasterRenderer

CALIB = ASSETS / "calib" / "pose2sim_Calib_scene.toml"
TRUTH = BodyShape({"legs": 1.08, "neck": 1.15}, {"arms": 0.8, "trunk": 1.12})


def _ok(proc):
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    return proc


@pytest.fixture(scope="module")
def filmed(trained):
    """The actor, the walk on the spot where the rig looks, the rig at the capture's
    working size (1/4) and the performer's masks of it."""
    actor = load_actor(trained / "actor")
    performer = reshaped_actor(actor, TRUTH)
    skeleton, walk = load_motion(ASSETS / "cmu" / "02_01.amc")
    walk = actor.motion_for(walk.select(np.arange(2, 300, 37)), skeleton)
    root = walk.channels["root"]
    for dof in ("tx", "tz"):  # ASF: y is up
        root[:, actor.skeleton.channel_layout()["root"].index(dof)] = 0.0
    cameras = [c.scaled(0.25) for c in load_calibration(CALIB)]
    renderer = RasterRenderer(cameras)
    masks = [renderer.render(v, performer.faces) for v in asf_to_world(performer.pose_vertices(walk))]
    return actor, walk, cameras, masks


def test_given_the_poses_the_shape_fit_finds_the_performers_build(filmed):
    actor, walk, cameras, masks = filmed
    fit = BodyShapeFit(passes=0).fit(actor, walk, cameras, masks)
    found, truth = fit.shape_.to_dict(), TRUTH.to_dict()
    for kind, part, tolerance in [("length", "legs", 0.03), ("length", "neck", 0.06), ("thickness", "trunk", 0.05)]:
        assert abs(found[kind][part] - truth[kind][part]) < tolerance, (kind, part, found)
    # an arm is a few pixels wide here: its thinning shows, not all of it
    assert found["thickness"]["arms"] < 0.97, found
    unchanged = [found["length"][p] for p in ("arms", "spine", "shoulders", "hips")]
    assert np.abs(np.array(unchanged) - 1).max() < 0.03, found
    assert np.abs(fit.shift_).max() < 0.01
    assert fit.cost_[-1][1] < 0.3 * fit.cost_[0][0]


def _image_errors(actor, fit, rig, performer_vertices) -> list[float]:
    """Per camera, the mean distance (px) between where the fitted body's first frame is seen
    by the fitted cameras and where the performer's is seen by the true ones (``rig``): the
    cameras and the body may move together without changing an image, so only this is fixed."""
    seen = asf_to_world(reshaped_actor(actor, fit.shape_).pose_vertices(fit.motion_.select([0])))[0]
    return [
        float(np.linalg.norm(found.project(seen) - true.project(performer_vertices), axis=1).mean())
        for found, true in zip(fit.cameras_, rig)
    ]


def test_a_camera_whose_calibration_is_a_little_off_is_corrected_with_the_shape(filmed):
    actor, walk, cameras, masks = filmed
    turn_and_move = [0.004, -0.006, 0.002, 0.03, -0.02, 0.01]
    off = corrected_camera(cameras[1], turn_and_move)
    np.testing.assert_allclose(camera_correction(cameras[1], off), turn_and_move, atol=1e-9)
    given = [cameras[0], off, *cameras[2:]]
    performer = asf_to_world(reshaped_actor(actor, TRUTH).pose_vertices(walk.select([0])))[0]

    held = BodyShapeFit(passes=0).fit(actor, walk, given, masks)
    assert all(a is b for a, b in zip(held.cameras_, given))
    before = _image_errors(actor, held, cameras, performer)
    assert before[1] > 2.0, before

    fit = BodyShapeFit(passes=0, cameras=True).fit(actor, walk, given, masks)
    after = _image_errors(actor, fit, cameras, performer)
    assert after[1] < 0.4 * before[1], (before, after)
    assert max(after) < 1.2, (before, after)
    assert abs(fit.shape_.to_dict()["length"]["legs"] - 1.08) < 0.03


@pytest.fixture(scope="module")
def take(trained, filmed, tmp_path_factory):
    """The performer's masks captured with the actor's model."""
    folder = tmp_path_factory.mktemp("actor_fit")
    _, walk, cameras, masks = filmed
    for cam in cameras:
        (folder / "masks" / cam.name).mkdir(parents=True)
    for frame, row in zip(walk.frame_ids, masks):
        for cam, mask in zip(cameras, row):
            cv2.imwrite(str(folder / "masks" / cam.name / f"{int(frame):05d}.png"), mask)
    _ok(
        run_cli(
            "capture", trained / "model", "--cameras", CALIB, "--masks", folder / "masks",
            "--out", folder / "take", "--refine", "--refine-passes", "1",
        )
    )  # fmt: skip
    return folder / "take"


def test_the_fitted_actor_moves_towards_the_performer_and_explains_the_masks_better(trained, take, tmp_path):
    out = tmp_path / "fitted"
    proc = _ok(
        run_cli(
            "actor", "fit", trained / "actor", "--take", take, "--cameras", CALIB, "--out", out, "--no-blend",
            "--refine-cameras",
        )
    )  # fmt: skip
    assert "pooled IoU" in proc.stdout and "cameras corrected" in proc.stdout
    record = json.loads((out / "fit_report.json").read_text())["proportions"]
    assert record["iou"] > record["iou_before"] + 0.03, record
    length, thickness = record["length"], record["thickness"]
    # the parts that were changed most move the right way, from poses captured on the
    # wrong body and refined with it
    assert length["legs"] > 1.02 and length["neck"] > 1.03, record
    assert thickness["trunk"] > 1.03, record
    # and the result is an actor like any other
    fitted = load_actor(out)
    assert fitted.vertices.shape == load_actor(trained / "actor").vertices.shape
    assert (out / "actor.asf").is_file() and not (out / "actor.blend").exists()
    # the rig, corrected: every camera of the calibration, none moved far (it was right)
    corrected = {c.name: c for c in load_calibration(out / record["calibration"])}
    given = {c.name: c for c in load_calibration(CALIB)}
    assert set(corrected) == set(given) == set(record["camera_corrections"])
    for name, cam in corrected.items():
        assert np.linalg.norm(cam.centre - given[name].centre) < 0.05, name
        assert record["camera_corrections"][name]["turn_deg"] < 0.5, record["camera_corrections"]
        np.testing.assert_allclose(cam.K, given[name].K)


def test_a_folder_without_masks_or_a_calibration_without_its_cameras_is_refused(trained, take, tmp_path):
    bare = tmp_path / "bare"
    shutil.copytree(take, bare, ignore=shutil.ignore_patterns("masks"))
    proc = run_cli("actor", "fit", trained / "actor", "--take", bare, "--cameras", CALIB, "--out", tmp_path / "a")
    assert_refused(proc, "no masks")
    assert not (tmp_path / "a").exists()

    other = tmp_path / "other.toml"
    text = CALIB.read_text().replace("int_cam04_img", "int_cam09_img")
    other.write_text(text)
    proc = run_cli("actor", "fit", trained / "actor", "--take", take, "--cameras", other, "--out", tmp_path / "b")
    assert_refused(proc, "int_cam04_img")
    assert not (tmp_path / "b").exists()

    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    proc = run_cli("actor", "fit", trained / "actor", "--take", take, "--cameras", CALIB, "--out", mine)
    assert_refused(proc, "not made by 'actor fit'")
    assert (mine / "notes.txt").read_text() == "keep"


def test_fit_actor_in_blender_adds_the_fitted_actor_and_hides_the_one_it_came_from(trained, take, tmp_path):
    """The panel's Fit Actor to Take in real bpy (background mode: the operator waits)."""
    out = tmp_path / "fitted"
    result = run_bpy(
        f"""
import blender_addon
from blender_addon.ops_actor import append_actor
blender_addon.register()
bpy.ops.wm.read_factory_settings(use_empty=True)
rig, meshes = append_actor(bpy.context, {str(trained / "actor" / "actor.blend")!r})
rig["actor_dir"] = {str(trained / "actor")!r}
bpy.context.view_layer.objects.active = rig
r = bpy.ops.mocap.fit_actor(take_dir={str(take)!r}, calibration={str(CALIB)!r}, directory={str(out)!r}, passes=1,
                            refine_cameras=True)
new = bpy.context.active_object
from blender_addon.ops_actor import fit_command
emit({{"result": list(r), "type": new.type, "dir": new.get("actor_dir"), "old_hidden": rig.hide_get(),
      "armatures": len([o for o in bpy.data.objects if o.type == 'ARMATURE']),
      "plain": fit_command("py", "A", "T", "C.toml", "O")}})
""",
        timeout=900,
    )
    assert result["result"] == ["FINISHED"] and result["type"] == "ARMATURE"
    assert result["dir"] == str(out) and result["old_hidden"] and result["armatures"] == 2
    assert (out / "actor.blend").is_file()
    record = json.loads((out / "fit_report.json").read_text())["proportions"]
    assert record["passes"] == 1 and set(record["camera_corrections"]) == {c.name for c in load_calibration(CALIB)}
    assert (out / "calibration.toml").is_file()
    assert "--refine-cameras" not in result["plain"]
