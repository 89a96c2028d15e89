"""No data loss and errors before work, for ``train``, ``predict`` and ``capture``: a folder
of the user's is never replaced, a verb's own output only with --overwrite, a file is not
a folder, and bad numbers or a bad --blend stop the command before it reads anything."""

import json
import time

import pytest
from support import ASSETS, assert_refused, ok, run_cli, users_folder, write_masks

from pipeline.core import MARKER, made_by
from pipeline.render.dataset import open_dataset

CALIB = ASSETS / "calib" / "pose2sim_Calib_scene.toml"


def _train(trained, out, *extra):
    return run_cli("train", trained / "train", "--out", out, "--method", "pca-knn", *extra)


def test_train_keeps_the_users_folder_and_replaces_its_own_only_with_overwrite(trained, tmp_path):
    mine = users_folder(tmp_path / "mine")
    assert_refused(_train(trained, mine), str(mine), "not made by 'train'", "remove it yourself")
    assert_refused(_train(trained, mine, "--overwrite"), "remove it yourself")
    assert sorted(p.name for p in mine.iterdir()) == ["notes.txt"]

    model = tmp_path / "model"
    model.mkdir()  # an empty folder is accepted
    ok(_train(trained, model))
    assert made_by(model) == "train" and (model / "training.json").is_file()
    (model / "stale.txt").write_text("from the earlier model")
    assert_refused(_train(trained, model), "earlier 'train' output", "--overwrite")
    assert (model / "stale.txt").exists()
    ok(_train(trained, model, "--overwrite"))
    assert not (model / "stale.txt").exists() and (model / "training.json").is_file()

    (tmp_path / "model.txt").write_text("a file")
    assert_refused(_train(trained, tmp_path / "model.txt"), "is a file, expected a folder")
    assert (tmp_path / "model.txt").read_text() == "a file"


@pytest.mark.parametrize(
    "flag, value",
    [
        ("--k-lle", "0"),
        ("--k-gen", "0"),
        ("--k-gen", "-1"),
        ("--n-components", "0"),
        ("--ratio", "0"),
        ("--ratio", "1.5"),
        ("--mu", "-1"),
        ("--size", "0"),
        ("--synthetic", "-3"),
        ("--k-lle", "many"),
        ("--mu", "nan"),
    ],
)
def test_train_refuses_numbers_out_of_range_in_one_line(trained, tmp_path, flag, value):
    proc = run_cli("train", trained / "train", "--out", tmp_path / "m", flag, value)
    assert_refused(proc, f"argument {flag}:", value)
    assert not (tmp_path / "m").exists()


def test_predict_replaces_an_existing_estimate_only_with_overwrite(trained, tmp_path):
    estimate = tmp_path / "estimate.amc"
    estimate.write_text("my edited estimate")
    args = ["predict", trained / "model", trained / "test", "--out", estimate]
    assert_refused(run_cli(*args), "estimate.amc exists", "--overwrite")
    assert estimate.read_text() == "my edited estimate"
    assert_refused(run_cli(*args[:-1], tmp_path), "is a folder, expected a file")
    (tmp_path / "q.json").write_text("{}")
    proc = run_cli(*args[:-1], tmp_path / "new.amc", "--quality", tmp_path / "q.json")
    assert_refused(proc, "q.json exists", "--overwrite")
    assert not (tmp_path / "new.amc").exists()
    assert estimate.read_text() == "my edited estimate"
    ok(run_cli(*args, "--overwrite"))
    assert ":FULLY-SPECIFIED" in estimate.read_text()  # an AMC now


def _capture(trained, masks, out, *extra, model=None):
    return run_cli("capture", model or trained / "model", "--cameras", CALIB, "--masks", masks, "--out", out, *extra)


def test_capture_keeps_the_users_folder_and_replaces_its_own_take_only_with_overwrite(trained, tmp_path):
    test = open_dataset(trained / "test")
    masks = tmp_path / "masks"
    write_masks(test, masks, limit=6)
    mine = users_folder(tmp_path / "mine")
    assert_refused(_capture(trained, masks, mine), "not made by 'capture'", "remove it yourself")
    assert_refused(_capture(trained, masks, mine, "--overwrite"), "remove it yourself")
    assert sorted(p.name for p in mine.iterdir()) == ["notes.txt"]

    take = tmp_path / "take"
    take.mkdir()
    ok(_capture(trained, masks, take))
    assert made_by(take) == "capture" and (take / "capture.amc").is_file()
    (take / "stale.txt").write_text("from the earlier take")
    assert_refused(_capture(trained, masks, take), "earlier 'capture' output", "--overwrite")
    ok(_capture(trained, masks, take, "--overwrite", "--smooth", "0"))
    assert not (take / "stale.txt").exists() and (take / MARKER).is_file()
    assert json.loads((take / "quality.json").read_text())["summary"]["frames"] == 6

    bvh = tmp_path / "take.bvh"
    bvh.write_text("HIERARCHY")
    assert_refused(_capture(trained, masks, bvh, "--overwrite"), "take.bvh is a file, expected a folder")
    assert bvh.read_text() == "HIERARCHY"


@pytest.mark.parametrize(
    "blend, words",
    [
        ("missing/scene.blend", "does not exist"),
        ("scene.txt", "needs a .blend file name"),
        ("notes.blend", "not a Blender file"),
        ("folder.blend", "is a folder"),
    ],
)
def test_capture_refuses_a_bad_blend_before_reading_anything(trained, tmp_path, blend, words):
    (tmp_path / "notes.blend").write_text("my notes")
    (tmp_path / "folder.blend").mkdir()
    start = time.monotonic()
    # a model and footage that do not exist: the --blend refusal must come before either is read
    proc = _capture(
        trained, tmp_path / "no_masks", tmp_path / "take", "--blend", tmp_path / blend, model=tmp_path / "no"
    )
    seconds = time.monotonic() - start
    assert_refused(proc, "--blend", words)
    assert not (tmp_path / "take").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".take")]
    assert (tmp_path / "notes.blend").read_text() == "my notes"
    assert seconds < 30  # the interpreter's start and imports, not a capture


@pytest.mark.parametrize(
    "flag, value",
    [("--smooth", "-1"), ("--fps", "0"), ("--background-frames", "0"), ("--refine-passes", "0"), ("--workers", "0")],
)
def test_capture_refuses_numbers_out_of_range_in_one_line(trained, tmp_path, flag, value):
    assert_refused(_capture(trained, tmp_path, tmp_path / "take", flag, value), f"argument {flag}:")
    assert not (tmp_path / "take").exists()
