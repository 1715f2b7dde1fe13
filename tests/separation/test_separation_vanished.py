"""Keyframe pixels a later frame sees through, and the Gaussians on them, on exact box geometry."""

import pytest
import torch
from conftest import DEVICES

from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.separation.vanished import on_vanished_surface, vanished_pixels

K = Intrinsics(fx=50.0, fy=50.0, cx=31.5, cy=23.5, width=64, height=48)


def lift(depth: torch.Tensor, ys: slice, xs: slice) -> torch.Tensor:
    """[N, 3] camera-frame points of the pixels (ys, xs) at their depth (identity pose: world frame)."""
    y, x = torch.meshgrid(torch.arange(48.0)[ys], torch.arange(64.0)[xs], indexing="ij")
    z = depth[ys, xs]
    return torch.stack([(x - K.cx) / K.fx * z, (y - K.cy) / K.fy * z, z], dim=-1).reshape(-1, 3)


@pytest.mark.parametrize("device", DEVICES)
def test_a_box_that_left_is_seen_through_and_its_gaussians_found(device):
    """Keyframe: a box at 1.5 m (rows 10..24, columns 10..29) before a wall at 3 m. Later frame, same
    pose: the box has moved right by 10 columns and a 2-pixel box appeared at 1 m. Gone: the
    keyframe's box pixels the later frame sees the wall through (columns 10..19); not the part
    still covered by the box, not the tiny box (below min_area), not the wall."""
    wall = torch.full((48, 64), 3.0)
    keyframe = wall.clone()
    keyframe[10:25, 10:30] = 1.5
    later = wall.clone()
    later[10:25, 20:40] = 1.5
    later[40, 50:52] = 1.0
    gone = vanished_pixels(keyframe.to(device), later.to(device), torch.eye(4, device=device), K, 0.2, 20)
    expected = torch.zeros(48, 64, dtype=torch.bool)
    expected[10:25, 10:20] = True
    assert torch.equal(gone.cpu(), expected)
    assert not vanished_pixels(keyframe.to(device), later.to(device), torch.eye(4, device=device), K, 0.2,
                               150).any()
    on_box = lift(keyframe, slice(10, 25), slice(10, 20))
    on_kept_box = lift(keyframe, slice(10, 25), slice(20, 30))
    behind = lift(wall, slice(10, 25), slice(10, 20))
    means = torch.cat([on_box, on_kept_box, behind]).to(device)
    flagged = on_vanished_surface(means, torch.eye(4, device=device), keyframe.to(device), gone, K, 0.2).cpu()
    n = on_box.shape[0]
    assert flagged[:n].all() and not flagged[n:].any()
