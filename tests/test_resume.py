"""Resume: a run killed with SIGKILL mid-way and restarted with --resume ends with the trajectory
of an uninterrupted run (deterministic CPU mode), and a complete run directory."""

import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from test_cli import assert_one_line_error, d2gslam

from d2gslam_warp.config import dump_config, load_config
from d2gslam_warp.io.checkpoint import CHECKPOINT, FORMAT_VERSION, save_checkpoint
from d2gslam_warp.io.trajectory import read_tum_trajectory
from d2gslam_warp.pipeline import STAGE_NAMES

REPO_ROOT = Path(__file__).resolve().parents[1]
REPO_CONFIG = "configs/synthetic.yaml"
FRAMES = 8
OPTIONS = ["--max-frames", str(FRAMES), "--set", "tracking.iterations=20", "--set", "mapping.iterations=20",
           "--set", "dynamic.iterations=10", "--set", "run.checkpoint_every=2"]


def command(data, out, *extra):
    return [sys.executable, "-m", "d2gslam_warp.cli", "run", "--config", REPO_CONFIG, "--data", str(data), "--out",
            str(out), *OPTIONS, *extra]


@pytest.fixture(scope="module")
def uninterrupted(mover_synthetic, tmp_path_factory):
    out = tmp_path_factory.mktemp("whole") / "out"
    subprocess.run(command(mover_synthetic, out, "--set", "run.progress=false"), check=True, capture_output=True,
                   cwd=REPO_ROOT)
    return out


def wait_for(condition, proc, what: str, seconds: float = 600.0) -> None:
    deadline = time.monotonic() + seconds
    while not condition():
        assert proc.poll() is None, f"the run ended before {what}"
        assert time.monotonic() < deadline, f"no {what} within {seconds} s"
        time.sleep(0.05)


def test_a_corrupt_frame_then_a_kill_then_resume_give_the_uninterrupted_run(mover_synthetic, uninterrupted,
                                                                            tmp_path):
    """1: frame 3's image is corrupted mid-run: one-line error naming it, exit 2, checkpoint kept.
    2: the image restored, --resume, killed with SIGKILL after its next checkpoint. 3: --resume
    again: a complete run directory whose trajectory is the uninterrupted run's."""
    data = tmp_path / "seq"
    shutil.copytree(mover_synthetic, data)
    victim = sorted((data / "rgb").iterdir())[3]
    original = victim.read_bytes()
    out = tmp_path / "out"
    checkpoint = out / CHECKPOINT
    first = subprocess.Popen(command(data, out, "--set", "run.progress=false"), cwd=REPO_ROOT,
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wait_for(checkpoint.is_file, first, "a checkpoint")
    victim.write_bytes(b"not an image")
    _, err = first.communicate(timeout=600)
    lines = err.strip().splitlines()
    assert first.returncode == 2 and "Traceback" not in err, err
    assert [line for line in lines if "error" in line] == lines[-1:] and victim.name in lines[-1], err
    assert checkpoint.is_file() and not (out / "metrics.json").exists()

    victim.write_bytes(original)
    written = checkpoint.stat().st_mtime_ns
    second = subprocess.Popen(command(data, out, "--resume", "--set", "run.progress=false"), cwd=REPO_ROOT,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wait_for(lambda: checkpoint.stat().st_mtime_ns != written, second, "a new checkpoint")
    second.send_signal(signal.SIGKILL)
    second.wait()
    assert not (out / "metrics.json").exists()
    payload = torch.load(checkpoint, weights_only=True)  # plain data: no object is unpickled
    assert payload["format_version"] == FORMAT_VERSION
    assert sorted(payload["state"]["pipeline"]) == sorted(STAGE_NAMES)

    resumed = subprocess.run(command(data, out, "--resume"), capture_output=True, text=True, cwd=REPO_ROOT)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    names = sorted(p.name for p in out.iterdir())
    assert names == ["config.yaml", "intrinsics.json", "map", "masks", "metrics.json", "trajectory.txt"]
    t_a, T_a = read_tum_trajectory(uninterrupted / "trajectory.txt")
    t_b, T_b = read_tum_trajectory(out / "trajectory.txt")
    np.testing.assert_array_equal(t_a, t_b)
    assert np.abs(T_a[:, :3, 3] - T_b[:, :3, 3]).max() < 1e-4
    assert len(list((out / "masks").iterdir())) == FRAMES


def test_resume_needs_a_checkpoint_and_the_same_config(mover_synthetic, tmp_path):
    assert_one_line_error(d2gslam("run", "--config", REPO_ROOT / REPO_CONFIG, "--data", mover_synthetic, "--out",
                                  tmp_path / "none", "--resume"), "run directory not found")
    (tmp_path / "empty").mkdir()
    assert_one_line_error(d2gslam("run", "--config", REPO_ROOT / REPO_CONFIG, "--data", mover_synthetic, "--out",
                                  tmp_path / "empty", "--resume"), "no checkpoint")


def test_a_checkpoint_of_another_format_version_is_one_line_exit_2(mover_synthetic, tmp_path):
    """A checkpoint written by an incompatible version: one line naming the file and both
    versions, exit status 2, nothing written."""
    out = tmp_path / "out"
    (out / CHECKPOINT).parent.mkdir(parents=True)
    torch.save({"format_version": FORMAT_VERSION + 1, "state": {}}, out / CHECKPOINT)
    result = d2gslam("run", "--config", REPO_ROOT / REPO_CONFIG, "--data", mover_synthetic, "--out", out, "--resume")
    assert_one_line_error(result, f"checkpoint format {FORMAT_VERSION + 1}, this version of d2gslam reads format")
    assert str(out / CHECKPOINT) in result.stderr
    assert sorted(p.name for p in out.iterdir()) == ["checkpoint"]


@pytest.mark.parametrize("case", ["another folder", "changed frames"])
def test_a_checkpoint_of_another_input_is_refused(mover_synthetic, tmp_path, case):
    """--resume with a --data other than the checkpoint's, or with frames changed since: one line
    naming the checkpoint's input, exit status 2, the checkpoint kept."""
    out = tmp_path / "out"
    config = dump_config(load_config(REPO_ROOT / REPO_CONFIG, ["run.progress=true"]))
    data = str(tmp_path / "other") if case == "another folder" else str(Path(mover_synthetic).resolve())
    save_checkpoint(out, {}, config, {"data": data, "fingerprint": "0" * 64})
    result = d2gslam("run", "--config", REPO_ROOT / REPO_CONFIG, "--data", mover_synthetic, "--out", out, "--resume")
    expected = f"resume with --data {data}" if case == "another folder" else f"the frames of {data} changed"
    assert_one_line_error(result, str(out / CHECKPOINT), expected)
    assert sorted(p.name for p in out.iterdir()) == ["checkpoint"]
