"""The rule of where a verb may write (pipeline.core.outputs), on real folders and files."""

import os

import pytest

from pipeline.core import MARKER, PipelineError, made_by
from pipeline.core.outputs import (
    check_blend_target,
    check_output_dir,
    check_output_file,
    check_resumable_dir,
    output_directory,
    write_marker,
)


def _made(folder, verb, files=("result.txt",)):
    with output_directory(folder, verb) as tmp:
        for name in files:
            (tmp / name).write_text(name)
    return folder


def test_new_and_empty_folders_are_accepted_and_marked(tmp_path):
    _made(tmp_path / "new" / "deeper", "train")
    empty = tmp_path / "empty"
    empty.mkdir()
    _made(empty, "train")
    for folder in (tmp_path / "new" / "deeper", empty):
        assert made_by(folder) == "train" and (folder / "result.txt").is_file()


def test_a_users_folder_is_never_replaced(tmp_path):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me")
    for overwrite in (False, True):
        with pytest.raises(PipelineError, match="not made by 'train'.*remove it yourself or choose another --out"):
            check_output_dir(mine, "train", overwrite)
        with pytest.raises(PipelineError, match="remove it yourself"):
            _made(mine, "train")
    assert (mine / "notes.txt").read_text() == "keep me" and not (mine / MARKER).exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine"]  # no temporary left behind


def test_own_output_is_replaced_only_with_overwrite_and_another_verbs_never(tmp_path):
    take = _made(tmp_path / "take", "capture", files=("old.txt",))
    with pytest.raises(PipelineError, match="earlier 'capture' output; to replace it pass --overwrite"):
        check_output_dir(take, "capture")
    with pytest.raises(PipelineError, match="made by 'capture', not 'train'"):
        check_output_dir(take, "train", overwrite=True)
    with output_directory(take, "capture", overwrite=True) as tmp:
        (tmp / "new.txt").write_text("new")
    assert sorted(p.name for p in take.iterdir()) == [MARKER, "new.txt"]


def test_a_file_where_a_folder_is_wanted_and_the_reverse(tmp_path):
    (tmp_path / "take.bvh").write_text("HIERARCHY")
    with pytest.raises(PipelineError, match="take.bvh is a file, expected a folder"):
        check_output_dir(tmp_path / "take.bvh", "capture", overwrite=True)
    with pytest.raises(PipelineError, match="is a file, not a folder"):
        check_output_dir(tmp_path / "take.bvh" / "inside", "capture")
    (tmp_path / "folder.amc").mkdir()
    with pytest.raises(PipelineError, match="folder.amc is a folder, expected a file"):
        check_output_file(tmp_path / "folder.amc", overwrite=True)
    assert (tmp_path / "take.bvh").read_text() == "HIERARCHY"


def test_an_existing_file_is_replaced_only_with_overwrite(tmp_path):
    path = tmp_path / "scan.ply"
    check_output_file(path)
    path.write_text("old")
    with pytest.raises(PipelineError, match="scan.ply exists; to replace it pass --overwrite, or choose another --out"):
        check_output_file(path)
    assert check_output_file(path, overwrite=True) == path


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes anywhere")
def test_a_folder_that_cannot_be_written_is_refused(tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        with pytest.raises(PipelineError, match="not writable"):
            check_output_dir(locked / "take", "capture")
        with pytest.raises(PipelineError, match="not writable"):
            check_blend_target(locked / "scene.blend")
    finally:
        locked.chmod(0o700)


def test_the_folder_is_checked_again_before_it_is_replaced(tmp_path):
    """A long job's folder that gains the user's file meanwhile is kept; the job's result goes."""
    out = tmp_path / "model"
    with pytest.raises(PipelineError, match="not made by 'train'"):
        with output_directory(out, "train") as tmp:
            (tmp / "model.json").write_text("{}")
            out.mkdir()
            (out / "notes.txt").write_text("written during the job")
    assert [p.name for p in out.iterdir()] == ["notes.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model"]


def test_a_broken_or_foreign_marker_is_no_marker(tmp_path):
    folder = tmp_path / "x"
    folder.mkdir()
    (folder / "data.txt").write_text("1")
    (folder / MARKER).write_text("not json")
    assert made_by(folder) is None
    (folder / MARKER).write_text('{"format": "something else", "made_by": "train"}')
    with pytest.raises(PipelineError, match="not made by"):
        check_output_dir(folder, "train", overwrite=True)


def test_blend_targets(tmp_path):
    assert check_blend_target(tmp_path / "scene.blend") == tmp_path / "scene.blend"
    with pytest.raises(PipelineError, match="needs a .blend file name"):
        check_blend_target(tmp_path / "scene.txt")
    with pytest.raises(PipelineError, match="does not exist"):
        check_blend_target(tmp_path / "missing" / "scene.blend")
    (tmp_path / "dir.blend").mkdir()
    with pytest.raises(PipelineError, match="is a folder"):
        check_blend_target(tmp_path / "dir.blend")
    (tmp_path / "fake.blend").write_text("my notes, misnamed")
    with pytest.raises(PipelineError, match="not a Blender file"):
        check_blend_target(tmp_path / "fake.blend")
    (tmp_path / "real.blend").write_bytes(b"BLENDER-v405" + bytes(64))
    check_blend_target(tmp_path / "real.blend")  # updated in place, not replaced: no --overwrite


def test_a_resumable_folder_is_accepted_only_new_empty_or_its_own(tmp_path):
    demo = check_resumable_dir(tmp_path / "demo", "demo")
    (demo / "step.txt").write_text("done")
    check_resumable_dir(demo, "demo")
    assert (demo / "step.txt").read_text() == "done"
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("mine")
    with pytest.raises(PipelineError, match="nothing is written into it: remove it yourself"):
        check_resumable_dir(mine, "demo")
    write_marker(tmp_path / "other", "train")
    (tmp_path / "other" / "x").write_text("x")
    with pytest.raises(PipelineError, match="not made by 'demo'"):
        check_resumable_dir(tmp_path / "other", "demo")
    assert sorted(p.name for p in mine.iterdir()) == ["notes.txt"]
