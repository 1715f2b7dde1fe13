"""The dynamic detector: area filtering of R_g components, and its verdicts on synthetic sequences."""

import cv2
import numpy as np
import torch

from d2gslam_warp.data.tum import open_tum_sequence
from d2gslam_warp.resolution import area_at_resolution
from d2gslam_warp.separation.detector import detect_dynamic
from d2gslam_warp.separation.residuals import Residual, geometric_residual


def test_keeps_only_large_components_of_valid_pixels():
    value = torch.zeros(48, 64)
    valid = torch.ones(48, 64, dtype=torch.bool)
    value[10:15, 20:26] = -0.5  # 30 px: dynamic (the magnitude counts: uncovered background is negative)
    value[30, 5] = value[31, 5] = value[30, 6] = 0.5  # 3 px: noise
    value[40:48, 40:60] = 0.5  # 160 px, but not valid
    valid[40:48, 40:60] = False
    value[2:4, 2:4] = 0.19  # below the threshold
    detection = detect_dynamic(Residual(value, valid), threshold=0.2, min_area=10)
    assert detection.has_dynamic
    expected = torch.zeros(48, 64, dtype=torch.bool)
    expected[10:15, 20:26] = True
    assert torch.equal(detection.mask(), expected)
    assert detection.components.count == 2
    assert not detect_dynamic(Residual(value, valid), threshold=0.6, min_area=10).has_dynamic


def verdicts(folder, threshold: float) -> list[tuple[bool, bool]]:
    """(detector fired, ground-truth mask not empty) for frames 2, 8, ..., 56 against two frames before,
    at the true relative poses; sigma_d = 400 px at 640x480."""
    sequence = open_tum_sequence(folder)
    gt = sequence.gt_poses()
    masks = sorted((folder / "masks").iterdir())
    out = []
    for i in range(2, 60, 6):
        T_pc = torch.tensor(np.linalg.inv(gt[i - 2]) @ gt[i], dtype=torch.float32)
        r = geometric_residual(torch.from_numpy(sequence[i].depth), torch.from_numpy(sequence[i - 2].depth), T_pc,
                               sequence.intrinsics)
        fired = detect_dynamic(r, threshold, area_at_resolution(400, 64, 48)).has_dynamic
        out.append((fired, bool((cv2.imread(str(masks[i]), cv2.IMREAD_UNCHANGED) > 0).any())))
    return out


def test_fires_on_movers_and_stays_quiet_on_the_static_scene(mover_synthetic, static_synthetic):
    """At a 0.2 m threshold (0.1 m already fires on depth edges of the static room at 64x48)."""
    assert all(fired and moving for fired, moving in verdicts(mover_synthetic, 0.2))
    assert not any(fired for fired, _ in verdicts(static_synthetic, 0.2))
