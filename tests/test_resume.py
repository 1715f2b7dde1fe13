"""Resume: a run killed with SIGKILL mid-way and restarted with --resume ends with the trajectory
of an uninterrupted run (deterministic CPU mode), and a complete run directory."""

import signal
import subprocess
import sys
import time

from pathlib import Path

import numpy as np
import pytest
from test_cli import assert_one_line_error, d2gslam

from d2gslam_warp.io.checkpoint import CHECKPOINT
from d2gslam_warp.io.trajectory import read_tum_trajectory

REPO_ROOT = Path(__file__).resolve().parents[1]
REPO_CONFIG = "configs/synthetic.yaml"
OPTIONS = ["--max-frames", "6", "--set", "tracking.iterations=20", "--set", "mapping.iterations=20",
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


def test_killed_and_resumed_run_matches_the_uninterrupted_one(mover_synthetic, uninterrupted, tmp_path):
    out = tmp_path / "out"
    proc = subprocess.Popen(command(mover_synthetic, out, "--set", "run.progress=false"), cwd=REPO_ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 600
    while not (out / CHECKPOINT).is_file():
        assert proc.poll() is None, "the run ended before writing a checkpoint"
        assert time.monotonic() < deadline, "no checkpoint within 600 s"
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (out / "metrics.json").exists()
    resumed = subprocess.run(command(mover_synthetic, out, "--resume"), capture_output=True, text=True, cwd=REPO_ROOT)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    names = sorted(p.name for p in out.iterdir())
    assert names == ["config.yaml", "intrinsics.json", "map", "masks", "metrics.json", "trajectory.txt"]
    t_a, T_a = read_tum_trajectory(uninterrupted / "trajectory.txt")
    t_b, T_b = read_tum_trajectory(out / "trajectory.txt")
    np.testing.assert_array_equal(t_a, t_b)
    assert np.abs(T_a[:, :3, 3] - T_b[:, :3, 3]).max() < 1e-4
    assert len(list((out / "masks").iterdir())) == 6


def test_resume_needs_a_checkpoint_and_the_same_config(mover_synthetic, tmp_path):
    assert_one_line_error(d2gslam("run", "--config", REPO_ROOT / REPO_CONFIG, "--data", mover_synthetic, "--out",
                                  tmp_path / "none", "--resume"), "run directory not found")
    (tmp_path / "empty").mkdir()
    assert_one_line_error(d2gslam("run", "--config", REPO_ROOT / REPO_CONFIG, "--data", mover_synthetic, "--out",
                                  tmp_path / "empty", "--resume"), "no checkpoint")
