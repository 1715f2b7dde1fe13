"""A tiny rendered scene with exact truth for the dynamic-map tests: a wall of static Gaussians
3 m ahead of an identity camera and a textured patch that can be placed anywhere in front of it."""

import torch

from d2gslam_warp.gaussians.static import StaticMap
from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.observation import Observation
from d2gslam_warp.render import StaticGaussians, render

K = Intrinsics(60.0, 60.0, 31.5, 23.5, 64, 48)
T_CW = torch.eye(4)


def wall() -> StaticMap:
    """A grid of opaque static Gaussians 3 m ahead covering the whole view."""
    g = torch.Generator().manual_seed(0)
    ys, xs = torch.meshgrid(torch.linspace(-1.2, 1.2, 40), torch.linspace(-1.6, 1.6, 50), indexing="ij")
    static = StaticMap("cpu")
    static.add(torch.stack([xs.flatten(), ys.flatten(), torch.full((2000,), 3.0)], 1), torch.full((2000,), 0.05),
               torch.rand(2000, 3, generator=g) * 0.5 + 0.25, 0.95)
    return static


def patch(centre: torch.Tensor, size: float = 0.24, n: int = 9) -> StaticMap:
    """A textured square (side ``size`` metres, ``n`` x ``n`` small opaque Gaussians) facing the
    camera, centred at ``centre``."""
    half = size / 2
    oy, ox = torch.meshgrid(torch.linspace(-half, half, n), torch.linspace(-half, half, n), indexing="ij")
    points = torch.stack([ox.flatten(), oy.flatten(), torch.zeros(n * n)], 1) + centre
    colors = torch.stack([0.5 + 0.5 * torch.sin(ox.flatten() * 30), 0.5 + 0.5 * torch.cos(oy.flatten() * 30),
                          torch.full((n * n,), 0.2)], 1)
    obj = StaticMap("cpu")
    obj.add(points, torch.full((n * n,), 0.67 * size / (n - 1)), colors, 0.95)
    return obj


def observe(index: int, time: float, background: StaticMap, obj: StaticMap,
            T_cw: torch.Tensor = T_CW) -> tuple[Observation, torch.Tensor]:
    """The rendered frame of background and object (colour, expected depth) and the object's
    pixels (alpha > 0.5 when rendered alone): exact ground truth."""
    both = StaticGaussians(*(torch.cat([a.detach(), b.detach()])
                             for a, b in zip(background.parameters().values(), obj.parameters().values())))
    camera = Observation(index, time, None, None, K).camera(T_cw)
    with torch.no_grad():
        out = render(camera, both)
        mask = render(camera, obj.gaussians()).alpha > 0.5
    return Observation(index, time, out.color.clamp(0, 1), out.expected_depth(), K), mask
