"""Prompt filtering: coarse components and boxes survive only when they touch the detector's regions."""

import torch

from d2gslam_warp.separation.components import connected_components
from d2gslam_warp.separation.prompts import boxes_touching, point_prompts, touching_components


def test_point_prompts_are_centroids_of_touching_coarse_components():
    coarse = torch.zeros(20, 30, dtype=torch.bool)
    coarse[2:5, 2:6] = True  # touches the detector region at (5, 4)
    coarse[10:12, 20:24] = True  # far from it
    coarse[15, 0:3] = True  # touches at one corner pixel (15, 2)
    detector = torch.zeros(20, 30, dtype=torch.bool)
    detector[4:8, 5:9] = True
    detector[15, 2] = True
    components = connected_components(coarse, 8)
    assert touching_components(components, detector).tolist() == [True, False, True]
    prompts = point_prompts(components, detector)
    torch.testing.assert_close(prompts, torch.tensor([[3.5, 3.0], [1.0, 15.0]], dtype=torch.float64))


def test_no_detector_region_no_prompts():
    coarse = torch.zeros(20, 30, dtype=torch.bool)
    coarse[2:5, 2:6] = True
    assert point_prompts(connected_components(coarse, 8), torch.zeros(20, 30, dtype=torch.bool)).shape == (0, 2)


def test_boxes_touching():
    detector = torch.zeros(20, 30, dtype=torch.bool)
    detector[10, 10] = True
    boxes = torch.tensor([
        [10, 10, 10, 10],  # exactly the pixel
        [0, 0, 9, 19],  # ends one column before it
        [5, 5, 15, 15],  # around it
        [11, 0, 29, 19],  # starts one column after it
        [-5, -5, 40, 40],  # the whole image, clipped
        [25, 15, 20, 18],  # empty (x_max < x_min)
    ], dtype=torch.float32)
    assert boxes_touching(boxes, detector).tolist() == [True, False, True, False, True, False]
