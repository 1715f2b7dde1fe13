"""Render-based tracking: refine a frame's pose so the rendered static map matches the frame.

The pose is ``T_cw = exp(xi) T_cw_init`` with a twist ``xi`` (rho, phi) in the camera frame,
optimised by Adam on ``lambda_c |C - C_obs| + lambda_d |D - D_obs|`` averaged over the pixels
with valid depth and a rendered alpha above ``min_alpha`` (paper Sec. 3.D, first equation, with
pixels of moving content left out by the motion mask). ``D`` is the rendered depth divided by alpha, the
expected depth of the visible surface.
"""

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

from d2gslam_warp.config import TrackingConfig
from d2gslam_warp.gaussians.static import StaticMap
from d2gslam_warp.geometry.se3 import se3_exp
from d2gslam_warp.losses import photometric_geometric_loss
from d2gslam_warp.observation import Observation
from d2gslam_warp.render import RenderOutput, render


@dataclass
class TrackingResult:
    """Outcome of tracking one frame.

    Attributes:
        T_cw: [4, 4] float32 refined world-to-camera pose (detached).
        iterations: optimisation steps taken.
        loss: final loss value.
        pixels: number of pixels in the loss at the last step.
    """

    T_cw: Tensor
    iterations: int
    loss: float
    pixels: int


def track(static: StaticMap, obs: Observation, T_cw_init: Tensor, cfg: TrackingConfig,
          static_pixels: Tensor | None = None) -> TrackingResult:
    """Refine ``T_cw_init`` [4, 4] (world-to-camera) against the static map; see the module docstring.
    ``static_pixels`` [H, W] bool, when given, are the only pixels the loss may use (motion masks)."""
    gaussians = static.gaussians()
    return refine_pose(obs, T_cw_init, lambda T_cw: render(obs.camera(T_cw), gaussians), cfg, cfg.iterations,
                       static_pixels)


def refine_pose(obs: Observation, T_cw_init: Tensor, render_at: Callable[[Tensor], RenderOutput],
                cfg: TrackingConfig, iterations: int, pixels: Tensor | None = None) -> TrackingResult:
    """Minimise the photometric-geometric loss of ``render_at(T_cw)`` over the pose, from ``T_cw_init``.

    Adam steps on the twist, with the learning rates decaying linearly to a tenth over the
    ``iterations`` so the pose settles instead of jittering at the Adam step size; the pose of the
    lowest loss seen is returned (``T_cw_init`` when no step lowered it). Stops early once the loss
    has not improved by a relative ``converged_step`` for ``patience`` steps, or at a step without
    usable pixels or with a non-finite loss. ``pixels`` [H, W] bool limits the loss (None: all).
    """
    device = T_cw_init.device
    xi = torch.zeros(6, dtype=torch.float32, device=device, requires_grad=True)
    optimiser = torch.optim.Adam([xi], lr=1.0)
    schedule = torch.optim.lr_scheduler.LinearLR(optimiser, 1.0, 0.1, total_iters=max(1, iterations))
    lr = torch.tensor([cfg.lr_translation] * 3 + [cfg.lr_rotation] * 3, device=device)
    T0 = T_cw_init.detach()
    best_loss, best_xi, best_pixels, since_best, steps = float("inf"), xi.detach().clone(), 0, 0, 0
    for _ in range(iterations):
        steps += 1
        out = render_at(se3_exp(xi * lr) @ T0)
        loss, used = photometric_geometric_loss(obs, out, cfg.min_alpha, cfg.lambda_color, cfg.lambda_depth, pixels)
        value = float(loss.detach())
        if used == 0 or not math.isfinite(value):
            break
        if value < best_loss * (1.0 - cfg.converged_step):
            best_loss, best_xi, best_pixels, since_best = value, xi.detach().clone(), used, 0
        else:
            since_best += 1
            if since_best >= cfg.patience:
                break
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        schedule.step()
    with torch.no_grad():
        T_cw = se3_exp(best_xi * lr) @ T0
    return TrackingResult(T_cw.detach(), steps, best_loss, best_pixels)
