"""The static mapping stage's use of the motion mask."""

import cv2
import numpy as np
import torch

from d2gslam_warp.config import MappingConfig, SeparationConfig
from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.mapping.static_stage import StaticMappingStage
from d2gslam_warp.observation import Observation
from d2gslam_warp.separation.motion_mask import UNMASKED, MotionMask


def test_a_keyframe_keeps_the_mask_and_its_ring_out_of_its_static_pixels():
    """A wall at 2 m, a 10 x 10 mask with a one-pixel ring: the keyframe's static pixels are all
    but the mask grown by a 3 x 3 square (OpenCV's dilation)."""
    k = Intrinsics(fx=50.0, fy=50.0, cx=31.5, cy=23.5, width=64, height=48)
    obs = Observation(0, 0.0, torch.full((48, 64, 3), 0.5), torch.full((48, 64), 2.0), k)
    stage = StaticMappingStage(MappingConfig(), SeparationConfig(enabled=False), torch.device("cpu"), 0)
    stage.seed(obs, torch.eye(4))
    moving = torch.zeros(48, 64, dtype=torch.bool)
    moving[10:20, 30:40] = True
    mask = MotionMask(moving, True, 0, True, torch.where(moving, 0, UNMASKED).to(torch.uint8),
                      moving.to(torch.uint8), ring=1)
    keyframe = stage.add_keyframe(Observation(1, 0.1, obs.rgb, obs.depth, k), torch.eye(4), mask)
    ring = cv2.dilate(moving.numpy().astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    assert np.array_equal(keyframe.static_pixels.numpy(), ~ring)
