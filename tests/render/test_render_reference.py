"""The dense torch reference renderer against independent facts: scipy rotations, OpenCV projection,
numpy conditional Gaussians, finite differences and hand-computed compositing."""

import cv2
import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation
from scipy.stats import norm

from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.render._torch_impl import (
    project_gaussians,
    render_reference,
    rotor_matrices,
    slice_dynamic,
    static_covariances,
)
from d2gslam_warp.render.types import Camera, DynamicGaussians, StaticGaussians

F64 = torch.float64


def hamilton(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product in scalar-vector form ``(a_w b_w - a.b, a_w b + b_w a + a x b)``.

    Args:
        a: [..., 4] quaternions (w, x, y, z).
        b: [..., 4] quaternions (w, x, y, z), broadcastable with ``a``.

    Returns:
        [..., 4] float64 products.
    """
    aw, av, bw, bv = a[..., :1], a[..., 1:], b[..., :1], b[..., 1:]
    scalar = aw * bw - np.sum(av * bv, axis=-1, keepdims=True)
    vector = aw * bv + bw * av + np.cross(av, bv)
    return np.concatenate([scalar, vector], axis=-1)


def unit(q: np.ndarray) -> np.ndarray:
    """[..., 4] quaternions scaled to unit norm."""
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def conj(q: np.ndarray) -> np.ndarray:
    """[..., 4] conjugate quaternions (w, -x, -y, -z)."""
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def rotate4(lq: np.ndarray, rq: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``l v r`` for 4-vectors v = (x, y, z, t) read as quaternions t + x i + y j + z k.

    Args:
        lq: [..., 4] left quaternions (w, x, y, z), normalised here.
        rq: [..., 4] right quaternions (w, x, y, z), normalised here.
        v: [..., 4] vectors (x, y, z, t).

    Returns:
        [..., 4] rotated vectors (x, y, z, t), float64.
    """
    q = np.concatenate([v[..., 3:], v[..., :3]], axis=-1)
    out = hamilton(hamilton(unit(lq), q), unit(rq))
    return np.concatenate([out[..., 1:], out[..., :1]], axis=-1)


def scipy_matrix(q_wxyz: np.ndarray) -> np.ndarray:
    """[..., 3, 3] rotation matrices of (w, x, y, z) quaternions via scipy (which takes x, y, z, w)."""
    return Rotation.from_quat(np.roll(q_wxyz, -1, axis=-1)).as_matrix()


def make_camera(T_cw: np.ndarray | None = None, dtype=F64, width: int = 12, height: int = 10, f: float = 40.0,
                cx: float = 5.0, cy: float = 4.0) -> Camera:
    """Pinhole camera (pixels) with world-to-camera pose ``T_cw`` [4, 4] (identity when None) in ``dtype``."""
    T = np.eye(4) if T_cw is None else T_cw
    return Camera(torch.tensor(T, dtype=dtype), Intrinsics(f, f, cx, cy, width, height))


def make_static(means, log_scales, quats, opacities, colors, dtype=F64) -> StaticGaussians:
    """Static Gaussians in ``dtype`` from array-likes.

    Args: means [N, 3] world metres, log_scales [N, 3] log-metres, quats [N, 4] (w, x, y, z),
    opacities [N] in (0, 1) (stored as logits), colors [N, 3] RGB.
    """
    o = torch.as_tensor(np.asarray(opacities, dtype=np.float64))
    return StaticGaussians(*(torch.as_tensor(np.asarray(x, dtype=np.float64)).to(dtype)
                             for x in (means, log_scales, quats)),
                           torch.logit(o).to(dtype), torch.as_tensor(np.asarray(colors, np.float64)).to(dtype))


def on_axis(depths, opacities, colors, log_scale: float = -3.0, dtype=F64) -> StaticGaussians:
    """Isotropic static Gaussians at world (0, 0, depths[k]) [K] metres, standard deviation
    ``exp(log_scale)`` metres, opacities [K], colors [K, 3] and random (irrelevant) rotations."""
    k = len(depths)
    means = np.stack([np.zeros(k), np.zeros(k), np.asarray(depths, np.float64)], axis=1)
    quats = np.random.default_rng(k).normal(size=(k, 4))
    return make_static(means, np.full((k, 3), log_scale), quats, opacities, colors, dtype)


def random_dynamic(rng: np.random.Generator, m: int, centre: np.ndarray) -> DynamicGaussians:
    """M float64 dynamic Gaussians around ``centre`` [3] (world metres) with mu_t near 0.5 s."""
    means = np.concatenate([centre + rng.uniform(-0.3, 0.3, (m, 3)), rng.uniform(0.3, 0.7, (m, 1))], axis=1)
    arrays = (means, rng.uniform(-2.0, -1.2, (m, 4)), rng.normal(size=(m, 4)), rng.normal(size=(m, 4)),
              rng.uniform(-0.5, 0.5, m), rng.uniform(0, 1, (m, 3)))
    return DynamicGaussians(*(torch.tensor(x, dtype=F64) for x in arrays))


def test_static_covariance_matches_scipy():
    rng = np.random.default_rng(0)
    quats = rng.normal(size=(20, 4)) * 3.0
    log_scales = rng.uniform(-4, 1, size=(20, 3))
    covs = static_covariances(torch.tensor(log_scales), torch.tensor(quats)).numpy()
    R = scipy_matrix(quats)
    expected = R @ (np.exp(2 * log_scales)[:, :, None] * np.transpose(R, (0, 2, 1)))
    np.testing.assert_allclose(covs, expected, rtol=1e-12, atol=1e-15)


def test_rotor_is_special_orthogonal():
    rng = np.random.default_rng(1)
    M = rotor_matrices(torch.tensor(rng.normal(size=(30, 4))), torch.tensor(rng.normal(size=(30, 4)))).numpy()
    np.testing.assert_allclose(M @ np.transpose(M, (0, 2, 1)), np.tile(np.eye(4), (30, 1, 1)), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(M), np.ones(30), atol=1e-12)


def test_rotor_with_conjugate_right_is_3d_rotation():
    lq = np.random.default_rng(2).normal(size=(10, 4)) * 2.0
    M = rotor_matrices(torch.tensor(lq), torch.tensor(conj(lq))).numpy()
    expected = np.tile(np.eye(4), (10, 1, 1))
    expected[:, :3, :3] = scipy_matrix(lq)
    np.testing.assert_allclose(M, expected, atol=1e-12)


def test_rotor_composition():
    rng = np.random.default_rng(3)
    l1, r1, l2, r2 = (unit(rng.normal(size=(8, 4))) for _ in range(4))
    first, second = (rotor_matrices(torch.tensor(lq), torch.tensor(rq)).numpy() for lq, rq in ((l1, r1), (l2, r2)))
    combined = rotor_matrices(torch.tensor(hamilton(l2, l1)), torch.tensor(hamilton(r1, r2))).numpy()
    np.testing.assert_allclose(second @ first, combined, atol=1e-12)


def test_rotor_matches_quaternion_products():
    rng = np.random.default_rng(4)
    lq, rq, v = rng.normal(size=(50, 4)), rng.normal(size=(50, 4)), rng.normal(size=(50, 4))
    M = rotor_matrices(torch.tensor(lq), torch.tensor(rq)).numpy()
    np.testing.assert_allclose(np.einsum("mij,mj->mi", M, v), rotate4(lq, rq, v), atol=1e-12)


def test_slice_is_conditional_gaussian():
    rng = np.random.default_rng(5)
    g = random_dynamic(rng, 6, np.array([0.0, 0.0, 2.0]))
    time = 0.55
    means, covs, opacities = slice_dynamic(g, time)
    for j in range(len(g)):
        lq, rq = g.rotors_left[j].numpy(), g.rotors_right[j].numpy()
        R4 = np.stack([rotate4(lq, rq, e) for e in np.eye(4)], axis=1)  # columns: images of the axes
        S = R4 @ np.diag(np.exp(2 * g.log_scales[j].numpy())) @ R4.T
        mu = g.means[j].numpy()
        S_xt, S_tt = S[:3, 3], S[3, 3]
        np.testing.assert_allclose(means[j].numpy(), mu[:3] + S_xt / S_tt * (time - mu[3]), atol=1e-12)
        np.testing.assert_allclose(covs[j].numpy(), S[:3, :3] - np.outer(S_xt, S_xt) / S_tt, atol=1e-12)
        sd = np.sqrt(S_tt)
        ratio = norm.pdf(time, mu[3], sd) / norm.pdf(mu[3], mu[3], sd)
        peak = 1 / (1 + np.exp(-g.opacity_logits[j].item()))
        np.testing.assert_allclose(opacities[j].item(), peak * ratio, rtol=1e-12)


def test_conjugate_rotor_renders_like_static():
    rng = np.random.default_rng(6)
    static = make_static(rng.uniform([-0.3, -0.3, 1.5], [0.3, 0.3, 2.5], (4, 3)), rng.uniform(-3, -2, (4, 3)),
                         rng.normal(size=(4, 4)), rng.uniform(0.2, 0.8, 4), rng.uniform(0, 1, (4, 3)))
    mu_t = 0.7
    dynamic = DynamicGaussians(
        torch.cat([static.means, torch.full((4, 1), mu_t, dtype=F64)], dim=1),
        torch.cat([static.log_scales, torch.tensor(rng.uniform(-2, 0, (4, 1)))], dim=1),
        static.quats, torch.tensor(conj(static.quats.numpy())), static.opacity_logits, static.colors)
    camera = make_camera()
    a = render_reference(camera, static=static, background=(0.2, 0.3, 0.4))
    b = render_reference(camera, dynamic=dynamic, time=mu_t, background=(0.2, 0.3, 0.4))
    assert a.alpha.max() > 0.3
    for x, y in ((a.color, b.color), (a.depth, b.depth), (a.alpha, b.alpha)):
        torch.testing.assert_close(x, y, rtol=1e-12, atol=1e-12)


def random_pose(seed: int) -> np.ndarray:
    """[4, 4] float64 world-to-camera pose with a random rotation and translation."""
    rng = np.random.default_rng(seed)
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    T[:3, 3] = rng.normal(size=3)
    return T


def points_in_view(T_cw: np.ndarray, uv: np.ndarray, depth: np.ndarray, f: float, cx: float, cy: float) -> np.ndarray:
    """[K, 3] world points that a camera ``T_cw`` sees at pixels ``uv`` [K, 2] and depths [K] (metres)."""
    p_c = np.stack([(uv[:, 0] - cx) / f * depth, (uv[:, 1] - cy) / f * depth, depth], axis=1)
    return (p_c - T_cw[:3, 3]) @ T_cw[:3, :3]


def test_projected_mean_matches_opencv():
    T = random_pose(7)
    rng = np.random.default_rng(7)
    camera = make_camera(T, width=64, height=48, f=50.0, cx=31.5, cy=23.5)
    means = points_in_view(T, rng.uniform(-20, 80, (25, 2)), rng.uniform(0.5, 5, 25), 50.0, 31.5, 23.5)
    covs = torch.eye(3, dtype=F64).expand(25, 3, 3) * 1e-3
    out = project_gaussians(torch.tensor(means), covs, torch.full((25,), 0.5, dtype=F64), camera)
    K = np.array([[50.0, 0, 31.5], [0, 50.0, 23.5], [0, 0, 1]])
    uv, _ = cv2.projectPoints(means, Rotation.from_matrix(T[:3, :3]).as_rotvec(), T[:3, 3], K, None)
    np.testing.assert_allclose(out["means2d"].numpy(), uv[:, 0], atol=1e-9)
    np.testing.assert_allclose(out["depths"].numpy(), means @ T[2, :3] + T[2, 3], atol=1e-12)
    assert out["valid"].all()


def test_projected_covariance_is_first_order_propagation():
    T = random_pose(8)
    rng = np.random.default_rng(8)
    f, cx, cy = 60.0, 32.0, 24.0
    camera = make_camera(T, width=64, height=48, f=f, cx=cx, cy=cy)
    means = points_in_view(T, rng.uniform(10, 40, (10, 2)), rng.uniform(1, 4, 10), f, cx, cy)
    covs = static_covariances(torch.tensor(rng.uniform(-4, -2, (10, 3))), torch.tensor(rng.normal(size=(10, 4))))
    out = project_gaussians(torch.tensor(means), covs, torch.full((10,), 0.5, dtype=F64), camera)

    def pixel(x: np.ndarray) -> np.ndarray:
        p = T[:3, :3] @ x + T[:3, 3]
        return np.array([f * p[0] / p[2] + cx, f * p[1] / p[2] + cy])

    h = 1e-6
    for k in range(10):
        J = np.stack([(pixel(means[k] + h * e) - pixel(means[k] - h * e)) / (2 * h) for e in np.eye(3)], axis=1)
        expected = J @ covs[k].numpy() @ J.T + 0.3 * np.eye(2)
        a, b, c = out["conics"][k].numpy()
        np.testing.assert_allclose(np.linalg.inv([[a, b], [b, c]]), expected, rtol=1e-6)


def test_jacobian_clamps_far_off_image_gaussians():
    f, cx, cy, W, H = 50.0, 31.5, 23.5, 64, 48
    camera = make_camera(width=W, height=H, f=f, cx=cx, cy=cy)
    means = np.array([[2.0, -1.5, 1.0], [-3.0, 2.0, 2.0]])  # x/z, y/z beyond the clamp limits
    covs = static_covariances(torch.tensor([[-2.0, -2.5, -3.0]] * 2, dtype=F64),
                              torch.tensor(np.random.default_rng(12).normal(size=(2, 4))))
    out = project_gaussians(torch.tensor(means), covs, torch.full((2,), 0.5, dtype=F64), camera)
    limits_x = (-(cx + 0.15 * W) / f, (1.15 * W - cx) / f)
    limits_y = (-(cy + 0.15 * H) / f, (1.15 * H - cy) / f)
    for k, (x, y, z) in enumerate(means):
        x_c, y_c = np.clip(x / z, *limits_x), np.clip(y / z, *limits_y)
        assert x_c != x / z and y_c != y / z
        J = np.array([[f / z, 0, -f * x_c / z], [0, f / z, -f * y_c / z]])
        a, b, c = out["conics"][k].numpy()
        expected = J @ covs[k].numpy() @ J.T + 0.3 * np.eye(2)
        np.testing.assert_allclose(np.linalg.inv([[a, b], [b, c]]), expected, rtol=1e-10)
        np.testing.assert_allclose(out["means2d"][k].numpy(), [f * x / z + cx, f * y / z + cy], rtol=1e-12)


def test_faint_contributions_are_skipped():
    z, scale, opacity = 2.0, np.exp(-3.0), 0.5
    variance = (40.0 * scale / z) ** 2 + 0.3
    out = render_reference(make_camera(), static=on_axis([z], [opacity], [[1.0, 1.0, 1.0]]))
    # Three pixels right of the centre the alpha is above 1/255, four pixels right it is below.
    three, four = (opacity * np.exp(-0.5 * d * d / variance) for d in (3, 4))
    assert three > 1 / 255 > four > 1e-4
    np.testing.assert_allclose(out.alpha[4, 8].item(), three, rtol=1e-12)
    assert out.alpha[4, 9].item() == 0 and out.color[4, 9].abs().max().item() == 0


@pytest.mark.parametrize("dtype", [torch.float32, F64])
@pytest.mark.parametrize("opacity", [0.6, 0.999])
def test_single_gaussian_straight_ahead(dtype, opacity):
    z, scale, c, bg = 2.0, np.exp(-3.0), np.array([0.9, 0.5, 0.1]), np.array([0.2, 0.3, 0.4])
    out = render_reference(make_camera(dtype=dtype), static=on_axis([z], [opacity], [c], dtype=dtype),
                           background=bg)
    alpha = min(0.99, opacity)
    tol = dict(rtol=1e-6, atol=1e-6) if dtype == torch.float32 else dict(rtol=1e-12, atol=1e-12)
    assert out.color.dtype == dtype
    np.testing.assert_allclose(out.alpha[4, 5].item(), alpha, **tol)
    np.testing.assert_allclose(out.color[4, 5].numpy(), alpha * c + (1 - alpha) * bg, **tol)
    np.testing.assert_allclose(out.depth[4, 5].item(), alpha * z, **tol)
    # One pixel to the right: Sigma2 = ((f s / z)^2 + 0.3) I, power = -0.5 / Sigma2.
    variance = (40.0 * scale / z) ** 2 + 0.3
    alpha_side = min(0.99, opacity * np.exp(-0.5 / variance))
    np.testing.assert_allclose(out.alpha[4, 6].item(), alpha_side, **tol)
    np.testing.assert_allclose(out.depth[4, 6].item(), alpha_side * z, **tol)


@pytest.mark.parametrize("layout", ["front_first", "back_first", "static_back_dynamic_front"])
def test_two_gaussians_front_to_back(layout):
    (z1, o1, c1), (z2, o2, c2) = (1.5, 0.7, [1.0, 0.0, 0.2]), (3.0, 0.6, [0.0, 1.0, 0.4])
    bg = np.array([0.1, 0.1, 0.3])
    camera = make_camera()
    if layout == "static_back_dynamic_front":
        back = on_axis([z2], [o2], [c2])
        front = on_axis([z1], [o1], [c1])
        dynamic = DynamicGaussians(torch.cat([front.means, torch.ones(1, 1, dtype=F64)], 1),
                                   torch.full((1, 4), -3.0, dtype=F64), front.quats, front.quats,
                                   front.opacity_logits, front.colors)
        out = render_reference(camera, static=back, dynamic=dynamic, time=1.0, background=bg)
    else:
        pairs = [(z1, o1, c1), (z2, o2, c2)]
        z, o, c = zip(*(pairs if layout == "front_first" else pairs[::-1]))
        out = render_reference(camera, static=on_axis(z, o, c), background=bg)
    expected = o1 * np.array(c1) + (1 - o1) * o2 * np.array(c2) + (1 - o1) * (1 - o2) * bg
    np.testing.assert_allclose(out.color[4, 5].numpy(), expected, rtol=1e-12)
    np.testing.assert_allclose(out.depth[4, 5].item(), o1 * z1 + (1 - o1) * o2 * z2, rtol=1e-12)
    np.testing.assert_allclose(out.alpha[4, 5].item(), 1 - (1 - o1) * (1 - o2), rtol=1e-12)


def test_early_stop():
    # Transmittance after each of five 0.95-opaque layers: 0.05, 2.5e-3, 1.25e-4, 6.25e-6 < 1e-4:
    # the fourth layer stops compositing, so only the first three contribute.
    depths = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    colors = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [1.0, 1.0, 1.0], [1.0, 1.0, 0]])
    shuffle = np.array([3, 0, 4, 2, 1])
    bg = np.array([0.5, 0.5, 0.5])
    out = render_reference(make_camera(), static=on_axis(depths[shuffle], [0.95] * 5, colors[shuffle]),
                           background=bg)
    weights = 0.95 * 0.05 ** np.arange(3)
    np.testing.assert_allclose(out.color[4, 5].numpy(), weights @ colors[:3] + 0.05 ** 3 * bg, rtol=1e-12)
    np.testing.assert_allclose(out.depth[4, 5].item(), weights @ depths[:3], rtol=1e-12)
    np.testing.assert_allclose(out.alpha[4, 5].item(), 1 - 0.05 ** 3, rtol=1e-12)


def test_footprint_bounds_alpha():
    rng = np.random.default_rng(9)
    k, f, cx, cy = 40, 50.0, 31.5, 23.5
    camera = make_camera(width=64, height=48, f=f, cx=cx, cy=cy)
    means = points_in_view(np.eye(4), rng.uniform(5, 55, (k, 2)), rng.uniform(1, 3, k), f, cx, cy)
    covs = static_covariances(torch.tensor(rng.uniform(-4, -1.5, (k, 3))), torch.tensor(rng.normal(size=(k, 4))))
    opacities = torch.tensor(np.concatenate([[0.0042, 0.99, 1.0], rng.uniform(0.004, 1.0, k - 3)]))
    out = project_gaussians(torch.tensor(means), covs, opacities, camera)
    assert out["valid"].all() and (out["radii"] > 0).all()
    # Quarter-pixel sample grid over the image and beyond it.
    s = torch.arange(-16.0, 80.0, 0.25, dtype=F64)
    grid = torch.stack(torch.meshgrid(s, s, indexing="xy"), dim=-1)  # [S, S, 2] = (u, v)
    for i in range(k):
        a, b, c = out["conics"][i]
        Q = torch.stack([torch.stack([a, b]), torch.stack([b, c])])
        d = out["means2d"][i] - grid
        raw_alpha = opacities[i] * torch.exp(-0.5 * torch.einsum("...i,ij,...j->...", d, Q, d))
        outside = d.abs().amax(dim=-1) > out["radii"][i]
        assert raw_alpha[outside].max() < 1 / 255
        assert raw_alpha[~outside].max() >= 1 / 255


def gradcheck_scene(seed: int) -> tuple[tuple[torch.Tensor, ...], dict]:
    """Float64 leaf tensors of a tiny scene (3 static, 2 dynamic Gaussians, pose) and camera settings."""
    rng = np.random.default_rng(seed)
    static = [rng.uniform([-0.4, -0.3, 1.8], [0.4, 0.3, 2.6], (3, 3)), rng.uniform(-2.3, -1.8, (3, 3)),
              rng.normal(size=(3, 4)), rng.uniform(-0.5, 0.5, 3), rng.uniform(0, 1, (3, 3))]
    dynamic = random_dynamic(rng, 2, np.array([0.0, 0.0, 2.2]))
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([0.03, -0.05, 0.02]).as_matrix()
    T[:3, 3] = [0.02, -0.03, 0.1]
    leaves = [torch.tensor(x, dtype=F64) for x in static]
    leaves += [dynamic.means, dynamic.log_scales, dynamic.rotors_left, dynamic.rotors_right,
               dynamic.opacity_logits, dynamic.colors, torch.tensor(T)]
    return tuple(x.clone().requires_grad_(True) for x in leaves), dict(f=20.0, cx=5.5, cy=4.5)


def test_gradcheck_all_parameters_and_pose():
    leaves, cam = gradcheck_scene(10)

    def render(*x):
        camera = Camera(x[11], Intrinsics(cam["f"], cam["f"], cam["cx"], cam["cy"], 12, 10))
        out = render_reference(camera, StaticGaussians(*x[:5]), DynamicGaussians(*x[5:11]), time=0.5,
                               background=(0.3, 0.2, 0.1))
        return out.color, out.depth, out.alpha

    color, _, alpha = render(*leaves)
    assert 0.2 < alpha.max() < 0.99  # overlapping, moderate, far from the early stop
    assert torch.autograd.gradcheck(render, leaves, eps=1e-6, atol=1e-6, rtol=1e-5)


def test_culled_gaussians_contribute_nothing_and_have_finite_gradients():
    camera = make_camera()
    # Visible at z = 2; culled: behind (its mirror image would land on the centre), at z = 0, in
    # front of the near plane, and too transparent.
    means = [[0, 0, 2.0], [0, 0, -1.0], [0, 0, 0.0], [0.001, 0, 0.005], [0.01, 0, 1.0]]
    opacities = [0.6, 0.6, 0.6, 0.6, 0.003]
    k = len(means)
    rng = np.random.default_rng(11)
    scene = make_static(means, np.full((k, 3), -2.5), rng.normal(size=(k, 4)), opacities, rng.uniform(0, 1, (k, 3)))
    # A dynamic Gaussian far from its time: its opacity underflows and it is culled too.
    far = DynamicGaussians(torch.tensor([[0, 0, 1.5, 100.0]], dtype=F64), torch.full((1, 4), -2.0, dtype=F64),
                           torch.tensor([[1.0, 0, 0, 0]], dtype=F64), torch.tensor([[1.0, 0, 0, 0]], dtype=F64),
                           torch.zeros(1, dtype=F64), torch.ones(1, 3, dtype=F64))
    far_tensors = [x for x in vars(far).values() if x is not None]  # births: None
    for x in (*vars(scene).values(), *far_tensors, camera.T_cw):
        x.requires_grad_(True)
    projected = project_gaussians(scene.means, static_covariances(scene.log_scales, scene.quats),
                                  torch.sigmoid(scene.opacity_logits), camera)
    assert projected["valid"].tolist() == [True, False, False, False, False]
    assert projected["radii"][1:].tolist() == [0, 0, 0, 0]

    out = render_reference(camera, static=scene, dynamic=far, background=(0.1, 0.2, 0.3))
    visible = StaticGaussians(*(x[:1].detach() for x in vars(scene).values()))
    expected = render_reference(make_camera(), static=visible, background=(0.1, 0.2, 0.3))
    for x, y in ((out.color, expected.color), (out.depth, expected.depth), (out.alpha, expected.alpha)):
        torch.testing.assert_close(x, y, rtol=0, atol=0)

    (out.color.sum() + out.depth.sum() + out.alpha.sum()).backward()
    for x in vars(scene).values():
        assert torch.isfinite(x.grad).all() and (x.grad[1:] == 0).all()
    for x in far_tensors:
        assert torch.isfinite(x.grad).all() and (x.grad == 0).all()
    assert torch.isfinite(camera.T_cw.grad).all() and camera.T_cw.grad.abs().sum() > 0
    assert scene.means.grad[0].abs().sum() > 0


@pytest.mark.parametrize("empty_sets", [True, False])
def test_empty_scene_is_background(empty_sets):
    camera = make_camera(dtype=torch.float32)
    static = dynamic = None
    if empty_sets:
        static = StaticGaussians(torch.zeros(0, 3), torch.zeros(0, 3), torch.zeros(0, 4), torch.zeros(0),
                                 torch.zeros(0, 3))
        dynamic = DynamicGaussians(torch.zeros(0, 4), torch.zeros(0, 4), torch.zeros(0, 4), torch.zeros(0, 4),
                                   torch.zeros(0), torch.zeros(0, 3))
    out = render_reference(camera, static, dynamic, background=(0.25, 0.5, 0.75))
    assert out.color.shape == (10, 12, 3) and out.color.dtype == torch.float32
    torch.testing.assert_close(out.color, torch.tensor([0.25, 0.5, 0.75]).expand(10, 12, 3))
    assert (out.depth == 0).all() and (out.alpha == 0).all() and out.depth.shape == (10, 12)
