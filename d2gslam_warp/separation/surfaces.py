"""A frame cut into smooth surfaces: the units the mask refiner asks for motion evidence.

Two neighbouring pixels lie on one surface when their depths are continuous (a relative step of at
most ``separation.depth_step``), their normals are within ``separation.surface_angle`` and each
point lies within ``separation.surface_offset`` of its depth from the other's tangent plane. A box
standing on the floor meets it at a crease (normals 90 degrees apart) and a board leaning on a wall
sits in front of it (parallel planes a board's thickness apart), so each is a surface of its own
although depth runs on continuously into its support; a curved object (a ball, a person) stays
whole, since neighbouring normals on it differ by little. Normals come from one-sided differences
of the back-projected points, along each image axis towards the side that runs on flat (on a
crease, along the face the pixel lies on); a pixel without a depth-continuous neighbour along an
image axis has none and joins no surface (a one-pixel surface of its own).
"""

import math

import torch
import torch.nn.functional as F
from torch import Tensor

from d2gslam_warp.config import SeparationConfig
from d2gslam_warp.geometry.camera import Intrinsics, back_project
from d2gslam_warp.separation.components import Components, Surfaces, connected_components


def one_sided(points: Tensor, near: Tensor, far: Tensor, near_ok: Tensor, far_ok: Tensor) -> tuple[Tensor, Tensor]:
    """The step [H, W, 3] from ``points`` to the ``near`` neighbour on one side, and [H, W] how
    far that side bends: the change from that step to the next one, to ``far``, where both
    neighbours are continuous (``near_ok``, ``far_ok``), +inf where only the near one is, and NaN
    where it is not (no step)."""
    step = near - points
    bend = torch.where(far_ok, (far - near - step).norm(dim=-1), torch.full_like(step[..., 0], float("inf")))
    return step, torch.where(near_ok, bend, torch.full_like(bend, float("nan")))


def tangent(points: Tensor, ahead: tuple[Tensor, Tensor], behind: tuple[Tensor, Tensor]) -> Tensor:
    """[H, W, 3] difference of ``points`` along one image axis, one-sided: towards the side that
    bends less (``one_sided``; ``behind``'s step is negated), so that on a crease each pixel takes
    the normal of the face its side runs flat along (a walker's front, or the floor in front of
    it), never a blend of both that would bridge the faces; towards the shorter step where neither
    side runs on; zero where neither neighbour is continuous."""
    (step_a, bend_a), (step_b, bend_b) = ahead, behind
    step_b = -step_b
    has_a, has_b = ~bend_a.isnan(), ~bend_b.isnan()
    shorter_a = step_a.norm(dim=-1) <= step_b.norm(dim=-1)
    flatter_a = torch.where(bend_a.isinf() & bend_b.isinf(), shorter_a, bend_a <= bend_b)
    take_a = has_a & (~has_b | flatter_a)
    return torch.where(take_a[..., None], step_a,
                       torch.where(has_b[..., None], step_b, torch.zeros_like(points)))


def surface_normals(depth: Tensor, points: Tensor, max_step: float) -> Tensor:
    """[H, W, 3] float32 unit normals from one-sided differences of ``points`` [H, W, 3] towards
    the neighbours whose depth is continuous with the pixel's (within ``max_step`` of the nearer
    depth; ``depth`` [H, W], metres, 0 = none; ``tangent``), zero where an axis has neither or at a
    pixel without depth."""
    h, w = depth.shape
    d = F.pad(depth[None, None], (2, 2, 2, 2))[0, 0]
    p = F.pad(points.permute(2, 0, 1)[None], (2, 2, 2, 2))[0].permute(1, 2, 0)

    def at(dy: int, dx: int, image: Tensor) -> Tensor:
        return image[2 + dy:2 + dy + h, 2 + dx:2 + dx + w]

    def continuous(a: Tensor, b: Tensor) -> Tensor:
        return (a > 0) & (b > 0) & ((a - b).abs() <= max_step * torch.minimum(a, b))

    def side(dy: int, dx: int) -> tuple[Tensor, Tensor]:
        near_ok = continuous(depth, at(dy, dx, d))
        far_ok = near_ok & continuous(at(dy, dx, d), at(2 * dy, 2 * dx, d))
        return one_sided(points, at(dy, dx, p), at(2 * dy, 2 * dx, p), near_ok, far_ok)

    du = tangent(points, side(0, 1), side(0, -1))
    dv = tangent(points, side(1, 0), side(-1, 0))
    return F.normalize(torch.cross(du, dv, dim=-1), dim=-1)


def surface_segments(depth: Tensor, intrinsics: Intrinsics, cfg: SeparationConfig) -> Components:
    """The smooth surfaces of a frame (module docstring): 4-connected components of the pixels with
    depth ``depth`` [H, W] (metres, 0 = none)."""
    points = back_project(depth, intrinsics)
    surfaces = Surfaces(points, surface_normals(depth, points, cfg.depth_step),
                        math.cos(math.radians(cfg.surface_angle)), cfg.surface_offset)
    return connected_components(depth > 0, 4, depth, cfg.depth_step, measure=False, surfaces=surfaces)
