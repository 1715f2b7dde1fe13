"""Output-folder claims: one command per folder, refusals that leave the folder as it was, and
fresh outputs that appear whole or not at all."""

import os
import signal
import subprocess
import sys
import textwrap

import pytest

from d2gslam_warp.errors import InputError
from d2gslam_warp.io.claim import LOCK_NAME, claim_folder, fresh_output

HOLD = textwrap.dedent("""
    import sys
    from d2gslam_warp.io.claim import claim_folder
    with claim_folder(sys.argv[1], "run", fresh=sys.argv[2] == "fresh"):
        print("claimed", flush=True)
        sys.stdin.read()
""")


def hold(folder, fresh=True) -> subprocess.Popen:
    """Another process that claims ``folder`` and holds it until its stdin closes."""
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(folder), "fresh" if fresh else "existing"],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "claimed"
    return proc


def test_a_second_claim_is_refused_while_the_first_holds(tmp_path):
    folder = tmp_path / "out"
    proc = hold(folder)
    try:
        with pytest.raises(InputError, match=rf"out: in use by another d2gslam command \('run', pid {proc.pid}\)"):
            with claim_folder(folder, "run", fresh=True):
                pass
        with pytest.raises(InputError, match="in use"):
            with claim_folder(folder, "mesh", fresh=False):
                pass
        with pytest.raises(InputError, match="in use"):
            with fresh_output(folder, "render"):
                pass
        assert (folder / LOCK_NAME).is_file()
    finally:
        proc.communicate("")
    assert proc.returncode == 0
    assert list(folder.iterdir()) == []  # its lock went as it ended
    with claim_folder(folder, "run", fresh=True):
        assert (folder / LOCK_NAME).read_text().split() == ["run", str(os.getpid())]
    assert not (folder / LOCK_NAME).exists()


def test_a_killed_holder_releases_its_claim(tmp_path):
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "checkpoint.pt").write_text("x")
    proc = hold(folder, fresh=False)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert (folder / LOCK_NAME).exists()
    with claim_folder(folder, "run", fresh=False) as claimed:
        assert claimed == folder
    assert sorted(p.name for p in folder.iterdir()) == ["checkpoint.pt"]


def test_a_fresh_claim_of_a_folder_with_files_is_refused_and_leaves_them(tmp_path):
    folder = tmp_path / "out"
    folder.mkdir()
    (folder / "precious.txt").write_text("keep me")
    with pytest.raises(InputError, match="out: output folder exists and is not empty.*or --resume"):
        with claim_folder(folder, "run", fresh=True, hint=" or --resume"):
            pytest.fail("the block ran")
    assert sorted(p.name for p in folder.iterdir()) == ["precious.txt"]


def test_a_failed_block_removes_the_folders_it_created_unless_it_wrote_there(tmp_path):
    folder = tmp_path / "a" / "b" / "out"
    with pytest.raises(RuntimeError):
        with claim_folder(folder, "run", fresh=True):
            assert folder.is_dir()
            raise RuntimeError("late failure")
    assert not (tmp_path / "a").exists()
    with pytest.raises(RuntimeError):
        with claim_folder(folder, "run", fresh=True):
            (folder / "checkpoint").mkdir()
            raise RuntimeError("late failure")
    assert sorted(p.name for p in folder.iterdir()) == ["checkpoint"]


def test_a_path_that_cannot_be_a_folder_is_refused_before_the_work(tmp_path):
    a_file = tmp_path / "file.txt"
    a_file.write_text("x")
    with pytest.raises(InputError, match="file.txt: is a file, not a folder"):
        with claim_folder(a_file, "render", fresh=True):
            pytest.fail("the block ran")
    with pytest.raises(InputError, match="file.txt/out: cannot write there"):
        with claim_folder(a_file / "out", "render", fresh=True):
            pytest.fail("the block ran")
    with pytest.raises(InputError, match="missing: folder not found"):
        with claim_folder(tmp_path / "missing", "mesh", fresh=False):
            pytest.fail("the block ran")
    assert not (tmp_path / "missing").exists()


def test_a_fresh_output_appears_whole_or_not_at_all(tmp_path):
    folder = tmp_path / "renders"
    with pytest.raises(RuntimeError):
        with fresh_output(folder, "render") as tmp:
            (tmp / "0.png").write_text("half")
            raise RuntimeError("interrupted")
    assert list(tmp_path.iterdir()) == []
    folder.mkdir()
    with pytest.raises(RuntimeError):
        with fresh_output(folder, "render") as tmp:
            (tmp / "0.png").write_text("half")
            assert list(folder.iterdir()) == [folder / LOCK_NAME]
            raise RuntimeError("interrupted")
    assert list(tmp_path.iterdir()) == [folder] and list(folder.iterdir()) == []
    with fresh_output(folder, "render") as tmp:
        (tmp / "0.png").write_text("whole")
    assert list(tmp_path.iterdir()) == [folder]
    assert sorted(p.name for p in folder.iterdir()) == ["0.png"]
    assert (folder / "0.png").read_text() == "whole"
