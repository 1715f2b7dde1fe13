"""The whole mask generation on exact inputs: true relative poses and a perfect static map."""

import numpy as np
import pytest
import torch
from conftest import DEVICES

from d2gslam_warp.config import SeparationConfig
from d2gslam_warp.data.tum import open_tum_sequence
from d2gslam_warp.eval.masks import mask_scores
from d2gslam_warp.observation import Observation
from d2gslam_warp.render.types import RenderOutput
from d2gslam_warp.separation.motion_mask import motion_mask


@pytest.fixture(scope="module")
def paired(mover_synthetic, static_synthetic):
    """The mover sequence and the static one of the same seed: same room, same camera path, so the
    static sequence's depth is exactly what a perfect static map renders."""
    return open_tum_sequence(mover_synthetic), open_tum_sequence(static_synthetic)


@pytest.mark.parametrize("device", DEVICES)
def test_masks_match_ground_truth_with_a_perfect_map(paired, device):
    """Every second frame with a visible mover, against the frame two before: mean IoU above 0.8
    (measured on CPU over 29 frames: IoU 0.86, precision 0.87, recall 0.99)."""
    movers, static = paired
    gt = movers.gt_poses()
    scores = []
    for i in range(2, 60, 2):
        frame = movers[i]
        if not frame.motion_mask_gt.any():
            continue
        obs = Observation.from_frame(frame, movers.intrinsics, device)
        previous = Observation.from_frame(movers[i - 2], movers.intrinsics, device)
        T_pc = torch.tensor(np.linalg.inv(gt[i - 2]) @ gt[i], dtype=torch.float32, device=device)
        depth = torch.from_numpy(static[i].depth).to(device)
        render = RenderOutput(torch.zeros(48, 64, 3, device=device), depth, torch.ones_like(depth))
        result = motion_mask(obs, previous, T_pc, lambda r=render: r, SeparationConfig())
        assert result.detected
        scores.append(mask_scores(result.dynamic.cpu().numpy(), frame.motion_mask_gt))
    assert len(scores) >= 20
    assert np.mean([s["iou"] for s in scores]) > 0.8
