"""Carrying a mover's mask back over the frames before it was found, on exact box geometry."""

import pytest
import torch
from conftest import DEVICES

from d2gslam_warp.config import SeparationConfig
from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.observation import Observation
from d2gslam_warp.separation.revise import RecentFrame, revise_backwards

K = Intrinsics(fx=50.0, fy=50.0, cx=31.5, cy=23.5, width=64, height=48)


def box_at(frame: int) -> torch.Tensor:
    """[48, 64] bool a box (rows 10..24, 12 columns) that moves 2 columns right per frame from
    column 10 at frame 1; frame 0 has no box."""
    box = torch.zeros(48, 64, dtype=torch.bool)
    if frame > 0:
        box[10:25, 8 + 2 * frame:20 + 2 * frame] = True
    return box


def still_camera_frames(masked: dict[int, torch.Tensor], count: int, device: str) -> list[RecentFrame]:
    """Frames 0..count-1 of a still camera before a wall at 3 m with the box at 1.5 m, each with its
    mask from ``masked`` (frame index -> mask; empty for the others)."""
    recent = []
    for i in range(count):
        depth = torch.full((48, 64), 3.0)
        depth[box_at(i)] = 1.5
        obs = Observation(i, float(i), torch.zeros(48, 64, 3, device=device), depth.to(device), K)
        mask = masked.get(i, torch.zeros(48, 64, dtype=torch.bool)).to(device)
        recent.append(RecentFrame(obs, torch.eye(4, device=device), mask))
    return recent


@pytest.mark.parametrize("device", DEVICES)
def test_a_mask_found_late_is_carried_back_until_the_mover_is_gone(device):
    """The box is in frames 1..4, masked only in frame 4. Frames 3, 2 and 1 get exactly their box
    (each earlier box is 10 of 12 columns under the later mask); frame 0, which only sees the
    wall, gains nothing and ends the walk."""
    recent = still_camera_frames({4: box_at(4)}, 5, device)
    revised = revise_backwards(recent, box_at(4).to(device), SeparationConfig(dilation=0))
    assert [frame.obs.index for frame, _ in revised] == [3, 2, 1]
    for frame, added in revised:
        assert torch.equal(added.cpu(), box_at(frame.obs.index))
        assert torch.equal(frame.moving.cpu(), box_at(frame.obs.index))
    assert not recent[0].moving.any()


@pytest.mark.parametrize("device", DEVICES)
def test_the_walk_passes_frames_that_already_hold_the_mover(device):
    """The box is masked in frames 4 and 5 and confirmed only in frame 5 (seen twice): carried back
    from frame 5, frame 4 gains nothing but the walk goes on, and frames 3, 2 and 1 get their box.
    An empty confirmed mask (a detection of one frame) revises nothing."""
    recent = still_camera_frames({4: box_at(4), 5: box_at(5)}, 6, device)
    revised = revise_backwards(recent, box_at(5).to(device), SeparationConfig(dilation=0))
    assert [frame.obs.index for frame, _ in revised] == [3, 2, 1]
    assert torch.equal(recent[4].moving.cpu(), box_at(4))
    recent = still_camera_frames({5: box_at(5)}, 6, device)
    assert revise_backwards(recent, torch.zeros(48, 64, dtype=torch.bool, device=device), SeparationConfig()) == []
    assert not any(frame.moving.any() for frame in recent[:5])
