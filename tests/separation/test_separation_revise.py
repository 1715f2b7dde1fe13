"""Carrying a mover's mask back over the frames before it was found, on exact box and room geometry."""

import pytest
import torch
from conftest import DEVICES

from d2gslam_warp.config import SeparationConfig
from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.observation import Observation
from d2gslam_warp.separation.revise import RecentFrame, revise_backwards
from d2gslam_warp.separation.surfaces import surface_segments

K = Intrinsics(fx=50.0, fy=50.0, cx=31.5, cy=23.5, width=64, height=48)


def box_at(frame: int) -> torch.Tensor:
    """[48, 64] bool a box (rows 10..24, 12 columns) that moves 2 columns right per frame from
    column 10 at frame 1; frame 0 has no box."""
    box = torch.zeros(48, 64, dtype=torch.bool)
    if frame > 0:
        box[10:25, 8 + 2 * frame:20 + 2 * frame] = True
    return box


def revised_by(recent: list[RecentFrame], confirmed: torch.Tensor, cfg: SeparationConfig) -> list:
    """``revise_backwards`` with each frame's surfaces cut as the separation stage cuts them."""
    return revise_backwards(recent, confirmed, lambda obs: surface_segments(obs.depth, obs.intrinsics, cfg), cfg)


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
    revised = revised_by(recent, box_at(4).to(device), SeparationConfig(dilation=0))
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
    revised = revised_by(recent, box_at(5).to(device), SeparationConfig(dilation=0))
    assert [frame.obs.index for frame, _ in revised] == [3, 2, 1]
    assert torch.equal(recent[4].moving.cpu(), box_at(4))
    recent = still_camera_frames({5: box_at(5)}, 6, device)
    assert revised_by(recent, torch.zeros(48, 64, dtype=torch.bool, device=device), SeparationConfig()) == []
    assert not any(frame.moving.any() for frame in recent[:5])


@pytest.mark.parametrize("device", DEVICES)
def test_what_a_mover_covers_later_is_not_carried_back_onto_it(device):
    """A poster (2 m, its own depth segment on the 3 m wall) hangs where the box (1.5 m) stands in
    frame 4, which hides it; the box had not reached it in frames 1..3. Carried back from frame 4,
    the poster's pixels land on the mask but not at its depth (the box stood in front of them
    then), so the poster is never revised, though the mask covers it whole; the boxes are."""
    poster = torch.zeros(48, 64, dtype=torch.bool)
    poster[12:22, 26:28] = True
    recent = still_camera_frames({4: box_at(4)}, 5, device)
    for frame in recent[:4]:
        frame.obs.depth[poster.to(device) & (frame.obs.depth > 2.0)] = 2.0
    revised = revised_by(recent, box_at(4).to(device), SeparationConfig(dilation=0))
    assert [frame.obs.index for frame, _ in revised] == [3, 2, 1]
    for frame, added in revised:
        assert torch.equal(added.cpu(), box_at(frame.obs.index))


def sliding_box_frames() -> tuple[list[RecentFrame], list[torch.Tensor]]:
    """Four frames of the planar room (still camera) whose box slides 1 cm a frame along x, masked
    only in the last, and each frame's box mask."""
    from planar_scene import K as room
    from planar_scene import planar_scene

    scenes = [planar_scene(("box",), {"box": 0.01 * i}) for i in range(4)]
    boxes = [masks["box"] for _, masks in scenes]
    recent = [RecentFrame(Observation(i, float(i), torch.zeros(60, 80, 3), depth, room), torch.eye(4),
                          boxes[3] if i == 3 else torch.zeros_like(boxes[3]))
              for i, (depth, _) in enumerate(scenes)]
    return recent, boxes


def test_a_slow_box_on_the_floor_is_revised_by_its_face():
    """The sliding box of ``sliding_box_frames`` stands on the floor. Its depth segment runs on into
    the floor and the wall, so by segments nothing is revised (carry_area above the face's size);
    its face, a surface of its own wholly under the carried mask, is revised in each earlier frame,
    and nothing else is."""
    recent, boxes = sliding_box_frames()
    revised = revised_by(recent, boxes[3], SeparationConfig(dilation=0))
    assert [frame.obs.index for frame, _ in revised] == [2, 1, 0]
    for frame, added in revised:
        assert torch.equal(added, boxes[frame.obs.index])
    recent, boxes = sliding_box_frames()
    assert revised_by(recent, boxes[3], SeparationConfig(dilation=0, carry_area=640.0 * 480.0)) == []
