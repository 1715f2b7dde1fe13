"""New Gaussians from pixels: where they sit, how large they are, which pixels count as unobserved,
and which as under-fit (densification)."""

import numpy as np
import pytest
import torch

from d2gslam_warp.config import load_config
from d2gslam_warp.gaussians.static import StaticMap
from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.geometry.rotation import quat_to_matrix
from d2gslam_warp.mapping.expansion import add_pixels, coarse_on_underfit, densify, unobserved_pixels
from d2gslam_warp.observation import Observation
from d2gslam_warp.render import render
from d2gslam_warp.render.types import RenderOutput

K = Intrinsics(fx=40.0, fy=44.0, cx=15.5, cy=11.5, width=32, height=24)


def slanted_frame() -> Observation:
    """A 32x24 frame of a plane slanted in depth, with a distinct colour per pixel."""
    v, u = np.mgrid[0:24, 0:32]
    depth = (1.0 + 0.02 * u + 0.01 * v).astype(np.float32)
    depth[0, :5] = 0.0
    rgb = np.stack([u / 31.0, v / 23.0, np.full_like(u, 0.5, dtype=float)], axis=-1).astype(np.float32)
    return Observation(0, 0.0, torch.from_numpy(rgb), torch.from_numpy(depth), K)


def test_means_back_project_observed_depth():
    """Every kept pixel becomes a Gaussian at its depth along its ray, placed in the world by T_wc,
    with its colour and an isotropic std-dev of the kept-pixel spacing at that depth."""
    obs = slanted_frame()
    T_wc = torch.eye(4)
    T_wc[:3, :3] = quat_to_matrix(torch.tensor([0.9, 0.1, -0.3, 0.2]) / torch.tensor([0.9, 0.1, -0.3, 0.2]).norm())
    T_wc[:3, 3] = torch.tensor([0.5, -1.0, 2.0])
    static = StaticMap("cpu")
    added = add_pixels(static, obs, T_wc, torch.ones(24, 32, dtype=torch.bool), 1, 0.5, torch.Generator())
    assert added == len(static) == 24 * 32 - 5
    # independent reference: invert the pinhole projection pixel by pixel in numpy
    R, t = T_wc[:3, :3].numpy().astype(np.float64), T_wc[:3, 3].numpy().astype(np.float64)
    means = static.means.detach().numpy().astype(np.float64)
    points_c = (means - t) @ R
    u = K.fx * points_c[:, 0] / points_c[:, 2] + K.cx
    v = K.fy * points_c[:, 1] / points_c[:, 2] + K.cy
    ui, vi = np.round(u).astype(int), np.round(v).astype(int)
    np.testing.assert_allclose(u, ui, atol=1e-3)
    np.testing.assert_allclose(v, vi, atol=1e-3)
    depth = obs.depth.numpy()
    np.testing.assert_allclose(points_c[:, 2], depth[vi, ui], rtol=1e-5)
    np.testing.assert_allclose(static.colors.detach().numpy(), obs.rgb.numpy()[vi, ui], atol=1e-6)
    sigma = np.exp(static.log_scales.detach().numpy())
    np.testing.assert_allclose(sigma, np.repeat((depth[vi, ui] / 42.0)[:, None], 3, axis=1), rtol=1e-5)
    np.testing.assert_allclose(torch.sigmoid(static.opacity_logits).detach().numpy(), 0.5, atol=1e-6)


def test_downsample_keeps_a_share_and_only_candidates():
    obs = slanted_frame()
    candidates = torch.zeros(24, 32, dtype=torch.bool)
    candidates[:, 16:] = True
    static = StaticMap("cpu")
    added = add_pixels(static, obs, torch.eye(4), candidates, 4, 0.5, torch.Generator().manual_seed(3))
    # 384 candidates, each kept with probability 1/4: mean 96, std 8.5
    assert 60 < added < 132
    u = K.fx * static.means[:, 0].detach() / static.means[:, 2].detach() + K.cx
    assert bool((u > 15.5).all())
    sigma = torch.exp(static.log_scales[:, 0]).detach()
    np.testing.assert_allclose(sigma.numpy(), (2.0 * static.means[:, 2] / 42.0).detach().numpy(), rtol=1e-5)


def test_limit_takes_a_random_subset():
    obs = slanted_frame()
    static = StaticMap("cpu")
    assert add_pixels(static, obs, torch.eye(4), obs.depth > 0, 1, 0.5, torch.Generator(), limit=10) == 10
    assert add_pixels(static, obs, torch.eye(4), obs.depth > 0, 1, 0.5, torch.Generator(), limit=0) == 0
    assert len(static) == 10
    means = static.means.detach()
    v = K.fy * means[:, 1] / means[:, 2] + K.cy
    assert float(v.max() - v.min()) > 5.0  # spread over the image, not the first rows


def test_unobserved_pixels():
    """Low alpha, or observed surface in front of the rendered one by more than the margin."""
    obs = slanted_frame()
    alpha = torch.ones(24, 32)
    alpha[:, :4] = 0.2
    rendered_depth = obs.depth.clone()
    rendered_depth[10, 20] += 0.2
    rendered_depth[11, 20] += 0.05
    rendered_depth[12, 20] -= 0.2
    rendered = RenderOutput(torch.zeros(24, 32, 3), rendered_depth * alpha, alpha)
    unobserved = unobserved_pixels(rendered, obs, 0.5, 0.1)
    expected = torch.zeros(24, 32, dtype=torch.bool)
    expected[:, :4] = True
    expected[10, 20] = True
    assert torch.equal(unobserved, expected)


def striped_frame() -> Observation:
    """A 48x32 frame of a fronto-parallel plane at 1 m: uniform grey on the left half, stripes 4
    pixels wide (0.15 / 0.85) on the right half; one row has no depth."""
    k = Intrinsics(fx=40.0, fy=40.0, cx=23.5, cy=15.5, width=48, height=32)
    _, u = np.mgrid[0:32, 0:48]
    grey = np.where(u < 24, 0.5, np.where((u // 4) % 2 == 0, 0.15, 0.85))
    depth = np.ones((32, 48), dtype=np.float32)
    depth[7] = 0.0
    rgb = np.repeat(grey[..., None], 3, axis=-1).astype(np.float32)
    return Observation(0, 0.0, torch.from_numpy(rgb), torch.from_numpy(depth), k)


def test_densify_adds_a_gaussian_at_every_underfit_static_pixel():
    """With a downsample of 1 every under-fit pixel (render colour off by more than densify_error,
    checked here in numpy) that is static and has depth gets one Gaussian on the observed surface
    with its colour, and no other pixel does (no splitting here)."""
    obs = striped_frame()
    static = StaticMap("cpu")
    add_pixels(static, obs, torch.eye(4), obs.depth > 0, 9, 0.5, torch.Generator().manual_seed(0))
    seeded = len(static)
    static_pixels = torch.ones(32, 48, dtype=torch.bool)
    static_pixels[20:, 30:] = False
    with torch.no_grad():
        color = render(obs.camera(torch.eye(4)), static.gaussians()).color.numpy()
    error = np.abs(color - obs.rgb.numpy()).mean(axis=-1)
    expected = (error > 0.1) & (obs.depth.numpy() > 0) & static_pixels.numpy()
    assert 100 < expected.sum() < expected.size - 100  # the check below has both kinds of pixel
    cfg = load_config(None, ["mapping.densify_error=0.1", "mapping.densify_downsample=1",
                             "mapping.split_pixels=0"]).mapping
    added = densify(static, obs, torch.eye(4), static_pixels, cfg, torch.Generator().manual_seed(1))
    assert added == len(static) - seeded == expected.sum()
    means = static.means[seeded:].detach().numpy()
    u = np.round(obs.intrinsics.fx * means[:, 0] / means[:, 2] + obs.intrinsics.cx).astype(int)
    v = np.round(obs.intrinsics.fy * means[:, 1] / means[:, 2] + obs.intrinsics.cy).astype(int)
    got = np.zeros_like(expected)
    got[v, u] = True
    assert np.array_equal(got, expected)
    np.testing.assert_allclose(means[:, 2], 1.0, atol=1e-6)
    np.testing.assert_allclose(static.colors[seeded:].detach().numpy(), obs.rgb.numpy()[v, u], atol=1e-6)


@pytest.mark.parametrize("split_pixels", [0.0, 4.0])
def test_densify_respects_the_size_cap(split_pixels):
    """Splitting (each split adds one Gaussian) and new Gaussians together stay within the cap."""
    obs = striped_frame()
    static = StaticMap("cpu")
    add_pixels(static, obs, torch.eye(4), obs.depth > 0, 9, 0.5, torch.Generator().manual_seed(0))
    cap = len(static) + 25
    cfg = load_config(None, ["mapping.densify_downsample=1", f"mapping.max_gaussians={cap}",
                             f"mapping.split_pixels={split_pixels}"]).mapping
    assert densify(static, obs, torch.eye(4), None, cfg, torch.Generator()) == 25
    assert len(static) == cap
    assert densify(static, obs, torch.eye(4), None, cfg, torch.Generator()) == 0


def test_coarse_gaussians_are_the_wide_seen_ones_on_underfit_pixels():
    """A fronto-parallel surface rendered at 2 m (fx 40: 0.05 m spans 1 pixel) with an under-fit
    block; with 2 pixels the threshold, only the Gaussian that is wide (0.2 m std-dev, 4 pixels),
    in the block and on the surface is coarse: not the same one off the block, a narrow one in
    it, a wide one 0.5 m behind the surface, one outside the image or one behind the camera."""
    k = Intrinsics(fx=40.0, fy=40.0, cx=23.5, cy=15.5, width=48, height=32)
    obs = Observation(0, 0.0, torch.zeros(32, 48, 3), torch.full((32, 48), 2.0), k)
    rendered = RenderOutput(torch.zeros(32, 48, 3), torch.full((32, 48), 2.0), torch.ones(32, 48))
    underfit = torch.zeros(32, 48, dtype=torch.bool)
    underfit[4:20, 4:20] = True

    def at(u: float, v: float, z: float) -> list[float]:
        return [(u - k.cx) * z / k.fx, (v - k.cy) * z / k.fy, z]

    means = torch.tensor([at(12, 12, 2.0), at(35, 12, 2.0), at(12, 12, 2.0), at(12, 12, 2.5), at(60, 12, 2.0),
                          [0.0, 0.0, -2.0]])
    sigmas = torch.tensor([0.2, 0.2, 0.02, 0.2, 0.2, 0.2])
    static = StaticMap("cpu")
    static.add(means, sigmas, torch.full((6, 3), 0.5), 0.5)
    coarse = coarse_on_underfit(static, rendered, obs, torch.eye(4), underfit, 2.0, 0.1)
    assert coarse.tolist() == [True, False, False, False, False, False]
