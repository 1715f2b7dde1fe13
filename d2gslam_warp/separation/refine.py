"""The default, weight-free mask refiner: grow each prompt into its object by depth continuity.

The frame is cut into depth-continuous segments: 4-connected regions of valid depth, stepping only
between neighbours whose depths differ by at most a relative step. An object held clear of the
scene (thrown, carried, flying) is a segment of its own, ringed by depth jumps to the background.
A prompt takes its whole segment when at least ``min_share`` of the segment lies in front of a
surface the static map renders (nearer than its rendered depth by more than a margin): the
object's moving part vouches for the rest, which the map may still wrongly explain
(a mover seen by frame 0 and mapped there, or one that was at rest). Otherwise the segment is
mostly scene the map explains (a person's feet join the floor, a box rests on a table) and the
prompt grows only over the segment's pixels in front of the map or where the map renders
nothing: up to the object's outline, without leaking into the floor it stands on. Pixels the
map does not cover never vouch for a segment: a young map is full of small holes, and counting
them would hand whole rooms to a prompt. Category-agnostic: balloons and boxes are grown like
people.
"""

import torch
import torch.nn.functional as F
from torch import Tensor

from d2gslam_warp.render.types import expected_depth
from d2gslam_warp.separation.components import Components, connected_components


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


def seeded_regions(components: Components, xy: Tensor) -> Tensor:
    """[K + 1] bool: label 1..K holds one of the pixels ``xy`` [P, 2] long (inside the image); label 0 False."""
    seeded = torch.zeros(components.count + 1, dtype=torch.bool, device=components.labels.device)
    seeded[components.labels[xy[:, 1], xy[:, 0]].long()] = True
    seeded[0] = False
    return seeded


def depth_segments(depth: Tensor, max_step: float) -> Components:
    """The depth-continuous segments of a frame: 4-connected regions of valid depth ``depth``
    [H, W] (metres, 0 = none) whose neighbours differ by at most ``max_step`` of the nearer depth."""
    return connected_components(depth > 0, 4, depth, max_step, measure=False)


def segments_covered(segments: Components, region: Tensor, min_share: float) -> Tensor:
    """[K + 1] bool: label 1..K has at least ``min_share`` of its pixels in ``region`` [H, W] bool;
    label 0 False."""
    hits = torch.bincount(segments.labels.long()[region], minlength=segments.count + 1).double()
    area = torch.cat([hits.new_ones(1), segments.area.double().clamp(min=1)])
    covered = hits / area >= min_share
    covered[0] = False
    return covered


def grow_carried(carried: Tensor, depth: Tensor, max_step: float, min_share: float) -> Tensor:
    """[H, W] bool union of the depth segments of ``depth`` of which at least ``min_share`` is in
    the ``carried`` [H, W] bool mask."""
    return carried_segments(carried, depth, max_step, min_share)[1]


def carried_segments(carried: Tensor, depth: Tensor, max_step: float, min_share: float) -> tuple[Components, Tensor]:
    """The depth segments of ``depth`` and [H, W] bool the union of those of which at least
    ``min_share`` is in the ``carried`` [H, W] bool mask."""
    segments = depth_segments(depth, max_step)
    return segments, segments_covered(segments, carried, min_share)[segments.labels.long()]


def grow_prompts(points_xy: Tensor, candidates: Tensor, covered: Tensor, depth: Tensor, max_step: float,
                 min_share: float) -> Tensor:
    """[H, W] bool pixels the prompts grow into (module docstring).

    Args:
        points_xy: [P, 2] prompt pixels (x, y); prompts off the image or without depth grow nothing.
        candidates: [H, W] bool pixels in front of the static map (``in_front_of_map``).
        covered: [H, W] bool pixels where the static map renders a surface (alpha above its
            threshold); only candidates among them count towards a segment's share.
        depth: [H, W] float32 depth, metres, 0 = none.
        max_step: largest relative depth step between neighbouring pixels of one segment.
        min_share: a prompted segment with at least this share of candidates is taken whole.
    """
    height, width = candidates.shape
    xy = points_xy.round().long()
    xy = xy[(xy[:, 0] >= 0) & (xy[:, 0] < width) & (xy[:, 1] >= 0) & (xy[:, 1] < height)]
    if xy.shape[0] == 0:
        return torch.zeros_like(candidates)
    segments = depth_segments(depth, max_step)
    whole = seeded_regions(segments, xy) & segments_covered(segments, candidates & covered, min_share)
    parts = connected_components(candidates, 4, depth, max_step, measure=False)
    return whole[segments.labels.long()] | seeded_regions(parts, xy)[parts.labels.long()]


def dilate(mask: Tensor, radius: int) -> Tensor:
    """[H, W] bool ``mask`` grown by a (2 radius + 1) square."""
    if radius <= 0:
        return mask
    grown = F.max_pool2d(mask[None, None].float(), 2 * radius + 1, stride=1, padding=radius)
    return grown[0, 0] > 0
