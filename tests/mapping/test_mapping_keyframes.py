"""Keyframe selection: each of the four rules triggers on its own and nothing else does."""

import math

import pytest
import torch

from d2gslam_warp.config import load_config
from d2gslam_warp.geometry.se3 import se3_exp
from d2gslam_warp.mapping.keyframes import is_keyframe, relative_motion

CFG = load_config().mapping  # 5 cm, 5 degrees, coverage 0.9, every 10 frames


def pose(translation: float = 0.0, rotation_deg: float = 0.0) -> torch.Tensor:
    """T_cw moved along x and turned about y from the identity."""
    return se3_exp(torch.tensor([translation, 0.0, 0.0, 0.0, math.radians(rotation_deg), 0.0]))


def test_relative_motion_of_a_pure_translation_and_a_pure_rotation():
    assert relative_motion(pose(0.07), torch.eye(4)) == pytest.approx((0.07, 0.0), abs=1e-5)
    assert relative_motion(pose(rotation_deg=7.0), torch.eye(4)) == pytest.approx((0.0, 7.0), abs=1e-3)


@pytest.mark.parametrize("T_cw, coverage, frames_since, expected", [
    (pose(0.04), 0.95, 3, False),
    (pose(0.06), 0.95, 3, True),
    (pose(rotation_deg=4.0), 0.95, 3, False),
    (pose(rotation_deg=6.0), 0.95, 3, True),
    (pose(), 0.85, 3, True),
    (pose(), 0.95, 10, True),
    (pose(), 0.95, 9, False),
])
def test_rules(T_cw, coverage, frames_since, expected):
    assert is_keyframe(T_cw, torch.eye(4), coverage, frames_since, CFG) is expected
