"""The run directory of `d2gslam run`: every file of the contract, consistent with each other."""

import json

import cv2
import numpy as np
import pytest

from d2gslam_warp.config import load_config
from d2gslam_warp.data.tum import open_tum_sequence, read_intrinsics_json
from d2gslam_warp.io.dynamic_npz import read_dynamic_npz
from d2gslam_warp.io.ply import read_gaussians_ply
from d2gslam_warp.io.trajectory import read_tum_trajectory
from d2gslam_warp.run import run


@pytest.fixture(scope="module")
def static_run(static_synthetic, tmp_path_factory):
    """The first 8 frames of the static synthetic sequence through the pipeline with few steps."""
    root = tmp_path_factory.mktemp("run")
    config = load_config(None, ["tracking.iterations=5", "mapping.iterations=5", "run.progress=false",
                                "data.max_frames=8"])
    metrics = run(config, static_synthetic, root / "out")
    return static_synthetic, root / "out", config, metrics


def test_contract_files_exist(static_run):
    data, out, _, _ = static_run
    names = sorted(p.name for p in out.iterdir())
    assert names == ["config.yaml", "intrinsics.json", "map", "masks", "metrics.json", "trajectory.txt"]
    assert (out / "map" / "static.ply").is_file()
    assert read_intrinsics_json(out / "intrinsics.json") == open_tum_sequence(data).intrinsics


def test_config_round_trips(static_run):
    _, out, config, _ = static_run
    assert load_config(out / "config.yaml") == config


def test_trajectory_has_every_frame_at_rgb_timestamps(static_run):
    data, out, _, _ = static_run
    stamps, T_wc = read_tum_trajectory(out / "trajectory.txt")
    sequence = open_tum_sequence(data)
    np.testing.assert_allclose(stamps, sequence.timestamps[:8], atol=1e-6)
    np.testing.assert_allclose(T_wc[0], np.eye(4), atol=1e-6)
    R = T_wc[:, :3, :3]
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.tile(np.eye(3), (len(R), 1, 1)), atol=1e-5)


def test_metrics_agree_with_files(static_run):
    _, out, _, returned = static_run
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics == returned
    ply = read_gaussians_ply(out / "map" / "static.ply")
    assert len(ply["means"]) == metrics["gaussians"] > 0
    assert metrics["frames"] == metrics["frames_matched"] == 8
    assert "SE(3) Umeyama" in metrics["protocol"]
    for key in ("ate_rmse_m", "rpe_trans_m", "keyframe_psnr_db", "keyframe_depth_l1_m"):
        assert np.isfinite(metrics[key]), key
    assert metrics["timings"]["tracking_ms"]["mean"] > 0 and metrics["timings"]["kernel_load_ms"] > 0
    high_water_kib = int(next(line for line in open("/proc/self/status") if line.startswith("VmHWM")).split()[1])
    assert 100 < metrics["memory"]["ram_peak_mib"] <= high_water_kib / 1024 + 1
    assert metrics["memory"]["gpu_peak_mib"] is None


def test_a_mask_per_frame(static_run):
    """A static scene: one 8-bit mask per rgb timestamp, all empty, and no mask scores without movers."""
    data, out, _, metrics = static_run
    sequence = open_tum_sequence(data)
    names = sorted(p.name for p in (out / "masks").iterdir())
    assert names == sorted(f"{t:.6f}.png" for t in sequence.timestamps[:8])
    for name in names:
        mask = cv2.imread(str(out / "masks" / name), cv2.IMREAD_UNCHANGED)
        assert mask.dtype == np.uint8 and mask.shape == (48, 64) and not mask.any()
    assert metrics["frames_with_motion"] == 0 and metrics["mask_frames"] == 0


def test_separation_writes_the_masks_it_used(mover_synthetic, tmp_path):
    """Separation on, a sequence with movers: one mask per frame, as many non-empty ones as the
    metrics count, and mask scores over the frames whose ground truth shows a mover."""
    config = load_config(None, ["tracking.iterations=5", "mapping.iterations=5", "run.progress=false",
                                "data.max_frames=8", "separation.enabled=true", "dynamic.iterations=5"])
    metrics = run(config, mover_synthetic, tmp_path / "out")
    masks = [cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in sorted((tmp_path / "out" / "masks").iterdir())]
    assert len(masks) == 8
    assert all(set(np.unique(m)) <= {0, 255} for m in masks)
    assert sum(bool(m.any()) for m in masks) == metrics["frames_with_motion"]
    assert metrics["mask_frames"] > 0
    assert 0.0 <= metrics["mask_iou"] <= 1.0
    dynamic, _ = read_dynamic_npz(tmp_path / "out" / "map" / "dynamic.npz")
    assert len(dynamic) == metrics["dynamic_gaussians"] > 0
    assert metrics["render_region"] == "ground-truth masks" and metrics["render_dynamic_frames"] > 0
    assert 10.0 < metrics["render_dynamic_psnr_db"] < 60.0 and 10.0 < metrics["render_psnr_db"] < 60.0
    assert 0.0 <= metrics["render_background_dynamic_alpha"] < 1.0


def test_ground_truth_for_some_frames_gives_the_ate_over_those(static_synthetic, tmp_path):
    """Ground truth ending after the fifth of eight frames: ATE and RPE over those five, the other
    three counted, not the ATE dropped."""
    import shutil

    from d2gslam_warp.eval.trajectory import ate

    data = tmp_path / "seq"
    shutil.copytree(static_synthetic, data)
    stamps = open_tum_sequence(data).timestamps[:8]
    lines = (data / "groundtruth.txt").read_text().splitlines()
    kept = [line for line in lines if line.startswith("#") or float(line.split()[0]) <= stamps[4] + 1e-9]
    (data / "groundtruth.txt").write_text("\n".join(kept) + "\n")
    config = load_config(None, ["tracking.iterations=5", "mapping.iterations=5", "run.progress=false",
                                "data.max_frames=8"])
    metrics = run(config, data, tmp_path / "out")
    assert metrics["frames_matched"] == 5 and metrics["frames_without_ground_truth"] == 3
    assert "3 frames without ground truth left out" in metrics["protocol"]
    t, T = read_tum_trajectory(tmp_path / "out" / "trajectory.txt")
    t_gt, T_gt = read_tum_trajectory(static_synthetic / "groundtruth.txt")
    expected = ate(t[:5], T[:5], t_gt, T_gt, max_dt=1e-4)["ate_rmse_m"]
    assert metrics["ate_rmse_m"] == pytest.approx(expected, abs=1e-6)


def test_ground_truth_for_two_frames_says_why_there_is_no_ate(static_synthetic, tmp_path):
    import shutil

    from d2gslam_warp.run import trajectory_metrics

    data = tmp_path / "seq"
    shutil.copytree(static_synthetic, data)
    lines = [line for line in (data / "groundtruth.txt").read_text().splitlines() if not line.startswith("#")]
    (data / "groundtruth.txt").write_text("\n".join(lines[:2]) + "\n")
    sequence = open_tum_sequence(data, max_frames=6)
    metrics = trajectory_metrics(sequence, np.tile(np.eye(4), (6, 1, 1)))
    assert metrics == {"frames_without_ground_truth": 4,
                       "protocol": "no ATE: 2 frames have ground truth, at least 3 are needed"}


def test_rgb_images_without_depth_are_counted_and_said(make_tum_folder, tmp_path, capsys):
    """An rgb image whose depth image is missing from depth.txt is left out of the run, said on
    stderr and counted in metrics.json."""
    folder = make_tum_folder(frames=5)
    lines = (folder / "depth.txt").read_text().splitlines()
    (folder / "depth.txt").write_text("\n".join(lines[:3] + lines[4:]) + "\n")
    config = load_config(None, ["tracking.iterations=3", "mapping.iterations=3", "run.progress=false"])
    metrics = run(config, folder, tmp_path / "out")
    assert metrics["frames"] == 4 and metrics["rgb_without_depth"] == 1
    assert json.loads((tmp_path / "out" / "metrics.json").read_text())["rgb_without_depth"] == 1
    assert (f"note: {folder}: 1 rgb image(s) without a depth image within data.max_dt=0.02 s, left out"
            in capsys.readouterr().err)
    assert len(read_tum_trajectory(tmp_path / "out" / "trajectory.txt")[0]) == 4
