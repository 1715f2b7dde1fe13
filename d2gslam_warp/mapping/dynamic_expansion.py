"""Composite map expansion (paper Sec. 3.C): the moving content of a frame enters the dynamic map.

Every masked pixel with a valid depth is back-projected to a world point. A k-nearest-neighbour
query of these points in the static map (``geometry.neighbours``, radius ``dynamic.knn_radius``)
finds the static Gaussians that lie on the moving object: an object that frame 0 or an earlier
keyframe mapped as static and that has started to move. Those become 4D Gaussians centred at the
frame's time (:meth:`DynamicMap.add_from_static`: the render at that time is unchanged). Masked
pixels that the map, with the dynamic Gaussians sliced at the frame's time, then still does not
explain (rendered alpha below ``mapping.unobserved_alpha``, or the observed surface nearer than the
rendered one by ``mapping.new_surface_margin``) are new content: a random one in
``dynamic.new_downsample`` of them gets a still, isotropic 4D Gaussian as wide as the kept pixels'
spacing (with 1, every pixel, one pixel wide, as in the paper), within ``dynamic.max_gaussians``,
drawn from the given birth time on (``DynamicMappingStage.birth``: the oldest frame of the replay
buffer they are first optimised over, under ``dynamic.birth_bound``).
"""

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from d2gslam_warp.config import DynamicConfig, MappingConfig
from d2gslam_warp.gaussians.dynamic import DynamicMap
from d2gslam_warp.gaussians.static import StaticMap
from d2gslam_warp.geometry.neighbours import radius_neighbours
from d2gslam_warp.geometry.se3 import se3_inverse
from d2gslam_warp.mapping.expansion import backproject, unobserved_pixels
from d2gslam_warp.observation import Observation
from d2gslam_warp.render import render


@dataclass
class DynamicExpansion:
    """What one frame did to the maps: static Gaussians converted, dynamic Gaussians added."""

    converted: int
    added: int


def static_on_moving_points(static: StaticMap, points: Tensor, cfg: DynamicConfig) -> Tensor:
    """[N] bool: static Gaussians among the ``knn_k`` nearest within ``knn_radius`` of any of the
    moving ``points`` [P, 3] (world metres)."""
    hit = torch.zeros(len(static), dtype=torch.bool, device=static.device)
    if len(static) and points.shape[0]:
        nb = radius_neighbours(points, static.means.detach(), cfg.knn_radius, cfg.knn_k)
        hit[nb.index[nb.index >= 0]] = True
    return hit


def expand_dynamic(static: StaticMap, dynamic: DynamicMap, obs: Observation, T_cw: Tensor, moving: Tensor,
                   time: float, cfg: DynamicConfig, mapping: MappingConfig,
                   generator: torch.Generator, birth: float = -math.inf) -> DynamicExpansion:
    """Convert the static Gaussians on the frame's moving content and add 4D Gaussians where the
    map does not yet explain it.

    Args:
        static, dynamic: the maps (changed in place).
        obs: the frame.
        T_cw: [4, 4] world-to-camera pose of the frame.
        moving: [H, W] bool motion mask of the frame.
        time: the frame's time, seconds since the first frame.
        cfg, mapping: the dynamic and the static mapping settings.
        generator: random source (CPU) of the subset kept when the cap is reached.
        birth: the earliest time the added Gaussians are drawn, seconds (-inf: at every time).
    """
    T_wc = se3_inverse(T_cw)
    v, u = torch.nonzero(moving & (obs.depth > 0), as_tuple=True)
    points, footprints = backproject(obs, T_wc, v, u)
    on_object = static_on_moving_points(static, points, cfg)
    converted = int(on_object.sum())
    if converted:
        dynamic.add_from_static(static.take(on_object), time, cfg.time_sigma)
    with torch.no_grad():
        rendered = render(obs.camera(T_cw), static.gaussians(), dynamic.gaussians(), time)
    new = unobserved_pixels(rendered, obs, mapping.unobserved_alpha, mapping.new_surface_margin)[v, u]
    v, u, points, footprints = v[new], u[new], points[new], footprints[new]
    if cfg.new_downsample > 1:
        kept = (torch.rand(len(v), generator=generator) < 1.0 / cfg.new_downsample).to(v.device)
        v, u, points, footprints = v[kept], u[kept], points[kept], cfg.new_downsample ** 0.5 * footprints[kept]
    room = max(0, cfg.max_gaussians - len(dynamic))
    if len(v) > room:
        keep = torch.randperm(len(v), generator=generator)[:room].to(v.device)
        v, u, points, footprints = v[keep], u[keep], points[keep], footprints[keep]
    if len(v):
        dynamic.add(points, time, footprints, cfg.time_sigma, obs.rgb[v, u], cfg.initial_opacity, birth)
    return DynamicExpansion(converted=converted, added=len(v))
