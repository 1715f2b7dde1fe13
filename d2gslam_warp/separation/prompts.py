"""Prompts for the mask refiner (paper Sec. 3.B): coarse regions and boxes confirmed by the detector.

A point prompt is the centroid of a connected component of the coarse dynamic regions (R_p above
tau_d) that shares at least one pixel with a dynamic detector component; a box prompt is a
detector box that contains at least one pixel of a dynamic detector component. Prompts failing
the test sit on map or pose errors, or on objects that do not move.
"""

import torch
from torch import Tensor

from d2gslam_warp.separation.components import Components, label_counts


def touching_components(components: Components, region: Tensor) -> Tensor:
    """[K] bool components with at least one pixel in ``region`` [H, W] bool."""
    return label_counts(components, region)[1:] > 0


def point_prompts(coarse: Components, detector_mask: Tensor) -> Tensor:
    """[P, 2] float64 (x, y) centroids of the coarse components that touch ``detector_mask`` [H, W]."""
    return coarse.centroid[touching_components(coarse, detector_mask)]


def regions_touching(components: Components, region: Tensor) -> Tensor:
    """[H, W] bool the pixels of the components with at least one pixel in ``region`` [H, W] bool."""
    keep = torch.cat([region.new_zeros(1), touching_components(components, region)])
    return keep[components.labels.long()]


def large_regions(components: Components, min_area: int) -> Tensor:
    """[H, W] bool the pixels of the components of more than ``min_area`` pixels."""
    keep = torch.cat([components.area.new_zeros(1, dtype=torch.bool), components.area > min_area])
    return keep[components.labels.long()]


def boxes_touching(boxes: Tensor, detector_mask: Tensor) -> Tensor:
    """[B] bool boxes [B, 4] (x_min, y_min, x_max, y_max, inclusive pixels, clipped to the image)
    that contain at least one pixel of ``detector_mask`` [H, W] bool."""
    height, width = detector_mask.shape
    integral = torch.zeros((height + 1, width + 1), dtype=torch.int64, device=detector_mask.device)
    integral[1:, 1:] = detector_mask.long().cumsum(0).cumsum(1)
    b = boxes.round().long()
    x0, y0 = b[:, 0].clamp(0, width), b[:, 1].clamp(0, height)
    x1, y1 = (b[:, 2] + 1).clamp(0, width), (b[:, 3] + 1).clamp(0, height)
    inside = integral[y1, x1] - integral[y0, x1] - integral[y1, x0] + integral[y0, x0]
    return (inside > 0) & (x1 > x0) & (y1 > y0)
