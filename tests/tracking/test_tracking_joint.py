"""The second tracking stage: the pose refined against the static and dynamic maps together."""

import math

import numpy as np
import pytest
import torch
from dynamic_scene import T_CW, K, observe, patch, wall

from d2gslam_warp.config import TrackingConfig
from d2gslam_warp.gaussians.dynamic import DynamicMap
from d2gslam_warp.gaussians.static import StaticMap
from d2gslam_warp.geometry.se3 import se3_exp, se3_inverse
from d2gslam_warp.tracking.joint import refine_with_dynamic
from d2gslam_warp.tracking.track import track

TIME = 0.5


def moving_object(centre: torch.Tensor) -> tuple[StaticMap, DynamicMap]:
    """A large textured square (0.9 m, 1.3 m ahead: about two thirds of the image), slanted in
    depth (a fronto-parallel plane leaves the pose poorly determined), as static Gaussians and as
    the 4D Gaussians that render it unchanged at ``TIME``."""
    obj = patch(centre, size=0.9, n=19)
    with torch.no_grad():
        obj.means[:, 2] += 0.6 * (obj.means[:, 0] - centre[0]) + 0.24 * (obj.means[:, 1] - centre[1])
    dynamic = DynamicMap("cpu")
    dynamic.add_from_static({k: v.detach() for k, v in obj.parameters().items()}, TIME, 0.3)
    return obj, dynamic


def perturbed(seed: int) -> torch.Tensor:
    """T_CW moved by 1.5 cm and 1.5 degrees along random directions."""
    rng = np.random.default_rng(seed)
    rho, phi = rng.normal(size=3), rng.normal(size=3)
    xi = np.concatenate([0.015 * rho / np.linalg.norm(rho), math.radians(1.5) * phi / np.linalg.norm(phi)])
    return se3_exp(torch.tensor(xi, dtype=torch.float32)) @ T_CW


def reprojection_px(T_cw: torch.Tensor, depth: torch.Tensor) -> float:
    """Mean image distance, pixels, between where T_CW and ``T_cw`` project the frame's surface points."""
    v, u = torch.nonzero(depth > 0, as_tuple=True)
    z = depth[v, u]
    p_c = torch.stack([(u - K.cx) / K.fx * z, (v - K.cy) / K.fy * z, z, torch.ones_like(z)], dim=1)
    q = p_c @ (T_cw @ se3_inverse(T_CW)).T
    du = K.fx * q[:, 0] / q[:, 2] + K.cx - u
    dv = K.fy * q[:, 1] / q[:, 2] + K.cy - v
    return float(torch.sqrt(du ** 2 + dv ** 2).mean())


@pytest.mark.parametrize("method", ["adam", "gauss_newton"])
def test_moving_content_corrects_a_pose_the_static_scene_cannot(method):
    """Only a strip of the wall is static scene: the first stage leaves the error as large as it
    was or larger, the second stage (either method), with a dynamic map that predicts the object,
    removes most of it."""
    strip = wall()
    strip.keep(strip.means.detach()[:, 0] < -0.9)
    obj, dynamic = moving_object(torch.tensor([0.15, 0.0, 1.3]))
    obs, moving = observe(3, TIME, strip, obj)
    assert moving.float().mean() > 0.5
    cfg = TrackingConfig(method=method)
    for seed in range(3):
        T_init = perturbed(seed)
        first = track(strip, obs, T_init, cfg, ~moving)
        second = refine_with_dynamic(strip.gaussians(), dynamic.gaussians(), obs, first.T_cw, TIME, cfg)
        before, after_first = reprojection_px(T_init, obs.depth), reprojection_px(first.T_cw, obs.depth)
        after = reprojection_px(second.T_cw, obs.depth)
        assert after_first > 0.5 * before and after < 0.15 * before, (before, after_first, after)


def test_the_true_pose_stays():
    """At the true pose no step lowers the (zero) loss: the pose comes back unchanged."""
    background = wall()
    obj, dynamic = moving_object(torch.tensor([0.15, 0.0, 1.3]))
    obs, _ = observe(3, TIME, background, obj)
    second = refine_with_dynamic(background.gaussians(), dynamic.gaussians(), obs, T_CW, TIME, TrackingConfig())
    assert torch.equal(second.T_cw, T_CW)
