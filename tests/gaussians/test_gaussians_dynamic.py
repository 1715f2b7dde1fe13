"""The dynamic map's 4D Gaussians: uncoupled slices, static-to-dynamic conversion, velocities."""

import math

import numpy as np
import pytest
import torch
from conftest import DEVICES
from scipy.spatial.transform import Rotation

from d2gslam_warp.gaussians.dynamic import DynamicMap
from d2gslam_warp.gaussians.static import StaticMap
from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.render import Camera, render, slice_dynamic


def random_static(device, n: int, seed: int) -> StaticMap:
    """n anisotropic, rotated static Gaussians 1.5-3 m in front of an identity camera."""
    g = torch.Generator().manual_seed(seed)
    static = StaticMap(device)
    means = torch.stack([torch.rand(n, generator=g) * 1.6 - 0.8, torch.rand(n, generator=g) * 1.2 - 0.6,
                         1.5 + 1.5 * torch.rand(n, generator=g)], dim=1)
    static.add(means, torch.full((n,), 0.05), torch.rand(n, 3, generator=g), 0.6)
    with torch.no_grad():
        static.log_scales.copy_(torch.rand(n, 3, generator=g) * 1.2 - 3.4)
        static.quats.copy_(torch.randn(n, 4, generator=g))
        static.opacity_logits.copy_(torch.randn(n, generator=g))
    return static


def camera(device) -> Camera:
    return Camera(torch.eye(4, device=device), Intrinsics(60.0, 60.0, 31.5, 23.5, 64, 48))


@pytest.mark.parametrize("device", DEVICES)
def test_uncoupled_gaussian_slices_to_the_3d_gaussian_times_its_temporal_weight(device):
    """Rotors (q, conj q): the slice keeps the 3D mean and R S^2 R^T (scipy's rotation), and the
    opacity is the peak opacity times exp(-(t - mu_t)^2 / (2 sigma_t^2)) at any time."""
    static = random_static(device, 20, seed=0)
    dynamic = DynamicMap(device)
    mu_t, sigma_t = 0.8, 0.25
    dynamic.add_from_static(static.take(torch.ones(20, dtype=torch.bool, device=device)), mu_t, sigma_t)
    q = dynamic.rotors_left.detach().cpu().double().numpy()
    R = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()
    S2 = np.exp(2.0 * dynamic.log_scales.detach().cpu().double().numpy()[:, :3])
    cov_ref = np.einsum("mij,mj,mkj->mik", R, S2, R)
    peak = torch.sigmoid(dynamic.opacity_logits.detach()).cpu().double().numpy()
    for t in (mu_t, mu_t + 0.1, mu_t - 0.4):
        means, covs, opacities = slice_dynamic(dynamic.gaussians(), t)
        np.testing.assert_allclose(means.detach().cpu().numpy(), dynamic.positions.detach().cpu().numpy(), atol=1e-6)
        np.testing.assert_allclose(covs.detach().cpu().numpy(), cov_ref, rtol=1e-4, atol=1e-9)
        weight = math.exp(-0.5 * (t - mu_t) ** 2 / sigma_t ** 2)
        np.testing.assert_allclose(opacities.detach().cpu().numpy(), peak * weight, rtol=1e-5)


@pytest.mark.parametrize("device", DEVICES)
def test_conversion_to_dynamic_leaves_the_render_at_that_time_unchanged(device):
    static = random_static(device, 150, seed=1)
    cam = camera(device)
    before = render(cam, static.gaussians())
    assert float(before.alpha.detach().mean()) > 0.3
    moving = torch.arange(150, device=device) % 3 == 0
    dynamic = DynamicMap(device)
    dynamic.add_from_static(static.take(moving), time=1.3, time_sigma=0.1)
    assert len(static) == 100 and len(dynamic) == 50
    after = render(cam, static.gaussians(), dynamic.gaussians(), time=1.3)
    for a, b in ((before.color, after.color), (before.depth, after.depth), (before.alpha, after.alpha)):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)
    later = render(cam, static.gaussians(), dynamic.gaussians(), time=1.6)  # 3 sigma later: faded
    assert float((later.alpha - before.alpha).detach().abs().max()) > 0.05


@pytest.mark.parametrize("device", DEVICES)
def test_new_gaussians_are_still_and_isotropic(device):
    dynamic = DynamicMap(device)
    means = torch.tensor([[0.0, 0.1, 2.0], [0.3, -0.2, 1.5]], device=device)
    dynamic.add(means, 0.5, torch.tensor([0.01, 0.02], device=device), 0.2, torch.rand(2, 3, device=device), 0.7)
    assert dynamic.means.shape == (2, 4) and torch.all(dynamic.times == 0.5)
    assert dynamic.positions.is_leaf and dynamic.times.is_leaf and dynamic.means.requires_grad
    torch.testing.assert_close(torch.exp(dynamic.log_scales[:, 3]), torch.full((2,), 0.2, device=device))
    torch.testing.assert_close(torch.sigmoid(dynamic.opacity_logits), torch.full((2,), 0.7, device=device))
    torch.testing.assert_close(dynamic.velocities(), torch.zeros(2, 3, device=device), atol=1e-6, rtol=0)
    m, _, _ = slice_dynamic(dynamic.gaussians(), 2.0)
    torch.testing.assert_close(m, means)


def xt_plane_rotor(angle: float) -> tuple[list[float], list[float]]:
    """Rotor pair (l, r) that turns the x axis towards t by ``angle`` (radians): with v = t + x i,
    l = r = cos(a/2) + sin(a/2) i gives l v r = v rotated by ``angle`` in the (t, x) plane."""
    c, s = math.cos(angle / 2), math.sin(angle / 2)
    return [c, s, 0.0, 0.0], [c, s, 0.0, 0.0]


@pytest.mark.parametrize("device", DEVICES)
def test_velocity_of_a_gaussian_tilted_in_x_t(device):
    """A Gaussian long along one axis tilted from t towards x moves along x with velocity
    b / c, computed here from the 2x2 (x, t) covariance of the rotated axes."""
    dynamic = DynamicMap(device)
    dynamic.add(torch.tensor([[0.0, 0.0, 2.0]], device=device), 0.0, torch.tensor([0.02], device=device), 0.5,
                torch.rand(1, 3, device=device), 0.5)
    angle = 0.3
    left, right = xt_plane_rotor(angle)
    with torch.no_grad():
        dynamic.rotors_left.copy_(torch.tensor([left], device=device))
        dynamic.rotors_right.copy_(torch.tensor([right], device=device))
    # the rotation sends t -> cos(a) t + sin(a) x (up to sign) and x -> cos(a) x -/+ sin(a) t
    e_t = np.array([math.sin(angle), math.cos(angle)])  # (x, t) image of the t axis
    e_x = np.array([math.cos(angle), -math.sin(angle)])
    sx, st = 0.02, 0.5
    cov = sx ** 2 * np.outer(e_x, e_x) + st ** 2 * np.outer(e_t, e_t)
    expected = cov[0, 1] / cov[1, 1]
    v = dynamic.velocities().detach().cpu().numpy()[0]
    assert abs(abs(v[0]) - abs(expected)) < 1e-4 * abs(expected) and abs(expected) > 0.2
    assert abs(v[1]) < 1e-6 and abs(v[2]) < 1e-6


@pytest.mark.parametrize("device", DEVICES)
def test_velocity_gradient_matches_finite_differences(device):
    dynamic = DynamicMap(device)
    g = torch.Generator().manual_seed(3)
    dynamic.add(torch.rand(5, 3, generator=g).to(device), 0.3, torch.full((5,), 0.05, device=device), 0.3,
                torch.rand(5, 3, device=device), 0.5)
    with torch.no_grad():
        dynamic.rotors_left.copy_(torch.randn(5, 4, generator=g).to(device))
        dynamic.rotors_right.copy_(torch.randn(5, 4, generator=g).to(device))
    w = torch.randn(5, 3, generator=g).to(device)
    (dynamic.velocities() * w).sum().backward()
    grad = dynamic.rotors_left.grad.clone()
    eps = 1e-3
    for i, j in ((0, 0), (2, 1), (4, 3)):
        with torch.no_grad():
            dynamic.rotors_left[i, j] += eps
            up = float((dynamic.velocities() * w).sum())
            dynamic.rotors_left[i, j] -= 2 * eps
            down = float((dynamic.velocities() * w).sum())
            dynamic.rotors_left[i, j] += eps
        assert abs((up - down) / (2 * eps) - float(grad[i, j])) < 2e-2 * max(1.0, abs(float(grad[i, j])))


@pytest.mark.parametrize("device", DEVICES)
def test_prune_keeps_opaque_gaussians(device):
    dynamic = DynamicMap(device)
    dynamic.add(torch.rand(4, 3, device=device), 0.0, torch.full((4,), 0.01, device=device), 0.1,
                torch.rand(4, 3, device=device), 0.5)
    with torch.no_grad():
        dynamic.opacity_logits.copy_(torch.tensor([-6.0, 0.0, -6.0, 2.0], device=device))
    assert dynamic.prune(0.005) == 2 and len(dynamic) == 2
    torch.testing.assert_close(dynamic.opacity_logits.detach(), torch.tensor([0.0, 2.0], device=device))
