"""``d2gslam render``: the maps read back from a run directory render what the run measured."""

import subprocess
import sys

import cv2
import numpy as np
import pytest
import torch

from d2gslam_warp.config import load_config
from d2gslam_warp.data.tum import open_tum_sequence
from d2gslam_warp.eval.image import psnr
from d2gslam_warp.replay import render_run
from d2gslam_warp.run import run


@pytest.fixture(scope="module")
def mover_run(mover_synthetic, tmp_path_factory):
    out = tmp_path_factory.mktemp("replay") / "run"
    config = load_config(None, ["tracking.iterations=5", "mapping.iterations=5", "dynamic.iterations=10",
                                "run.progress=false", "data.max_frames=6"])
    return out, run(config, mover_synthetic, out)


def test_renders_reproduce_the_runs_render_scores(mover_run, mover_synthetic, tmp_path):
    """PSNR of the written 8-bit renders against the input frames matches the run's own figure
    (maps, poses and camera read back from files instead of memory)."""
    out, metrics = mover_run
    assert metrics["dynamic_gaussians"] > 0
    assert render_run(out, tmp_path / "r", data_dir=mover_synthetic, progress=False) == 6
    sequence = open_tum_sequence(mover_synthetic)
    values = []
    for i in range(6):
        name = f"{sequence.timestamps[i]:.6f}.png"
        rendered = cv2.cvtColor(cv2.imread(str(tmp_path / "r" / "rgb" / name)), cv2.COLOR_BGR2RGB)
        depth = cv2.imread(str(tmp_path / "r" / "depth" / name), cv2.IMREAD_UNCHANGED)
        assert rendered.shape == (48, 64, 3) and depth.dtype == np.uint16 and depth.max() > 0
        values.append(float(psnr(torch.from_numpy(rendered).float() / 255, torch.from_numpy(sequence[i].rgb).float() / 255)))
    assert abs(np.mean(values) - metrics["render_psnr_db"]) < 0.3
    video = cv2.VideoCapture(str(tmp_path / "r" / "video.mp4"))
    assert int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == 6 and int(video.get(cv2.CAP_PROP_FRAME_WIDTH)) == 128


def test_time_far_from_every_dynamic_gaussian_leaves_the_static_map(mover_run, tmp_path):
    out, _ = mover_run
    render_run(out, tmp_path / "own", frame=3, progress=False)
    render_run(out, tmp_path / "later", frame=3, time=1000.0, progress=False)
    (name,) = [p.name for p in (tmp_path / "own" / "rgb").iterdir()]
    own = cv2.imread(str(tmp_path / "own" / "rgb" / name)).astype(int)
    later = cv2.imread(str(tmp_path / "later" / "rgb" / name)).astype(int)
    assert np.abs(own - later).max() > 30  # the moving objects are gone at t = 1000 s


def test_bad_arguments_are_one_line_errors(mover_run, tmp_path):
    out, _ = mover_run
    for args, needle in ((["--run", str(tmp_path / "none"), "--out", str(tmp_path / "a")], "run directory not found"),
                         (["--run", str(out), "--out", str(tmp_path / "b"), "--frame", "6"], "--frame"),
                         (["--run", str(out), "--out", str(out)], "not empty")):
        result = subprocess.run([sys.executable, "-m", "d2gslam_warp.cli", "render", *args], capture_output=True,
                                text=True)
        assert result.returncode == 2
        lines = [line for line in result.stderr.splitlines() if line.startswith("d2gslam: error")]
        assert len(lines) == 1 and needle in lines[0], result.stderr
    assert not (tmp_path / "b").exists()
