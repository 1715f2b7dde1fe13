"""The time-interpolation evaluation: which frames are skipped, their interpolated poses, the scores
of the mapped ones against the run's own figures, and one-line errors for bad input."""

import contextlib
import io
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import load_app
from scipy.spatial.transform import Rotation, Slerp

from d2gslam_warp.config import load_config
from d2gslam_warp.data.tum import open_tum_sequence
from d2gslam_warp.run import run

APP = Path(__file__).resolve().parents[2] / "apps" / "eval_interpolation.py"
MAPPED = 5
"""Frames the run maps at stride 2: input frames 0, 2, ..., 8."""


@pytest.fixture(scope="module")
def app():
    return load_app("eval_interpolation")


@pytest.fixture(scope="module")
def stride2_run(mover_synthetic, tmp_path_factory) -> Path:
    """A short run over every other frame of the mover sequence (few steps: plumbing, not accuracy)."""
    out = tmp_path_factory.mktemp("interpolation") / "run"
    config = load_config(None, ["tracking.iterations=5", "mapping.iterations=5", "dynamic.iterations=10",
                                "run.progress=false", "data.stride=2", f"data.max_frames={MAPPED}"])
    run(config, mover_synthetic, out)
    return out


@pytest.fixture(scope="module")
def evaluated(app, stride2_run, mover_synthetic, tmp_path_factory) -> tuple[dict, str]:
    """The app's JSON and printed table for the run."""
    out = tmp_path_factory.mktemp("interpolation_result") / "result.json"
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        status = app.main(["--run", str(stride2_run), "--data", str(mover_synthetic), "--device", "cpu",
                           "--out", str(out), "--quiet"])
    assert status == 0
    return json.loads(out.read_text()), stdout.getvalue()


def test_skipped_frames_are_the_odd_input_frames_inside_the_mapped_span(app, stride2_run, mover_synthetic):
    stamps = open_tum_sequence(mover_synthetic).timestamps
    run_stamps = np.loadtxt(stride2_run / "trajectory.txt")[:, 0]
    mapped, skipped = app.split_frames(stamps, run_stamps)
    last = 2 * (MAPPED - 1)
    assert mapped.tolist() == list(range(0, last + 1, 2))
    assert skipped.tolist() == [i for i in range(len(stamps)) if i % 2 == 1 and stamps[0] < stamps[i] < stamps[last]]


def test_split_matches_within_the_tolerance_only(app):
    stamps = 1000.0 + np.arange(7) / 30.0
    mapped, skipped = app.split_frames(stamps, stamps[[0, 2, 4]] + 5e-5)
    assert mapped.tolist() == [0, 2, 4] and skipped.tolist() == [1, 3]
    mapped, _ = app.split_frames(stamps, np.array([stamps[0], stamps[2] + 1e-3]))
    assert mapped.tolist() == [0, -1]


def test_skipped_poses_interpolate_the_bracketing_estimated_poses(evaluated, stride2_run):
    """Against scipy's slerp and a linear translation at the frame's time, from trajectory.txt."""
    result, _ = evaluated
    rows = np.loadtxt(stride2_run / "trajectory.txt")  # t tx ty tz qx qy qz qw, T_wc
    rotation = Slerp(rows[:, 0], Rotation.from_quat(rows[:, 4:8]))
    for frame in result["frames"]["skipped"]:
        t, T_wc = frame["timestamp"], np.array(frame["T_wc"])
        translation = np.array([np.interp(t, rows[:, 0], rows[:, 1 + axis]) for axis in range(3)])
        assert np.abs(T_wc[:3, 3] - translation).max() < 1e-6
        assert np.abs(T_wc[:3, :3] - rotation(t).as_matrix()).max() < 1e-6
        neighbours = rows[np.argsort(np.abs(rows[:, 0] - t))[:2], 1:4]
        assert np.linalg.norm(neighbours - T_wc[:3, 3], axis=1).min() > 1e-3  # not a neighbour's pose


def test_mapped_frames_score_as_the_run_measured_them(evaluated, stride2_run):
    result, table = evaluated
    metrics = json.loads((stride2_run / "metrics.json").read_text())
    for key in ("psnr_db", "ssim", "dynamic_psnr_db", "dynamic_ssim"):
        assert result["means"]["mapped"][key] == pytest.approx(metrics[f"render_{key}"], abs=1e-3)
    assert [f["index"] for f in result["frames"]["mapped"]] == list(range(0, 2 * MAPPED - 1, 2))
    assert len(result["frames"]["skipped"]) == MAPPED - 1
    assert result["device"] == "cpu" and result["run"] == str(stride2_run)
    for label in ("mapped frames", "skipped, own time", "skipped, nearest mapped time"):
        assert label in table


def test_the_baseline_slices_the_dynamic_map_at_the_nearest_mapped_time(evaluated):
    result, _ = evaluated
    mapped_times = [f["time_s"] for f in result["frames"]["mapped"]]
    for frame in result["frames"]["skipped"]:
        assert frame["nearest_time_s"] in mapped_times
        assert abs(abs(frame["nearest_time_s"] - frame["time_s"]) - 1 / 30) < 1e-4
    assert any(abs(f["scores"]["dynamic_psnr_db"] - f["nearest_time_scores"]["dynamic_psnr_db"]) > 1e-3
               for f in result["frames"]["skipped"])


def test_a_missing_run_directory_exits_2_with_one_line(mover_synthetic, tmp_path):
    result = subprocess.run([sys.executable, str(APP), "--run", str(tmp_path / "none"), "--data",
                             str(mover_synthetic), "--device", "cpu"], capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert [line for line in lines if "error" in line] == [lines[-1]]
    assert lines[-1] == f"eval_interpolation: error: {tmp_path / 'none'}: run directory not found"


def without_config(run_dir: Path, data: Path, tmp: Path) -> tuple[Path, Path]:
    copy = shutil.copytree(run_dir, tmp / "run")
    (copy / "config.yaml").unlink()
    return copy, data


def with_larger_images(run_dir: Path, data: Path, tmp: Path) -> tuple[Path, Path]:
    copy = shutil.copytree(run_dir, tmp / "run")
    intrinsics = json.loads((copy / "intrinsics.json").read_text())
    intrinsics.update(width=128, height=96)
    (copy / "intrinsics.json").write_text(json.dumps(intrinsics))
    return copy, data


def with_only_mapped_frames(run_dir: Path, data: Path, tmp: Path) -> tuple[Path, Path]:
    copy = shutil.copytree(data, tmp / "data")
    lines = [line for line in (copy / "rgb.txt").read_text().splitlines() if not line.startswith("#")]
    (copy / "rgb.txt").write_text("\n".join(lines[::2]) + "\n")
    return run_dir, copy


@pytest.mark.parametrize("damage, needle", [(without_config, "config.yaml: config file not found"),
                                            (with_larger_images, "intrinsics.json: the run's images are 128x96"),
                                            (with_only_mapped_frames, "data.stride=2")])
def test_bad_input_exits_2_naming_the_file(app, stride2_run, mover_synthetic, tmp_path, capsys, damage, needle):
    run_dir, data = damage(stride2_run, mover_synthetic, tmp_path)
    out = tmp_path / "result.json"
    assert app.main(["--run", str(run_dir), "--data", str(data), "--device", "cpu", "--out", str(out),
                     "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("eval_interpolation: error: ") and needle in err[0], err
    assert not out.exists()
