"""The default, weight-free mask refiner: grow each prompt into its object over motion evidence.

An object is what a prompt reaches through pixels that show motion by themselves or lie on a
surface that does (``evidence.py``), stepping only between depth-continuous neighbours. A box
sliding on a table is its faces: each a surface that mostly sees itself in front of the map or
where an earlier frame saw past it; the table top it rests on shows no such evidence and stops
the growth, as the floor does below a walker and the wall behind a board leaning on it. The parts
of a mover the map wrongly explains (a mover seen by frame 0 and mapped there, or one that was at
rest) come with the surfaces that carry evidence; the pixels the map does not cover vouch for
nothing (a young map is full of small holes, and counting them would hand whole rooms to a
prompt). Category-agnostic: balloons and boxes are grown like people.
"""

import torch
from torch import Tensor

from d2gslam_warp.config import SeparationConfig
from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.resolution import area_at_resolution
from d2gslam_warp.separation.components import Components, connected_components, covered_components, label_counts
from d2gslam_warp.separation.evidence import Evidence


def depth_segments(depth: Tensor, max_step: float) -> Components:
    """The depth-continuous segments of a frame: 4-connected regions of valid depth ``depth``
    [H, W] (metres, 0 = none) whose neighbours differ by at most ``max_step`` of the nearer depth."""
    return connected_components(depth > 0, 4, depth, max_step, measure=False)


def carried_segments(carried: Tensor, depth: Tensor, max_step: float, min_share: float) -> tuple[Components, Tensor]:
    """The depth segments of ``depth`` and [H, W] bool the union of those of which at least
    ``min_share`` is in the ``carried`` [H, W] bool mask."""
    segments = depth_segments(depth, max_step)
    return segments, covered_components(segments, carried, min_share)[segments.labels.long()]


def carried_regions(carried: Tensor, depth: Tensor, surfaces: Components, cfg: SeparationConfig,
                    intrinsics: Intrinsics) -> tuple[Components, Tensor]:
    """The depth segments of ``depth`` [H, W] (metres, 0 = none) and [H, W] bool what the
    ``carried`` [H, W] bool mask keeps of the frame: the depth segments and the ``surfaces``
    (``surfaces.surface_segments``) larger than ``separation.carry_area`` of which at least
    ``separation.carry_share`` is carried (forward, ``motion_mask.carried_on``, and back,
    ``revise.revise_backwards``)."""
    segments, whole = carried_segments(carried, depth, cfg.depth_step, cfg.carry_share)
    large = area_at_resolution(cfg.carry_area, intrinsics.width, intrinsics.height)
    return segments, whole | carried_surfaces(carried, surfaces, cfg.carry_share, large)


def carried_surfaces(carried: Tensor, surfaces: Components, min_share: float, min_area: float) -> Tensor:
    """[H, W] bool union of the ``surfaces`` (``surfaces.surface_segments``) larger than
    ``min_area`` pixels of which at least ``min_share`` is in the ``carried`` [H, W] bool mask: a
    box sliding on a table is one depth segment with the table, but each of its faces is a surface
    of its own."""
    keep = covered_components(surfaces, carried, min_share)
    keep[1:] &= surfaces.area > min_area
    return keep[surfaces.labels.long()]


def prompt_pixels(points_xy: Tensor, shape: torch.Size) -> Tensor:
    """[H, W] bool the pixels of the point prompts ``points_xy`` [P, 2] (x, y) that lie on the image."""
    height, width = shape
    xy = points_xy.round().long()
    xy = xy[(xy[:, 0] >= 0) & (xy[:, 0] < width) & (xy[:, 1] >= 0) & (xy[:, 1] < height)]
    pixels = torch.zeros(shape, dtype=torch.bool, device=points_xy.device)
    pixels[xy[:, 1], xy[:, 0]] = True
    return pixels


def grow_prompts(points_xy: Tensor, seeds: Tensor, evidence: Evidence, depth: Tensor, max_step: float,
                 min_share: float) -> Tensor:
    """[H, W] bool pixels the prompts grow into (module docstring).

    Args:
        points_xy: [P, 2] point prompts (x, y), pixels; those off the image grow nothing.
        seeds: [H, W] bool further pixels to grow from where they lie on a surface that carries
            evidence (the detector's regions: a strip along a static depth edge, misregistered,
            seeds nothing).
        evidence: the frame's motion evidence.
        depth: [H, W] float32 depth, metres, 0 = none.
        max_step: largest relative depth step between neighbouring pixels of one object.
        min_share: a surface carries evidence when at least this share of its known pixels has it.
    """
    carried = evidence.carried(min_share)
    region = evidence.moving | carried
    start = (prompt_pixels(points_xy.to(depth.device), depth.shape) & region) | (seeds & carried)
    if not start.any():
        return torch.zeros_like(region)
    objects = connected_components(region, 4, depth, max_step, measure=False)
    reached = label_counts(objects, start) > 0
    reached[0] = False
    return reached[objects.labels.long()]
