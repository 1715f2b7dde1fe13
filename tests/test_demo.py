"""The demo's folder: the default one, then numbered siblings; never one that exists."""

from pathlib import Path

from d2gslam_warp.demo import demo_folder, next_free


def test_default_folder_then_numbered_siblings(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert demo_folder(None) == Path("d2gslam_demo")
    Path("d2gslam_demo").mkdir()
    assert demo_folder(None) == Path("d2gslam_demo_2")
    Path("d2gslam_demo_2").mkdir()
    Path("d2gslam_demo_3").write_text("a file counts too")
    assert demo_folder(None) == Path("d2gslam_demo_4")


def test_a_given_folder_is_kept_and_its_fresh_sibling_named(tmp_path):
    assert demo_folder(tmp_path / "x") == tmp_path / "x"
    assert next_free(tmp_path / "x") == tmp_path / "x_2"
    (tmp_path / "x_2").mkdir()
    assert next_free(tmp_path / "x") == tmp_path / "x_3"
