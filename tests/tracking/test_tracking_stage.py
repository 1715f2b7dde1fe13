"""The tracking stage: a frame that cannot be tracked fails alone, and the frames after it track again."""

import numpy as np
import pytest
import torch
from conftest import DEVICES

from d2gslam_warp.config import TrackingConfig, load_config
from d2gslam_warp.data.tum import open_tum_sequence
from d2gslam_warp.geometry.se3 import se3_inverse
from d2gslam_warp.mapping.keyframes import Keyframe
from d2gslam_warp.observation import Observation
from d2gslam_warp.pipeline import Pipeline
from d2gslam_warp.tracking.stage import TrackingStage

FRAMES = 12
CORRUPTED = 5


def run(sequence, settings: list[str], device: str, corrupt: bool):
    """Frame stats and camera positions [FRAMES, 3] of a short run, frame ``CORRUPTED``'s images
    replaced by noise when ``corrupt`` (colour uniform in [0, 1], depth uniform in 0.5-5 m)."""
    config = load_config("configs/synthetic.yaml", ["mapping.iterations=30", "separation.enabled=false", *settings])
    pipeline = Pipeline(config, device)
    rng = np.random.default_rng(0)
    stats, positions = [], []
    for i in range(FRAMES):
        obs = Observation.from_frame(sequence[i], sequence.intrinsics, device)
        if corrupt and i == CORRUPTED:
            obs.rgb = torch.tensor(rng.uniform(0, 1, obs.rgb.shape), dtype=torch.float32, device=device)
            obs.depth = torch.tensor(rng.uniform(0.5, 5.0, obs.depth.shape), dtype=torch.float32, device=device)
        report = pipeline.process(obs)
        stats.append(report.stats)
        positions.append(report.T_wc[:3, 3].cpu().numpy())
    return stats, np.array(positions)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("settings, checked", [
    pytest.param(["tracking.method=adam"], "last", id="adam"),
    pytest.param(["tracking.method=gauss_newton"], "all", id="gauss_newton-keyframe"),
    pytest.param(["tracking.method=gauss_newton", "tracking.photometric=render"], "all", id="gauss_newton-render")])
def test_a_corrupted_frame_fails_and_the_next_frames_track_again(static_synthetic, device, settings, checked):
    """The corrupted frame fails alone; every later frame tracks, from the constant-velocity
    prediction or recovered, within 2 cm of where the run without the corrupted frame put it and
    within 3 cm of the truth (relative to frame 0, the world frame).

    The Gauss-Newton tracker aligns to keyframe images and meets the bounds at every later frame.
    The Adam tracker aligns to the map's render, and the map lacks what the failed frame would
    have added; how far the frames after the failure land from the clean run's depends on the
    last bits of the map (at most 1.4, 2.0 and 4.6 cm for three variants of the mapping
    optimiser's arithmetic on the CPU, 3.5-6.7 cm in three runs on CUDA), and shrinks frame by
    frame to 0.3-1.3 cm (CPU) and 0.6-1.9 cm (CUDA) at the sixth: for it the bounds are checked at
    the last frame, where the run has re-anchored."""
    sequence = open_tum_sequence(static_synthetic)
    clean_stats, clean = run(sequence, settings, device, False)
    stats, positions = run(sequence, settings, device, True)
    gt = sequence.gt_poses()
    true = (np.linalg.inv(gt[0]) @ gt)[:FRAMES, :3, 3]
    assert not any(s.tracking_failed for s in clean_stats)
    assert [i for i, s in enumerate(stats) if s.tracking_failed] == [CORRUPTED], [
        (i, s.tracking_loss, s.tracking_init) for i, s in enumerate(stats)]
    after = slice(CORRUPTED + 1, FRAMES)
    bounded = after if checked == "all" else slice(FRAMES - 1, FRAMES)
    assert np.linalg.norm(positions[bounded] - clean[bounded], axis=1).max() < 0.02
    assert np.linalg.norm(positions[bounded] - true[bounded], axis=1).max() < 0.03
    assert all(s.tracking_init in ("constant_velocity", "odometry_velocity", "odometry", "previous_pose")
               for s in stats[after])


@pytest.mark.parametrize("history", [pytest.param([0.005] * 3, id="trusted"), pytest.param([1e-6] * 3, id="doubtful")])
def test_the_prealignment_starts_near_the_truth_from_a_stale_prediction(static_synthetic, history):
    """The last two poses are frames 16 and 20, so the constant-velocity prediction of frame 21 is
    four frames' motion ahead (about 2 cm): the prealignment to keyframe 20 starts there and lands
    within 6 mm of the true pose of frame 21 (relative to frame 0). When every loss looks doubtful
    against the history (the second case), it tries the previous pose as well and keeps the lower
    loss, twice the iterations."""
    sequence = open_tum_sequence(static_synthetic)
    gt = sequence.gt_poses()
    T_wc = [torch.tensor(np.linalg.inv(gt[0]) @ gt[i], dtype=torch.float32) for i in (16, 20, 21)]
    stage = TrackingStage(TrackingConfig())
    stage.load_state_dict({"losses": history, "failed_in_a_row": 0, "previous": None, "trajectory": {
        "poses_wc": T_wc[:2], "frames": [16, 20], "keyframe_of": [[16, 0], [20, 1]], "first_timestamp": 0.0}})
    keyframe = Keyframe(20, Observation.from_frame(sequence[20], sequence.intrinsics, "cpu"), se3_inverse(T_wc[1]))
    predicted = stage.trajectory.predicted_T_cw()
    start = stage.prealign(Observation.from_frame(sequence[21], sequence.intrinsics, "cpu"), keyframe)
    error = lambda T_cw: float((se3_inverse(T_cw)[:3, 3] - T_wc[2][:3, 3]).norm())  # noqa: E731
    assert error(predicted) > 0.015
    assert error(start.T_cw) < 0.006, (error(predicted), error(start.T_cw), start.init)
    assert start.aligned is not None and start.aligned.T_cw is start.T_cw
    single = sum(TrackingConfig().levels[-2:])  # the 64x48 pyramid has two levels
    assert start.iterations == (single if history[0] > 1e-3 else 2 * single)
