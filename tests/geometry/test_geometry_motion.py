"""Constant-velocity prediction on screw motions."""

import pytest
import torch

from d2gslam_warp.geometry.motion import predict_constant_velocity, predict_next_pose
from d2gslam_warp.geometry.se3 import se3_exp


def screw_trajectory(n: int) -> list[torch.Tensor]:
    """Camera-to-world poses T0 exp(k xi), k = 0..n-1: a constant body-frame twist per frame."""
    T0 = se3_exp(torch.tensor([0.5, -1.0, 2.0, 0.3, -0.2, 1.1], dtype=torch.float64))
    xi = torch.tensor([0.05, 0.01, -0.02, 0.02, 0.1, -0.03], dtype=torch.float64)
    return [T0 @ se3_exp(k * xi) for k in range(n)]


def test_screw_motion_predicted_exactly():
    poses = screw_trajectory(4)
    pred = predict_constant_velocity(poses[2], poses[1])
    assert torch.allclose(pred, poses[3], atol=1e-12)


def test_batched_prediction():
    poses = torch.stack(screw_trajectory(5))
    pred = predict_constant_velocity(poses[1:4], poses[0:3])
    assert torch.allclose(pred, poses[2:5], atol=1e-12)


def test_predict_next_pose_history():
    poses = screw_trajectory(4)
    assert predict_next_pose(poses[:1]) is poses[0]
    assert torch.allclose(predict_next_pose(poses[:3]), poses[3], atol=1e-12)
    with pytest.raises(ValueError):
        predict_next_pose([])
