import os

import pytest

from pipeline.core.fileio import atomic_directory, atomic_write, write_text_atomic


def test_atomic_write_keeps_old_file_when_writer_fails(tmp_path):
    target = tmp_path / "out.txt"
    write_text_atomic(target, "old")
    with pytest.raises(RuntimeError):
        with atomic_write(target) as handle:
            handle.write("half")
            raise RuntimeError("killed")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]
    assert oct(os.stat(target).st_mode & 0o777) != oct(0o600)


def test_atomic_directory_appears_whole_or_not_at_all(tmp_path):
    target = tmp_path / "actor"
    with pytest.raises(ValueError):
        with atomic_directory(target) as tmp:
            (tmp / "a.txt").write_text("partial")
            raise ValueError("bad input")
    assert not target.exists() and list(tmp_path.iterdir()) == []
    with atomic_directory(target) as tmp:
        (tmp / "a.txt").write_text("one")
    with atomic_directory(target) as tmp:
        (tmp / "b.txt").write_text("two")
    assert sorted(p.name for p in target.iterdir()) == ["b.txt"]
