"""The depth levels of dense tracking: halved depths against a block-by-block reference, points and
normals against exact planes and a torch reference of the central differences."""

import pytest
import torch
from conftest import DEVICES

from d2gslam_warp.geometry.camera import Intrinsics, back_project
from d2gslam_warp.tracking.pyramid import DEPTH_SPREAD, NORMAL_SPREAD, halve_depth, points_and_normals

K = Intrinsics(fx=50.0, fy=52.0, cx=31.5, cy=23.5, width=64, height=48)


def reference_normals(points: torch.Tensor) -> torch.Tensor:
    """Central differences in torch, whole-image tensor ops: cross of (right - left) and
    (below - above), unit, facing the camera; zero on the border, without depth or where a
    neighbour's depth is not within ``NORMAL_SPREAD`` of the pixel's."""
    z = points[..., 2]
    normals = torch.zeros_like(points)
    n = torch.cross(points[1:-1, 2:] - points[1:-1, :-2], points[2:, 1:-1] - points[:-2, 1:-1], dim=-1)
    n = n / n.norm(dim=-1, keepdim=True).clamp(min=1e-12)
    centre = z[1:-1, 1:-1, None]
    near = torch.stack([z[1:-1, 2:], z[1:-1, :-2], z[2:, 1:-1], z[:-2, 1:-1]], dim=-1)
    ok = (centre[..., 0] > 0) & ((near > 0) & ((near - centre).abs() <= NORMAL_SPREAD * centre)).all(dim=-1)
    facing = torch.where((n * points[1:-1, 1:-1]).sum(dim=-1, keepdim=True) > 0, -n, n)
    normals[1:-1, 1:-1] = torch.where(ok[..., None], facing, torch.zeros_like(facing))
    return normals


def plane_depth(normal: torch.Tensor, offset: float) -> torch.Tensor:
    """[48, 64] depth of the plane n . x = offset seen through K."""
    v, u = torch.meshgrid(torch.arange(48.0), torch.arange(64.0), indexing="ij")
    rays = torch.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, torch.ones_like(u)], dim=-1)
    return offset / (rays @ normal)


@pytest.mark.parametrize("device", DEVICES)
def test_a_tilted_plane_gets_its_normal_facing_the_camera(device):
    normal = torch.nn.functional.normalize(torch.tensor([0.3, -0.2, 1.0]), dim=0)
    depth = plane_depth(normal, 2.0)
    depth[20:24, 30:34] = 0.0  # a hole: it and its four-neighbours get no normal
    points, normals = (t.cpu() for t in points_and_normals(depth.to(device), K))
    torch.testing.assert_close(points, back_project(depth, K))
    inner = normals[1:-1, 1:-1]
    has = inner.norm(dim=-1) > 0
    missing = torch.zeros(48, 64, dtype=torch.bool)
    missing[19:25, 30:34] = True
    missing[20:24, 29:35] = True
    assert torch.equal(~has, missing[1:-1, 1:-1])
    torch.testing.assert_close(inner[has], -normal.expand(int(has.sum()), 3), atol=1e-5, rtol=0)
    assert (normals[0] == 0).all() and (normals[:, -1] == 0).all()


@pytest.mark.parametrize("device", DEVICES)
def test_normals_match_the_central_differences_in_torch(device):
    """A rough surface with holes and depth edges (about a tenth of the neighbours beyond the
    spread): the kernel's normals equal the whole-image torch computation's within float32
    rounding, and both leave the same pixels without a normal."""
    g = torch.Generator().manual_seed(4)
    depth = 1.5 + 0.05 * torch.rand(48, 64, generator=g)
    depth[torch.rand(48, 64, generator=g) < 0.05] = 0.0
    depth[:, 40:] += 0.3
    points, normals = (t.cpu() for t in points_and_normals(depth.to(device), K))
    reference = reference_normals(back_project(depth, K))
    assert torch.equal(normals.norm(dim=-1) > 0, reference.norm(dim=-1) > 0)
    torch.testing.assert_close(normals, reference, atol=1e-5, rtol=0)
    assert (reference.norm(dim=-1) > 0).float().mean() > 0.5


@pytest.mark.parametrize("device", DEVICES)
def test_halved_depth_is_the_mean_of_each_blocks_valid_depths_unless_they_spread(device):
    """Blocks with one to four valid depths, none, and ones that straddle a depth edge, on an odd
    image (its last row and column dropped), against a block-by-block computation in float64."""
    g = torch.Generator().manual_seed(6)
    depth = 2.0 + 0.02 * torch.rand(49, 65, generator=g)
    depth[:, 33:] += 0.5  # blocks of columns 32-33 straddle the step (unless one side has no depth)
    depth[torch.rand(49, 65, generator=g) < 0.3] = 0.0
    halved = halve_depth(depth.to(device), 32, 24).cpu()
    expected = torch.zeros(24, 32, dtype=torch.float64)
    for y in range(24):
        for x in range(32):
            block = depth[2 * y:2 * y + 2, 2 * x:2 * x + 2].double().flatten()
            valid = block[block > 0]
            if len(valid) and valid.max() - valid.min() <= DEPTH_SPREAD * valid.mean():
                expected[y, x] = valid.mean()
    torch.testing.assert_close(halved.double(), expected, atol=1e-6, rtol=0)
    assert (expected[:, 16] == 0).float().mean() > 0.6 and (expected == 0).float().mean() < 0.1
