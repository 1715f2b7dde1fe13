"""One frame's motion mask: detector, coarse regions, prompts, refiner, union (paper Sec. 3.B)."""

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

from d2gslam_warp.config import SeparationConfig
from d2gslam_warp.observation import Observation
from d2gslam_warp.render.types import RenderOutput
from d2gslam_warp.resolution import area_at_resolution, length_at_resolution
from d2gslam_warp.separation.components import connected_components
from d2gslam_warp.separation.detector import detect_dynamic
from d2gslam_warp.separation.prompts import point_prompts
from d2gslam_warp.separation.refine import dilate, grow_prompts, in_front_of_map
from d2gslam_warp.separation.residuals import geometric_residual, prediction_residual


@dataclass
class MotionMask:
    """The separation result of one frame.

    Attributes:
        dynamic: [H, W] bool pixels of moving content (all False when nothing was detected).
        detected: whether the detector found moving content.
        prompts: number of point prompts given to the refiner.
    """

    dynamic: Tensor
    detected: bool
    prompts: int


def no_motion(obs: Observation) -> MotionMask:
    """The mask of a frame without moving content."""
    return MotionMask(torch.zeros_like(obs.depth, dtype=torch.bool), False, 0)


def motion_mask(obs: Observation, previous: Observation, T_pc: Tensor, render_static: Callable[[], RenderOutput],
                cfg: SeparationConfig) -> MotionMask:
    """The motion mask of ``obs``.

    Args:
        obs: the current frame.
        previous: the frame before it.
        T_pc: [4, 4] predicted relative pose, current camera -> previous camera.
        render_static: renders the static map at the current frame's predicted pose; called only
            when the detector finds moving content, so frames without any cost no render.
        cfg: thresholds.
    """
    k = obs.intrinsics
    r_g = geometric_residual(obs.depth, previous.depth, T_pc, k)
    detection = detect_dynamic(r_g, cfg.geometric_threshold, area_at_resolution(cfg.min_area, k.width, k.height))
    if not detection.has_dynamic:
        return no_motion(obs)
    static_render = render_static()
    depth_render = static_render.depth.detach()
    alpha = static_render.alpha.detach()
    r_p = prediction_residual(obs.depth, depth_render, alpha, cfg.min_alpha)
    coarse = r_p.valid & (r_p.value > cfg.coarse_threshold)
    points = point_prompts(connected_components(coarse, 8), detection.mask())
    candidates = in_front_of_map(obs.depth, depth_render, alpha, cfg.min_alpha, cfg.front_margin)
    refined = grow_prompts(points, candidates, obs.depth, cfg.depth_step)
    radius = length_at_resolution(cfg.dilation, k.width, k.height)
    return MotionMask(dilate(coarse | refined, radius), True, int(points.shape[0]))
