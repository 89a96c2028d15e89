"""``demo --out`` adds to its own folder only: a folder of the user's is refused before any step."""

from support import assert_refused, run_cli, users_folder


def test_demo_refuses_a_users_folder_and_a_file(tmp_path):
    mine = users_folder(tmp_path / "mine")
    assert_refused(run_cli("demo", "--out", mine), str(mine), "not made by 'demo'", "remove it yourself")
    assert sorted(p.name for p in mine.iterdir()) == ["notes.txt"]
    (tmp_path / "demo.txt").write_text("a file")
    assert_refused(run_cli("demo", "--out", tmp_path / "demo.txt"), "is a file, expected a folder")
    assert (tmp_path / "demo.txt").read_text() == "a file"
