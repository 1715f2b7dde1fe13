"""Render-based tracking recovers known pose perturbations of a synthetic frame against a fixed map."""

import math

import numpy as np
import pytest
import torch
from conftest import DEVICES

from d2gslam_warp.config import load_config
from d2gslam_warp.data.tum import open_tum_sequence
from d2gslam_warp.gaussians.static import StaticMap
from d2gslam_warp.geometry.se3 import se3_exp, se3_inverse
from d2gslam_warp.mapping.expansion import add_pixels
from d2gslam_warp.mapping.keyframes import Keyframe
from d2gslam_warp.mapping.optimise import optimise_map
from d2gslam_warp.observation import Observation
from d2gslam_warp.tracking.track import track


@pytest.fixture(scope="module", params=DEVICES)
def fitted(request, static_synthetic):
    """Frame 0 of the static synthetic sequence, its true T_cw (identity) and a map fitted to it."""
    device = request.param
    sequence = open_tum_sequence(static_synthetic)
    obs = Observation.from_frame(sequence[0], sequence.intrinsics, device)
    config = load_config(None, ["mapping.iterations=40"])
    static = StaticMap(device)
    generator = torch.Generator().manual_seed(0)
    T_cw = torch.eye(4, device=device)
    add_pixels(static, obs, T_cw, obs.depth > 0, 1, config.mapping.initial_opacity, generator)
    optimise_map(static, [Keyframe(obs.index, obs, T_cw)], config.mapping, generator)
    return static, obs, T_cw, config


def point_displacement(obs: Observation, T_cw_a: torch.Tensor, T_cw_b: torch.Tensor) -> float:
    """Mean distance, metres, between the frame's back-projected points placed by two poses."""
    k = obs.intrinsics
    v, u = torch.nonzero(obs.depth > 0, as_tuple=True)
    z = obs.depth[v, u]
    p_c = torch.stack([(u - k.cx) / k.fx * z, (v - k.cy) / k.fy * z, z, torch.ones_like(z)], dim=1)
    a = p_c @ se3_inverse(T_cw_a).T
    b = p_c @ se3_inverse(T_cw_b).T
    return float(torch.linalg.norm((a - b)[:, :3], dim=1).mean())


def rotation_angle_deg(T_cw_a: torch.Tensor, T_cw_b: torch.Tensor) -> float:
    R = (T_cw_a @ se3_inverse(T_cw_b))[:3, :3]
    return math.degrees(math.acos(float(((torch.trace(R) - 1) / 2).clamp(-1, 1))))


@pytest.mark.parametrize("direction", range(3))
def test_recovers_perturbation(fitted, direction):
    """1 cm and 1 degree along a random direction: the pose error, measured by how far it moves
    the frame's own surface points (scene depth about 2 m), falls to under a tenth."""
    static, obs, T_true, config = fitted
    rng = np.random.default_rng(direction)
    rho, phi = rng.normal(size=3), rng.normal(size=3)
    xi = np.concatenate([0.01 * rho / np.linalg.norm(rho), math.radians(1.0) * phi / np.linalg.norm(phi)])
    T_init = se3_exp(torch.tensor(xi, dtype=torch.float32, device=T_true.device)) @ T_true
    result = track(static, obs, T_init, config.tracking)
    before = point_displacement(obs, T_init, T_true)
    after = point_displacement(obs, result.T_cw, T_true)
    assert result.pixels > 0.5 * int((obs.depth > 0).sum())
    assert after < 0.1 * before, (before, after)
    assert rotation_angle_deg(result.T_cw, T_true) < 0.2


@pytest.mark.parametrize("device", DEVICES)
def test_empty_map_reports_no_pixels(static_synthetic, device):
    """Nothing to compare with: no pixels, the initial pose comes back unchanged."""
    sequence = open_tum_sequence(static_synthetic)
    obs = Observation.from_frame(sequence[0], sequence.intrinsics, device)
    T_init = torch.eye(4, device=device)
    result = track(StaticMap(device), obs, T_init, load_config().tracking)
    assert result.pixels == 0
    assert torch.equal(result.T_cw, T_init)
