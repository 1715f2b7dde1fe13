"""The d2gslam command: every bad input gives one line naming the file or key and exit status 2."""

import contextlib
import io
import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest

from d2gslam_warp.cli import main

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "configs" / "tum.yaml"


@dataclass
class Result:
    returncode: int
    stdout: str
    stderr: str


def d2gslam(*args: str) -> Result:
    """Run the command in this process (fast); exit status from main() or SystemExit."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main([str(a) for a in args])
        except SystemExit as exc:
            code = exc.code
    return Result(code, out.getvalue(), err.getvalue())


def assert_one_line_error(result: Result, *needles: str) -> None:
    """Exit status 2, no traceback, and exactly one error line, the last one (progress lines may precede it)."""
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    errors = [line for line in lines if "error" in line]
    assert errors == [lines[-1]], result.stderr
    assert lines[-1].startswith("d2gslam: error: ")
    for needle in needles:
        assert needle in lines[-1], lines[-1]


def test_console_script_exit_status(tmp_path):
    """The installed entry point as a separate process: status 2 and one line on stderr."""
    result = subprocess.run([sys.executable, "-m", "d2gslam_warp.cli", "eval", "--traj", tmp_path / "a.txt",
                             "--gt", tmp_path / "b.txt"], capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [f"d2gslam: error: {tmp_path / 'a.txt'}: trajectory file not found"]


def run_cmd(data: Path, out: Path, *extra: str) -> subprocess.CompletedProcess:
    return d2gslam("run", "--config", CONFIG, "--data", data, "--out", out, *extra)


FAST = ("--set", "tracking.iterations=3", "--set", "mapping.iterations=3", "--set", "dynamic.iterations=3")
"""Few optimisation steps: these tests check the command's plumbing, not the SLAM's accuracy."""


def test_run_writes_resolved_config(make_tum_folder, tmp_path):
    out = tmp_path / "out"
    result = run_cmd(make_tum_folder(frames=6), out, "--stride", "2", "--set", "data.max_dt=0.01", *FAST)
    assert result.returncode == 0, result.stderr
    metrics = json.loads(result.stdout)
    assert metrics["frames"] == 3 and metrics["size"] == [64, 48] and metrics["frames_matched"] == 3
    written = (out / "config.yaml").read_text()
    assert "stride: 2" in written and "max_dt: 0.01" in written
    loading = [line for line in result.stderr.splitlines() if line.startswith("loading Warp kernels on cpu")]
    assert len(loading) >= 2 and " 0/" in loading[0], result.stderr  # its start and its end, at least
    count = loading[0].split(" 0/")[1].split()[0]
    assert f" {count}/{count} [" in loading[-1], result.stderr


def test_missing_folder(tmp_path):
    assert_one_line_error(run_cmd(tmp_path / "nope", tmp_path / "out"), "nope", "not found")
    assert not (tmp_path / "out").exists()


def test_missing_list_file(make_tum_folder, tmp_path):
    folder = make_tum_folder()
    (folder / "depth.txt").unlink()
    assert_one_line_error(run_cmd(folder, tmp_path / "out"), "depth.txt")
    assert not (tmp_path / "out").exists()


def test_listed_image_missing(make_tum_folder, tmp_path):
    folder = make_tum_folder()
    victim = sorted((folder / "rgb").iterdir())[2]
    victim.unlink()
    assert_one_line_error(run_cmd(folder, tmp_path / "out"), victim.name, "not found")


def test_listed_image_unreadable(make_tum_folder, tmp_path):
    folder = make_tum_folder()
    victim = sorted((folder / "depth").iterdir())[3]
    victim.write_bytes(b"not a png")
    assert_one_line_error(run_cmd(folder, tmp_path / "out"), victim.name, "not a readable image")
    assert not (tmp_path / "out").exists()


def test_rgb_depth_size_mismatch(make_tum_folder, tmp_path):
    folder = make_tum_folder()
    victim = sorted((folder / "depth").iterdir())[1]
    cv2.imwrite(str(victim), np.zeros((24, 32), np.uint16))
    assert_one_line_error(run_cmd(folder, tmp_path / "out"), victim.name, "32x24")


def test_depth_not_16_bit(make_tum_folder, tmp_path):
    folder = make_tum_folder()
    victim = sorted((folder / "depth").iterdir())[0]
    cv2.imwrite(str(victim), np.zeros((48, 64), np.uint8))
    assert_one_line_error(run_cmd(folder, tmp_path / "out"), victim.name, "16-bit")


def test_empty_sequence(make_tum_folder, tmp_path):
    folder = make_tum_folder()
    (folder / "rgb.txt").write_text("# nothing here\n")
    assert_one_line_error(run_cmd(folder, tmp_path / "out"), "rgb.txt", "lists no images")


def test_non_positive_intrinsics(make_tum_folder, tmp_path):
    folder = make_tum_folder(intrinsics=False)
    result = run_cmd(folder, tmp_path / "out", "--set", "camera.fx=0", "--set", "camera.fy=50", "--set",
                     "camera.cx=32", "--set", "camera.cy=24", "--set", "camera.width=64", "--set", "camera.height=48")
    assert_one_line_error(result, "camera.fx")
    bad_json = make_tum_folder("other")
    (bad_json / "intrinsics.json").write_text(json.dumps({"fx": -1, "fy": 5, "cx": 1, "cy": 1, "width": 64,
                                                          "height": 48}))
    assert_one_line_error(run_cmd(bad_json, tmp_path / "out"), "fx")


def test_unknown_config_key(make_tum_folder, tmp_path):
    folder = make_tum_folder()
    assert_one_line_error(run_cmd(folder, tmp_path / "out", "--set", "data.sride=2"), "data.sride")
    bad = tmp_path / "bad.yaml"
    bad.write_text("tracking:\n  iteratons: 3\n")
    result = d2gslam("run", "--config", bad, "--data", folder, "--out", tmp_path / "out")
    assert_one_line_error(result, str(bad), "tracking.iteratons")


def test_cuda_device_torch_does_not_see(make_tum_folder, tmp_path):
    assert_one_line_error(run_cmd(make_tum_folder(), tmp_path / "out", "--device", "cuda:99"), "run.device",
                          "cuda:99")


def test_render_names_a_device_torch_does_not_see(tmp_path):
    result = d2gslam("render", "--run", tmp_path / "run", "--out", tmp_path / "r", "--device", "cuda:99")
    assert_one_line_error(result, "--device", "cuda:99")
    assert not (tmp_path / "r").exists()


def test_existing_output_is_kept(make_tum_folder, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "precious.txt").write_text("keep me")
    assert_one_line_error(run_cmd(make_tum_folder(), out), str(out), "not empty")
    assert (out / "precious.txt").read_text() == "keep me"
    assert sorted(p.name for p in out.iterdir()) == ["precious.txt"]


def test_a_second_run_into_the_same_folder_is_refused_while_the_first_works(make_tum_folder, tmp_path):
    data, out = make_tum_folder(), tmp_path / "out"
    first = subprocess.Popen([sys.executable, "-m", "d2gslam_warp.cli", "run", "--config", CONFIG, "--data", data,
                              "--out", out], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        while not (out / ".d2gslam.lock").exists():
            assert first.poll() is None, first.communicate()
            time.sleep(0.05)
        assert_one_line_error(run_cmd(data, out), str(out), "in use by another d2gslam command ('run', pid")
        assert_one_line_error(run_cmd(data, out, "--resume"), str(out), "in use")
    finally:
        stdout, stderr = first.communicate(timeout=600)
    assert first.returncode == 0, stderr
    assert json.loads(stdout)["frames"] == 4
    assert sorted(p.name for p in out.iterdir()) == ["config.yaml", "intrinsics.json", "map", "masks",
                                                      "metrics.json", "trajectory.txt"]


def test_images_smaller_than_the_ssim_window_are_refused_before_the_run(make_tum_folder, tmp_path):
    data, out = make_tum_folder(), tmp_path / "out"
    result = run_cmd(data, out, "--scale", "0.2")
    assert_one_line_error(result, str(data), "images of 13x10 pixels after data.scale=0.2", "at least 11 pixels")
    assert not out.exists()


def test_usage_error_is_one_line():
    assert_one_line_error(d2gslam("run", "--data", "x"), "--config")
    assert_one_line_error(d2gslam("generate", "synthetic", "--out", "/tmp/x", "--size", "big"), "--size")


def write_traj(path: Path, stamps, xs) -> Path:
    path.write_text("".join(f"{t:.6f} {x:.6f} 0 0 0 0 0 1\n" for t, x in zip(stamps, xs)))
    return path


@pytest.mark.parametrize("args, option", [
    (["eval", "--traj", "a", "--gt", "b", "--max-dt", "-1"], "--max-dt"),
    (["eval", "--traj", "a", "--gt", "b", "--max-dt", "nan"], "--max-dt"),
    (["render", "--run", "r", "--out", "o", "--time", "nan"], "--time"),
    (["render", "--run", "r", "--out", "o", "--time", "inf"], "--time"),
    (["render", "--run", "r", "--out", "o", "--frame", "-2"], "--frame"),
    (["mesh", "--run", "r", "--voxel", "0"], "--voxel"),
    (["mesh", "--run", "r", "--depth-max", "-inf"], "--depth-max"),
    (["mesh", "--run", "r", "--samples", "0"], "--samples"),
    (["view", "r", "--fps", "inf"], "--fps"),
    (["run", "--config", "c", "--data", "d", "--out", "o", "--scale", "nan"], "--scale"),
    (["run", "--config", "c", "--data", "d", "--out", "o", "--stride", "0"], "--stride"),
    (["run", "--config", "c", "--data", "d", "--out", "o", "--max-frames", "1.5"], "--max-frames"),
    (["demo", "--frames", "0"], "--frames"),
    (["demo", "--seed", "-1"], "--seed"),
])
def test_malformed_numbers_in_options_are_refused_before_anything_runs(args, option, tmp_path):
    result = d2gslam(*[str(tmp_path / a) if a in ("a", "b", "r", "o", "c", "d") else a for a in args])
    assert_one_line_error(result, f"argument {option}:")


def test_eval_without_overlap(tmp_path):
    gt = write_traj(tmp_path / "gt.txt", np.arange(10) * 0.1, np.arange(10) * 0.01)
    est = write_traj(tmp_path / "est.txt", 100 + np.arange(10) * 0.1, np.arange(10) * 0.01)
    assert_one_line_error(d2gslam("eval", "--traj", est, "--gt", gt), "est.txt")


def test_eval_missing_and_malformed_files(tmp_path):
    gt = write_traj(tmp_path / "gt.txt", np.arange(10) * 0.1, np.arange(10) * 0.01)
    assert_one_line_error(d2gslam("eval", "--traj", tmp_path / "none.txt", "--gt", gt), "none.txt")
    bad = tmp_path / "bad.txt"
    bad.write_text("1.0 2.0 3.0\n")
    assert_one_line_error(d2gslam("eval", "--traj", bad, "--gt", gt), "bad.txt:1")


def test_a_reader_that_goes_away_ends_the_command_without_a_traceback(tmp_path):
    """``d2gslam eval ... | head``: the pipe's reader gone before the output is written."""
    gt = write_traj(tmp_path / "gt.txt", np.arange(20) * 0.1, np.arange(20) * 0.01)
    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        result = subprocess.run([sys.executable, "-m", "d2gslam_warp.cli", "eval", "--traj", gt, "--gt", gt],
                                stdout=write_end, stderr=subprocess.PIPE, text=True, timeout=120)
    finally:
        os.close(write_end)
    assert result.returncode == 141 and result.stderr == "", result.stderr


def test_eval_prints_required_keys(tmp_path):
    stamps = np.arange(20) * 0.1
    gt = write_traj(tmp_path / "gt.txt", stamps, np.arange(20) * 0.01)
    result = d2gslam("eval", "--traj", gt, "--gt", gt)
    assert result.returncode == 0, result.stderr
    out = json.loads(result.stdout)
    assert out["frames_matched"] == 20
    assert out["ate_rmse_m"] == pytest.approx(0.0, abs=1e-9)
    assert out["rpe_trans_m"] == pytest.approx(0.0, abs=1e-9)


def test_generate_then_run_end_to_end(tmp_path):
    data = tmp_path / "synth"
    result = d2gslam("generate", "synthetic", "--out", data, "--size", "64x48", "--frames", "6", "--seed", "3",
                     "--quiet")
    assert result.returncode == 0, result.stderr
    out = tmp_path / "run"
    result = d2gslam("run", "--config", REPO / "configs" / "synthetic.yaml", "--data", data, "--out", out, *FAST)
    assert result.returncode == 0, result.stderr
    metrics = json.loads(result.stdout)
    assert metrics["frames"] == 6 and metrics["frames_matched"] == 6
    names = sorted(p.name for p in out.iterdir())
    assert names == ["config.yaml", "intrinsics.json", "map", "masks", "metrics.json", "trajectory.txt"]
    again = d2gslam("generate", "synthetic", "--out", data, "--size", "64x48", "--frames", "6")
    assert_one_line_error(again, str(data), "not empty")


def test_generate_insert_cli(tum_clip, tmp_path):
    out = tmp_path / "inserted"
    result = d2gslam("generate", "insert", "--src", tum_clip, "--out", out, "--frames", "3", "--objects", "1",
                     "--quiet")
    assert result.returncode == 0, result.stderr
    assert len((out / "masks.txt").read_text().split("\n")) > 3
    assert_one_line_error(d2gslam("generate", "insert", "--out", tmp_path / "x"), "--src")


def test_demo_prints_ate_psnr_and_the_moving_objects(tmp_path):
    """The default demo has movers: dynamic Gaussians, motion masks scored against the truth."""
    out = tmp_path / "demo"
    result = d2gslam("demo", "--out", out, "--frames", "3")
    assert result.returncode == 0, result.stderr
    first, second, third, fourth, fifth = result.stdout.strip().splitlines()
    metrics = json.loads((out / "run" / "metrics.json").read_text())
    assert metrics["dynamic_gaussians"] > 0 and metrics["mask_frames"] > 0
    assert first == (f"ATE {100 * metrics['ate_rmse_m']:.2f} cm over 3 frames, 0 tracking failures; "
                     f"{metrics['gaussians']} static and {metrics['dynamic_gaussians']} dynamic Gaussians")
    assert second == (f"renders of the maps at every frame: PSNR {metrics['render_psnr_db']:.1f} dB, SSIM "
                      f"{metrics['render_ssim']:.3f}; in the moving regions: PSNR "
                      f"{metrics['render_dynamic_psnr_db']:.1f} dB")
    assert third.startswith(f"motion masks against the ground truth: IoU {metrics['mask_iou']:.2f} (precision ")
    assert fourth == f"run directory: {out / 'run'} (metrics.json holds every figure)"
    assert fifth == f"look at it: d2gslam view {out / 'run'} --data {out / 'data'}"


def test_demo_too_short_for_ate(tmp_path):
    result = d2gslam("demo", "--out", tmp_path / "demo", "--frames", "2", "--no-movers")
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("no ATE: 2 frames have ground truth, at least 3 are needed, 0 tracking failures; ")
    assert "moving" not in result.stdout and "0 dynamic Gaussians" in result.stdout


def test_a_second_demo_goes_to_a_fresh_folder(tmp_path, monkeypatch):
    """Without --out, a demo after an earlier one writes d2gslam_demo_2 (the first untouched)."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "d2gslam_demo").mkdir()
    (tmp_path / "d2gslam_demo" / "earlier.txt").write_text("kept")
    result = d2gslam("demo", "--frames", "2", "--no-movers")
    assert result.returncode == 0, result.stderr
    assert "run directory: d2gslam_demo_2/run" in result.stdout
    assert (tmp_path / "d2gslam_demo_2" / "run" / "metrics.json").is_file()
    assert sorted(p.name for p in (tmp_path / "d2gslam_demo").iterdir()) == ["earlier.txt"]


def test_demo_into_a_folder_with_files_names_a_fresh_one(tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "a.txt").write_text("kept")
    (tmp_path / "mine_2").mkdir()
    assert_one_line_error(d2gslam("demo", "--out", out, "--frames", "2"), str(out), f"d2gslam demo --out {out}_3")
    assert sorted(p.name for p in out.iterdir()) == ["a.txt"]


@pytest.mark.parametrize("extra, needle", [([], "run directory not found"), (["--port", "99999"], "--port"),
                                           (["--device", "cuda:99"], "cuda:99")])
def test_view_names_bad_input(tmp_path, extra, needle):
    run = tmp_path / "run"
    if extra:
        run.mkdir()
    result = d2gslam("view", run, *extra)
    assert_one_line_error(result, needle)


def test_run_viewer_port_out_of_range_is_named(make_tum_folder, tmp_path):
    result = run_cmd(make_tum_folder(), tmp_path / "out", "--viewer", "--viewer-port", "70000")
    assert_one_line_error(result, "--viewer-port", "70000")
    assert not (tmp_path / "out").exists()
