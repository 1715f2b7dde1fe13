"""The geometric refiner: prompts grow over what the static map does not explain, up to depth edges."""

import pytest
import torch
from conftest import DEVICES

from d2gslam_warp.separation.refine import dilate, grow_prompts, in_front_of_map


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


@pytest.mark.parametrize("device", DEVICES)
def test_prompt_grows_into_its_object_only(device):
    depth, static, a, b = scene(device)
    candidates = in_front_of_map(depth, static, torch.ones_like(depth), 0.5, 0.05)
    assert torch.equal(candidates, a | b)
    grown = grow_prompts(torch.tensor([[12.0, 20.0]], device=device), candidates, depth, 0.05)
    assert torch.equal(grown, a)
    both = grow_prompts(torch.tensor([[12.0, 20.0], [30.0, 8.0]], device=device), candidates, depth, 0.05)
    assert torch.equal(both, a | b)


@pytest.mark.parametrize("device", DEVICES)
def test_prompts_off_the_candidates_or_the_image_grow_nothing(device):
    depth, static, a, b = scene(device)
    candidates = in_front_of_map(depth, static, torch.ones_like(depth), 0.5, 0.05)
    prompts = torch.tensor([[50.0, 35.0], [-3.0, 10.0], [70.0, 10.0]], device=device)
    assert not grow_prompts(prompts, candidates, depth, 0.05).any()
    assert not grow_prompts(torch.zeros((0, 2), device=device), candidates, depth, 0.05).any()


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
