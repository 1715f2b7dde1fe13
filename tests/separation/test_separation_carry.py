"""Carrying the previous frame's mask through the predicted relative pose."""

import numpy as np
import pytest
import torch
from conftest import DEVICES

from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.geometry.se3 import se3_exp
from d2gslam_warp.separation.carry import lookup

K = Intrinsics(fx=50.0, fy=52.0, cx=31.5, cy=23.5, width=64, height=48)


def carry_reference(depth: np.ndarray, mask_prev: np.ndarray, T_pc: np.ndarray) -> np.ndarray:
    """Pixel by pixel: back-project, move into the previous camera, project, round, look up."""
    out = np.zeros_like(mask_prev)
    for v in range(depth.shape[0]):
        for u in range(depth.shape[1]):
            z = float(depth[v, u])
            if z <= 0:
                continue
            x = np.array([(u - K.cx) / K.fx * z, (v - K.cy) / K.fy * z, z, 1.0])
            xp = T_pc @ x
            if xp[2] <= 1e-6:
                continue
            up = int(np.round(K.fx * xp[0] / xp[2] + K.cx))
            vp = int(np.round(K.fy * xp[1] / xp[2] + K.cy))
            if 0 <= up < K.width and 0 <= vp < K.height:
                out[v, u] = mask_prev[vp, up]
    return out


@pytest.mark.parametrize("device", DEVICES)
def test_a_sideways_step_shifts_the_mask_by_its_parallax(device):
    """A wall at 2 m and a camera 0.16 m to the left of the previous one: x_p = x_c + 0.16, so the
    previous pixel of a current pixel lies 50 * 0.16 / 2 = 4 columns to the right."""
    depth = torch.full((48, 64), 2.0)
    depth[30:, :5] = 0.0
    prev = torch.zeros(48, 64, dtype=torch.bool)
    prev[10:20, 20:30] = True
    prev[35:40, 2:6] = True
    T_pc = torch.eye(4)
    T_pc[0, 3] = 0.16
    carried = lookup(depth.to(device), T_pc.to(device), K).values(prev.to(device), False).cpu()
    expected = torch.zeros_like(prev)
    expected[10:20, 16:26] = True
    expected[35:40, 5:2] = True  # the second box lands on pixels without depth: nothing carried
    assert torch.equal(carried, expected)


@pytest.mark.parametrize("device", DEVICES)
def test_carry_matches_a_per_pixel_reference_under_a_random_pose(device):
    g = torch.Generator().manual_seed(3)
    depth = 1.0 + 2.0 * torch.rand(48, 64, generator=g)
    depth[torch.rand(48, 64, generator=g) < 0.1] = 0.0
    prev = torch.rand(48, 64, generator=g) < 0.3
    T_pc = se3_exp(torch.tensor([0.05, -0.03, 0.04, 0.02, -0.03, 0.01], dtype=torch.float64)).float()
    carried = lookup(depth.to(device), T_pc.to(device), K).values(prev.to(device), False).cpu().numpy()
    reference = carry_reference(depth.numpy(), prev.numpy(), T_pc.double().numpy())
    assert (carried != reference).mean() < 1e-3  # float32 rounding may flip a pixel on a half-pixel boundary
    assert reference.sum() > 500


def agreeing_reference(where, inside, v, u, z, depth_prev, margin, reach):
    """Pixel by pixel (float32): a pixel of ``where`` that lands inside agrees when some valid
    depth of ``depth_prev`` in the window around where it lands, clamped into the image, lies
    within ``margin`` of its depth."""
    height, width = depth_prev.shape
    out = np.zeros_like(where)
    for y, x in zip(*np.nonzero(where & inside)):
        for dv in range(-reach, reach + 1):
            for du in range(-reach, reach + 1):
                there = depth_prev[min(max(v[y, x] + dv, 0), height - 1), min(max(u[y, x] + du, 0), width - 1)]
                if there > 0 and abs(z[y, x] - there) <= np.float32(margin):
                    out[y, x] = True
    return out


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("reach", [1, 3])
def test_agreeing_matches_a_per_pixel_reference(device, reach):
    """Agreement within the window around the landing pixel, on a rough surface where about half of
    the compared pixels agree, with holes in the other frame's depth and pixels landing off it."""
    g = torch.Generator().manual_seed(5)
    depth = 1.0 + 0.3 * torch.rand(48, 64, generator=g)
    depth_prev = 1.0 + 0.3 * torch.rand(48, 64, generator=g)
    depth_prev[torch.rand(48, 64, generator=g) < 0.2] = 0.0
    where = torch.rand(48, 64, generator=g) < 0.4
    T_pc = se3_exp(torch.tensor([0.08, -0.02, 0.03, 0.01, 0.04, -0.02], dtype=torch.float64)).float()
    landing = lookup(depth.to(device), T_pc.to(device), K)
    agree = landing.agreeing(where.to(device), depth_prev.to(device), 0.01, reach).cpu().numpy()
    arrays = [t.cpu().numpy() for t in (landing.inside, landing.v, landing.u, landing.z)]
    reference = agreeing_reference(where.numpy(), *arrays, depth_prev.numpy(), 0.01, reach)
    assert np.array_equal(agree, reference)
    compared = (where.numpy() & arrays[0]).sum()
    assert 0.2 * compared < reference.sum() < 0.95 * compared and (~arrays[0]).sum() > 50
