"""The whole pipeline with its default settings on a 64x48 synthetic sequence."""

import pytest
import torch

from d2gslam_warp.config import load_config
from d2gslam_warp.data.tum import open_tum_sequence
from d2gslam_warp.geometry.se3 import se3_inverse
from d2gslam_warp.observation import Observation
from d2gslam_warp.pipeline import Pipeline
from d2gslam_warp.run import run

PIXEL_AT_2M = 2.0 / 51.2
"""Width, metres, of one pixel of the 64x48 synthetic camera (f = 51.2 px) at the scene's typical 2 m."""


@pytest.fixture(scope="module")
def default_run(static_synthetic, tmp_path_factory):
    out = tmp_path_factory.mktemp("slam") / "out"
    return run(load_config(None, ["run.progress=false", "data.max_frames=12"]), static_synthetic, out)


def test_tracks_every_frame_to_a_fraction_of_a_pixel(default_run):
    """The trajectory error bound is a quarter of a pixel's footprint at the scene depth (about 1 cm):
    render-based tracking aligns images, so its error scales with the pixel footprint; at 64x48 a
    pixel is ten times wider than at 640x480, where the target is 0.5 cm."""
    metrics = default_run
    assert metrics["frames_matched"] == 12
    assert metrics["tracking_failures"] == 0
    assert metrics["ate_rmse_m"] < 0.25 * PIXEL_AT_2M, metrics["ate_rmse_m"]


def test_map_reproduces_the_keyframes(default_run):
    """Exact synthetic depth: rendered depth within 1 cm and colour well above the untrained map."""
    metrics = default_run
    assert metrics["keyframe_depth_l1_m"] < 0.01, metrics["keyframe_depth_l1_m"]
    assert metrics["keyframe_psnr_db"] > 28.0, metrics["keyframe_psnr_db"]
    assert 0 < metrics["gaussians"] <= 64 * 48 * metrics["keyframes"]


def test_map_size_stays_within_max_gaussians(static_synthetic, tmp_path):
    """Every frame a keyframe, a cap far below one frame's pixels: the map never exceeds it."""
    config = load_config(None, ["run.progress=false", "data.max_frames=5", "tracking.iterations=3",
                                "mapping.iterations=3", "mapping.keyframe_every=1", "mapping.max_gaussians=400"])
    metrics = run(config, static_synthetic, tmp_path / "out")
    assert metrics["keyframes"] == 5
    assert 0 < metrics["gaussians_max"] <= 400


def test_a_garbage_frame_is_flagged_keeps_its_prediction_and_the_run_goes_on(static_synthetic, tmp_path):
    """Frame 5 replaced by noise (random colour, a flat 0.2 m depth): its loss jumps far above the
    recent ones, so it is flagged and keeps the constant-velocity prediction from frames 3 and 4."""
    import shutil

    import cv2
    import numpy as np

    from d2gslam_warp.geometry.motion import predict_next_pose
    from d2gslam_warp.io.trajectory import read_tum_trajectory

    data = tmp_path / "seq"
    shutil.copytree(static_synthetic, data)
    stamp = sorted((data / "rgb").iterdir())[5].name
    rng = np.random.default_rng(0)
    cv2.imwrite(str(data / "rgb" / stamp), rng.integers(0, 256, (48, 64, 3), dtype=np.uint8))
    cv2.imwrite(str(data / "depth" / stamp), np.full((48, 64), 1000, np.uint16))
    config = load_config(None, ["run.progress=false", "data.max_frames=8", "tracking.iterations=30",
                                "mapping.iterations=30"])
    metrics = run(config, data, tmp_path / "out")
    assert metrics["tracking_failure_frames"] == [5] and metrics["frames"] == 8
    _, T_wc = read_tum_trajectory(tmp_path / "out" / "trajectory.txt")
    expected = predict_next_pose([torch.as_tensor(T_wc[3]), torch.as_tensor(T_wc[4])]).numpy()
    np.testing.assert_allclose(T_wc[5], expected, atol=1e-5)


def test_keyframes_beyond_the_mapping_window_keep_only_index_and_pose(static_synthetic):
    """Every frame a keyframe, a window of one, no held frames: after 6 frames only the newest
    keyframe and the one before it hold images; the others keep their frame index and pose, so a
    long run does not hold an image per keyframe."""
    config = load_config(None, ["tracking.iterations=3", "mapping.iterations=3", "mapping.keyframe_every=1",
                                "mapping.window=1", "separation.hold_frames=0"])
    sequence = open_tum_sequence(static_synthetic, max_frames=6)
    pipeline = Pipeline(config, "cpu")
    reports = [pipeline.process(Observation.from_frame(f, sequence.intrinsics, "cpu")) for f in sequence]
    keyframes = pipeline.view().keyframes()
    assert [kf.index for kf in keyframes] == [i for i, r in enumerate(reports) if r.stats.keyframe] == list(range(6))
    assert [kf.index for kf in keyframes if kf.obs is not None] == [4, 5]
    for kf, r in zip(keyframes, reports):
        assert kf.T_cw.shape == (4, 4) and torch.allclose(se3_inverse(kf.T_cw), r.T_wc, atol=1e-5)


def test_metrics_hold_a_memory_timeline_over_the_run(static_synthetic, tmp_path):
    config = load_config(None, ["run.progress=false", "data.max_frames=4", "tracking.iterations=3",
                                "mapping.iterations=3"])
    memory = run(config, static_synthetic, tmp_path / "out")["memory"]
    assert [s["frame"] for s in memory["timeline"]] == [0, 1, 2, 3]
    assert all(0 < s["ram_mib"] <= memory["ram_peak_mib"] and s["gpu_mib"] is None and s["gaussians"] > 0
               for s in memory["timeline"])
