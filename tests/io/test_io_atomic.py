"""Atomic replacement: the new file appears only whole; a failed write keeps the old file and leaves nothing behind."""

import pytest

from d2gslam_warp.io.atomic import replaced_atomically


def test_a_finished_write_replaces_the_file_and_keeps_the_extension(tmp_path):
    path = tmp_path / "a.json"
    path.write_text("old")
    with replaced_atomically(path) as tmp:
        assert tmp.parent == tmp_path and tmp.suffix == ".json" and tmp != path
        tmp.write_text("new")
        assert path.read_text() == "old"
    assert path.read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json"]


def test_a_failed_write_keeps_the_old_file_and_removes_the_temporary(tmp_path):
    path = tmp_path / "a.json"
    path.write_text("old")
    with pytest.raises(RuntimeError):
        with replaced_atomically(path) as tmp:
            tmp.write_text("half")
            raise RuntimeError("writer failed")
    assert path.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json"]
