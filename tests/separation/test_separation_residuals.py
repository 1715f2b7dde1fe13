"""Depth residuals R_g and R_p against numpy references and on exact synthetic geometry."""

import numpy as np
import pytest
import torch
from conftest import DEVICES

from d2gslam_warp.data.tum import open_tum_sequence
from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.geometry.se3 import se3_exp
from d2gslam_warp.separation.residuals import geometric_residual, prediction_residual

K = Intrinsics(fx=50.0, fy=52.0, cx=31.5, cy=23.5, width=64, height=48)


def reference_geometric(depth: np.ndarray, depth_prev: np.ndarray, T_pc: np.ndarray, k: Intrinsics):
    """The documented R_g, pixel by pixel in float64."""
    h, w = depth.shape
    value, valid = np.zeros((h, w)), np.zeros((h, w), bool)
    for y in range(h):
        for x in range(w):
            z = depth[y, x]
            if z <= 0:
                continue
            p = T_pc[:3, :3] @ np.array([(x - k.cx) / k.fx * z, (y - k.cy) / k.fy * z, z]) + T_pc[:3, 3]
            if p[2] <= 0:
                continue
            u, v = np.round(k.fx * p[0] / p[2] + k.cx), np.round(k.fy * p[1] / p[2] + k.cy)
            if not (0 <= u <= w - 1 and 0 <= v <= h - 1) or depth_prev[int(v), int(u)] <= 0:
                continue
            value[y, x], valid[y, x] = depth_prev[int(v), int(u)] - p[2], True
    return value, valid


@pytest.mark.parametrize("device", DEVICES)
def test_geometric_matches_reference(device):
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.5, 4.0, (48, 64)).astype(np.float32)
    depth_prev = rng.uniform(0.5, 4.0, (48, 64)).astype(np.float32)
    depth[rng.random((48, 64)) < 0.1] = 0
    depth_prev[rng.random((48, 64)) < 0.1] = 0
    T_pc = se3_exp(torch.tensor([0.05, -0.02, 0.1, 0.03, -0.05, 0.02]))
    ref_value, ref_valid = reference_geometric(depth, depth_prev, T_pc.double().numpy(), K)
    out = geometric_residual(torch.from_numpy(depth).to(device), torch.from_numpy(depth_prev).to(device),
                             T_pc.to(device), K)
    value, valid = out.value.cpu().numpy(), out.valid.cpu().numpy()
    # float32 against float64 may round a projection lying within ~1e-5 px of a pixel border differently
    agree = (valid == ref_valid) & (~valid | np.isclose(value, ref_value, rtol=1e-4, atol=1e-5))
    assert agree.mean() > 0.997, agree.mean()
    assert 0.2 < ref_valid.mean() < 0.95
    assert (value[~valid] == 0).all()


@pytest.mark.parametrize("device", DEVICES)
def test_geometric_small_on_a_static_scene_at_the_true_pose(static_synthetic, device):
    """Exact synthetic depth, frames 0 and 2: with the true relative pose the median R_g is a few
    millimetres (nearest-pixel lookup on slanted walls errs by up to half a pixel's depth change,
    about 1 cm at 64x48); with the pose 5 cm off along the optical axis it is about those 5 cm.
    (A sideways offset would hardly show: depth residuals do not see motion along a wall.)"""
    sequence = open_tum_sequence(static_synthetic)
    gt = sequence.gt_poses()
    depth_prev, depth = (torch.from_numpy(sequence[i].depth).to(device) for i in (0, 2))
    T_pc = torch.tensor(np.linalg.inv(gt[0]) @ gt[2], dtype=torch.float32, device=device)
    good = geometric_residual(depth, depth_prev, T_pc, sequence.intrinsics)
    assert good.valid.float().mean() > 0.8
    assert float(good.value[good.valid].abs().median()) < 0.005
    off = torch.eye(4, device=device)
    off[2, 3] = 0.05
    bad = geometric_residual(depth, depth_prev, off @ T_pc, sequence.intrinsics)
    assert float(bad.value[bad.valid].abs().median()) > 0.04


@pytest.mark.parametrize("device", DEVICES)
def test_prediction_matches_reference(device):
    rng = np.random.default_rng(1)
    depth = rng.uniform(0.5, 4.0, (48, 64)).astype(np.float32)
    depth[rng.random((48, 64)) < 0.1] = 0
    alpha = rng.uniform(0.0, 1.0, (48, 64)).astype(np.float32)
    rendered = (rng.uniform(0.5, 4.0, (48, 64)) * alpha).astype(np.float32)
    out = prediction_residual(*(torch.from_numpy(a).to(device) for a in (depth, rendered, alpha)), 0.5)
    ref_valid = (depth > 0) & (alpha > 0.5)
    ref_value = np.where(ref_valid, rendered / np.maximum(alpha, 1e-12) - depth, 0.0)
    np.testing.assert_array_equal(out.valid.cpu().numpy(), ref_valid)
    np.testing.assert_allclose(out.value.cpu().numpy(), ref_value, rtol=1e-5, atol=1e-6)


def test_rejects_mismatched_images():
    with pytest.raises(ValueError, match="depth images"):
        prediction_residual(torch.zeros(4, 5), torch.zeros(4, 6), torch.zeros(4, 5), 0.5)
