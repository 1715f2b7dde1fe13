"""A frame cut into smooth surfaces: the units the mask refiner asks for motion evidence.

Two neighbouring pixels lie on one surface when their depths are continuous (a relative step of at
most ``separation.depth_step``), their normals are within ``separation.surface_angle`` and each
point lies within ``separation.surface_offset`` of its depth from the other's tangent plane. A box
standing on the floor meets it at a crease (normals 90 degrees apart) and a board leaning on a wall
sits in front of it (parallel planes a board's thickness apart), so each is a surface of its own
although depth runs on continuously into its support; a curved object (a ball, a person) stays
whole, since neighbouring normals on it differ by little. Normals come from central differences of
the back-projected points, one-sided on an object's outline; a pixel without a depth-continuous
neighbour along an image axis has none and joins no surface (a one-pixel surface of its own).
"""

import math

import torch
import torch.nn.functional as F
from torch import Tensor

from d2gslam_warp.config import SeparationConfig
from d2gslam_warp.geometry.camera import Intrinsics, backproject
from d2gslam_warp.separation.components import Components, Surfaces, connected_components


def back_project(depth: Tensor, intrinsics: Intrinsics) -> Tensor:
    """[H, W, 3] camera-frame points of every pixel of ``depth`` [H, W] (metres; zero where it is 0)."""
    return backproject(depth, torch.as_tensor(intrinsics.K, dtype=depth.dtype, device=depth.device))


def tangent(points: Tensor, forward: Tensor, backward: Tensor, step_forward, step_backward) -> Tensor:
    """[H, W, 3] difference of ``points`` along one image axis: central where both neighbours
    are continuous with the pixel, one-sided towards the one that is, zero where neither is."""
    central = step_forward - step_backward
    return torch.where((forward & backward)[..., None], central,
                       torch.where(forward[..., None], step_forward - points,
                                   torch.where(backward[..., None], points - step_backward,
                                               torch.zeros_like(points))))


def surface_normals(depth: Tensor, points: Tensor, max_step: float) -> Tensor:
    """[H, W, 3] float32 unit normals from differences of ``points`` [H, W, 3] towards the
    neighbours whose depth is continuous with the pixel's (within ``max_step`` of the nearer
    depth; ``depth`` [H, W], metres, 0 = none): central where both of an axis are, one-sided
    where one is (an object's outline), zero where an axis has neither or at a pixel without
    depth."""
    padded = F.pad(depth[None, None], (1, 1, 1, 1))[0, 0]
    centre = padded[1:-1, 1:-1]

    def continuous(d: Tensor) -> Tensor:
        return (centre > 0) & (d > 0) & ((d - centre).abs() <= max_step * torch.minimum(d, centre))

    p = F.pad(points.permute(2, 0, 1)[None], (1, 1, 1, 1))[0].permute(1, 2, 0)
    du = tangent(points, continuous(padded[1:-1, 2:]), continuous(padded[1:-1, :-2]), p[1:-1, 2:], p[1:-1, :-2])
    dv = tangent(points, continuous(padded[2:, 1:-1]), continuous(padded[:-2, 1:-1]), p[2:, 1:-1], p[:-2, 1:-1])
    return F.normalize(torch.cross(du, dv, dim=-1), dim=-1)


def surface_segments(depth: Tensor, intrinsics: Intrinsics, cfg: SeparationConfig) -> Components:
    """The smooth surfaces of a frame (module docstring): 4-connected components of the pixels with
    depth ``depth`` [H, W] (metres, 0 = none)."""
    points = back_project(depth, intrinsics)
    surfaces = Surfaces(points, surface_normals(depth, points, cfg.depth_step),
                        math.cos(math.radians(cfg.surface_angle)), cfg.surface_offset)
    return connected_components(depth > 0, 4, depth, cfg.depth_step, measure=False, surfaces=surfaces)
