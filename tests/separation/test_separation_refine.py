"""The geometric refiner: prompts take their depth-continuous segment, or what the map does not explain in it."""

import pytest
import torch
from conftest import DEVICES

from d2gslam_warp.separation.refine import dilate, grow_carried, grow_prompts, in_front_of_map


def scene(device: str):
    """40x60: a wall at 3 m, a floor (rows 30..39) rising to 2 m, two boxes the static map lacks:
    A at 1.5 m (rows 10..29, columns 5..19, standing on the floor) and B at 2.0 m touching A's
    right side (rows 5..24, columns 20..34)."""
    static = torch.full((40, 60), 3.0)
    static[30:] = torch.linspace(2.4, 2.0, 10)[:, None]
    depth = static.clone()
    depth[10:30, 5:20] = 1.5
    depth[5:25, 20:35] = 2.0
    depth[0, :] = 0.0  # no reading
    a = torch.zeros(40, 60, dtype=torch.bool)
    a[10:30, 5:20] = True
    b = torch.zeros(40, 60, dtype=torch.bool)
    b[5:25, 20:35] = True
    b[0] = False
    return depth.to(device), static.to(device), a.to(device), b.to(device)


def covered(depth: torch.Tensor) -> torch.Tensor:
    """A static map that renders a surface at every pixel."""
    return torch.ones_like(depth, dtype=torch.bool)


@pytest.mark.parametrize("device", DEVICES)
def test_prompt_grows_into_its_object_only(device):
    depth, static, a, b = scene(device)
    candidates = in_front_of_map(depth, static, torch.ones_like(depth), 0.5, 0.05)
    assert torch.equal(candidates, a | b)
    grown = grow_prompts(torch.tensor([[12.0, 20.0]], device=device), candidates, covered(depth), depth, 0.05, 0.1)
    assert torch.equal(grown, a)
    two = torch.tensor([[12.0, 20.0], [30.0, 8.0]], device=device)
    both = grow_prompts(two, candidates, covered(depth), depth, 0.05, 0.1)
    assert torch.equal(both, a | b)


@pytest.mark.parametrize("device", DEVICES)
def test_prompts_off_the_candidates_or_the_image_grow_nothing(device):
    depth, static, a, b = scene(device)
    candidates = in_front_of_map(depth, static, torch.ones_like(depth), 0.5, 0.05)
    prompts = torch.tensor([[50.0, 35.0], [-3.0, 10.0], [70.0, 10.0]], device=device)
    assert not grow_prompts(prompts, candidates, covered(depth), depth, 0.05, 0.1).any()
    assert not grow_prompts(torch.zeros((0, 2), device=device), candidates, covered(depth), depth, 0.05, 0.1).any()


@pytest.mark.parametrize("device", DEVICES)
def test_a_prompt_takes_its_whole_segment_when_enough_of_it_is_in_front(device):
    """The map wrongly holds A's left half (columns 5..11, as if A had been mapped while at rest):
    the candidates are A's right 8 of 15 columns, 53 % of A's segment."""
    depth, static, a, b = scene(device)
    static[10:30, 5:12] = 1.5
    candidates = in_front_of_map(depth, static, torch.ones_like(depth), 0.5, 0.05)
    right = a.clone()
    right[:, :12] = False
    assert torch.equal(candidates, right | b)
    prompt = torch.tensor([[15.0, 20.0]], device=device)
    assert torch.equal(grow_prompts(prompt, candidates, covered(depth), depth, 0.05, 0.5), a)
    assert torch.equal(grow_prompts(prompt, candidates, covered(depth), depth, 0.05, 0.6), right)


@pytest.mark.parametrize("device", DEVICES)
def test_a_segment_joined_to_the_floor_grows_over_its_candidates_only(device):
    """Box C (rows 20..29, columns 40..49) stands on the floor at the floor's depth where they meet,
    so C and the floor are one segment of 700 px, 100 of them (14 %) in front of the map."""
    depth, static, a, b = scene(device)
    c = torch.zeros_like(a)
    c[20:30, 40:50] = True
    depth[20:30, 40:50] = 2.4
    candidates = in_front_of_map(depth, static, torch.ones_like(depth), 0.5, 0.05)
    assert torch.equal(candidates, a | b | c)
    prompt = torch.tensor([[45.0, 25.0]], device=device)
    assert torch.equal(grow_prompts(prompt, candidates, covered(depth), depth, 0.05, 0.2), c)
    floor = torch.zeros_like(a)
    floor[30:] = True
    assert torch.equal(grow_prompts(prompt, candidates, covered(depth), depth, 0.05, 0.1), c | floor)


@pytest.mark.parametrize("device", DEVICES)
def test_holes_in_the_map_do_not_vouch_for_a_segment(device):
    """The map renders nothing on a lattice of 1-px holes over the wall and the floor (every 3rd row
    and column: 11 % of the pixels). Those holes are candidates, but they must not hand the wall
    and floor segment to a prompt on it; a prompt on A still takes A."""
    depth, static, a, b = scene(device)
    alpha = torch.ones_like(depth)
    holes = torch.zeros_like(a)
    holes[::3, ::3] = True
    holes &= ~(a | b) & (depth > 0)
    alpha[holes] = 0.0
    candidates = in_front_of_map(depth, static, alpha, 0.5, 0.05)
    assert torch.equal(candidates, a | b | holes)
    seen = alpha > 0.5
    on_hole = torch.tensor([[45.0, 3.0]], device=device)
    assert bool(holes[3, 45])
    grown = grow_prompts(on_hole, candidates, seen, depth, 0.05, 0.1)
    single = torch.zeros_like(a)
    single[3, 45] = True
    assert torch.equal(grown, single)
    assert torch.equal(grow_prompts(torch.tensor([[12.0, 20.0]], device=device), candidates, seen, depth, 0.05, 0.1), a)


@pytest.mark.parametrize("device", DEVICES)
def test_a_segment_mostly_under_the_carried_mask_is_taken_whole(device):
    """The map has absorbed A (no candidate on it) and there is no point prompt; the previous mask,
    carried, covers A's left 9 of 15 columns (60 %) and a strip of the wall. A is taken whole at
    carry_share 0.5 but not at 0.7; the wall, barely covered, never."""
    depth, static, a, b = scene(device)
    static[10:30, 5:20] = 1.5
    candidates = in_front_of_map(depth, static, torch.ones_like(depth), 0.5, 0.05)
    assert torch.equal(candidates, b)
    carried = torch.zeros_like(a)
    carried[10:30, 3:14] = True
    none = torch.zeros((0, 2), device=device)
    assert torch.equal(grow_carried(carried, depth, 0.05, 0.5), a)
    assert not grow_carried(carried, depth, 0.05, 0.7).any()
    assert not grow_prompts(none, candidates, covered(depth), depth, 0.05, 0.1).any()


def test_unmapped_pixels_are_candidates():
    depth, static, a, b = scene("cpu")
    alpha = torch.ones_like(depth)
    alpha[35:, 50:] = 0.2
    candidates = in_front_of_map(depth, static * alpha, alpha, 0.5, 0.05)
    expected = a | b
    expected[35:, 50:] = True
    assert torch.equal(candidates, expected)


def test_dilate():
    mask = torch.zeros(7, 9, dtype=torch.bool)
    mask[3, 0] = True
    grown = dilate(mask, 1)
    expected = torch.zeros(7, 9, dtype=torch.bool)
    expected[2:5, 0:2] = True
    assert torch.equal(grown, expected)
    assert torch.equal(dilate(mask, 0), mask)
