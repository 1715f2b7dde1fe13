"""The default, weight-free mask refiner: grow each prompt into its object by depth continuity.

A prompt grows over the pixels whose observed surface lies in front of the static map (nearer than
its rendered depth by more than a margin, or where the map renders nothing), stepping only
between neighbours whose depths differ by at most a relative step: a person grows up to their
outline, where the depth jumps to the background, and does not leak into the floor they stand on,
which the map already explains. Category-agnostic: balloons and boxes are grown like people.
"""

import torch
import torch.nn.functional as F
from torch import Tensor

from d2gslam_warp.render.types import expected_depth
from d2gslam_warp.separation.components import connected_components


def in_front_of_map(depth: Tensor, rendered_depth: Tensor, alpha: Tensor, min_alpha: float, margin: float) -> Tensor:
    """[H, W] bool pixels with depth nearer than the static map's expected depth by more than
    ``margin`` metres, or with depth where the map's alpha is at most ``min_alpha``.

    Args:
        depth: [H, W] observed depth, metres, 0 = none.
        rendered_depth: [H, W] alpha-weighted depth rendered from the static map, metres.
        alpha: [H, W] rendered alpha.
    """
    expected = expected_depth(rendered_depth, alpha)
    return (depth > 0) & ((alpha <= min_alpha) | (depth < expected - margin))


def grow_prompts(points_xy: Tensor, candidates: Tensor, depth: Tensor, max_step: float) -> Tensor:
    """[H, W] bool union of the depth-continuous regions of ``candidates`` that hold a prompt.

    Args:
        points_xy: [P, 2] prompt pixels (x, y); prompts off the image or off the candidates grow nothing.
        candidates: [H, W] bool pixels a prompt may grow over.
        depth: [H, W] float32 depth, metres.
        max_step: largest relative depth step between neighbouring pixels of one region.
    """
    height, width = candidates.shape
    if points_xy.shape[0] == 0:
        return torch.zeros_like(candidates)
    components = connected_components(candidates, 4, depth, max_step)
    xy = points_xy.round().long()
    inside = (xy[:, 0] >= 0) & (xy[:, 0] < width) & (xy[:, 1] >= 0) & (xy[:, 1] < height)
    xy = xy[inside]
    seeded = torch.zeros(components.count + 1, dtype=torch.bool, device=candidates.device)
    seeded[components.labels[xy[:, 1], xy[:, 0]].long()] = True
    seeded[0] = False
    return seeded[components.labels.long()]


def dilate(mask: Tensor, radius: int) -> Tensor:
    """[H, W] bool ``mask`` grown by a (2 radius + 1) square."""
    if radius <= 0:
        return mask
    grown = F.max_pool2d(mask[None, None].float(), 2 * radius + 1, stride=1, padding=radius)
    return grown[0, 0] > 0
