"""The tracking stage: a frame that cannot be tracked fails alone, and the frames after it track again."""

import numpy as np
import pytest
import torch
from conftest import DEVICES

from d2gslam_warp.config import load_config
from d2gslam_warp.data.tum import open_tum_sequence
from d2gslam_warp.observation import Observation
from d2gslam_warp.pipeline import Pipeline

FRAMES = 12
CORRUPTED = 5


def run(sequence, method: str, device: str, corrupt: bool):
    """Frame stats and camera positions [FRAMES, 3] of a short run, frame ``CORRUPTED``'s images
    replaced by noise when ``corrupt`` (colour uniform in [0, 1], depth uniform in 0.5-5 m)."""
    config = load_config("configs/synthetic.yaml", ["mapping.iterations=30", "separation.enabled=false",
                                                    f"tracking.method={method}"])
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
@pytest.mark.parametrize("method", ["adam", "gauss_newton"])
def test_a_corrupted_frame_fails_and_the_next_frames_track_again(static_synthetic, device, method):
    """The corrupted frame fails alone; every later frame tracks, from the constant-velocity
    prediction or recovered, within 2 cm of where the run without the corrupted frame put it and
    within 3 cm of the truth (relative to frame 0, the world frame)."""
    sequence = open_tum_sequence(static_synthetic)
    clean_stats, clean = run(sequence, method, device, False)
    stats, positions = run(sequence, method, device, True)
    gt = sequence.gt_poses()
    true = (np.linalg.inv(gt[0]) @ gt)[:FRAMES, :3, 3]
    assert not any(s.tracking_failed for s in clean_stats)
    assert [i for i, s in enumerate(stats) if s.tracking_failed] == [CORRUPTED], [
        (i, s.tracking_loss, s.tracking_init) for i, s in enumerate(stats)]
    after = slice(CORRUPTED + 1, FRAMES)
    assert np.linalg.norm(positions[after] - clean[after], axis=1).max() < 0.02
    assert np.linalg.norm(positions[after] - true[after], axis=1).max() < 0.03
    assert all(s.tracking_init in ("constant_velocity", "odometry_velocity", "odometry", "previous_pose")
               for s in stats[after])
