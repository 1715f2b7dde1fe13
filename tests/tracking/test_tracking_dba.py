"""Dense bundle adjustment: Warp Jacobians against finite differences, the normal equations against
a dense numpy reference, and Levenberg-Marquardt against known poses."""

import d2gslam_warp.kernels.dba as kernels
import numpy as np
import pytest
import torch

from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.tracking.dba import Correspondences, bundle_adjust, chunks, normal_equations, pixel_jacobians

INTR = Intrinsics(fx=60.0, fy=58.0, cx=31.5, cy=23.5, width=64, height=48)
SCALE = 1.5


def so3_exp_np(phi: np.ndarray) -> np.ndarray:
    """Rodrigues' formula in float64 (independent of the torch implementation)."""
    theta = np.linalg.norm(phi)
    K = np.array([[0, -phi[2], phi[1]], [phi[2], 0, -phi[0]], [-phi[1], phi[0], 0]])
    if theta < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + np.sin(theta) / theta * K + (1 - np.cos(theta)) / theta ** 2 * K @ K


def se3_exp_np(xi: np.ndarray) -> np.ndarray:
    """SE(3) exponential of (rho, phi), float64."""
    phi, rho = xi[3:], xi[:3]
    theta = np.linalg.norm(phi)
    K = np.array([[0, -phi[2], phi[1]], [phi[2], 0, -phi[0]], [-phi[1], phi[0], 0]])
    if theta < 1e-12:
        V = np.eye(3) + 0.5 * K
    else:
        V = np.eye(3) + (1 - np.cos(theta)) / theta ** 2 * K + (theta - np.sin(theta)) / theta ** 3 * K @ K
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = so3_exp_np(phi), V @ rho
    return T


def residuals_np(T_wc: np.ndarray, src: int, dst: int, pixels, depth, target) -> np.ndarray:
    """[P, 2] float64 reprojection residual of one edge."""
    x = np.stack([(pixels[:, 0] - INTR.cx) / INTR.fx * depth, (pixels[:, 1] - INTR.cy) / INTR.fy * depth, depth,
                  np.ones_like(depth)], axis=1)
    T_ji = np.linalg.inv(T_wc[dst]) @ T_wc[src]
    xj = x @ T_ji.T
    proj = np.stack([INTR.fx * xj[:, 0] / xj[:, 2] + INTR.cx, INTR.fy * xj[:, 1] / xj[:, 2] + INTR.cy], axis=1)
    return target - proj


def numeric_jacobian(T_wc: np.ndarray, src: int, dst: int, pixels, depth, target, eps=1e-6) -> np.ndarray:
    """[P, 2, 12] central differences of the residual under left perturbations of T_wc[src], T_wc[dst]."""
    J = np.zeros((len(depth), 2, 12))
    for side, node in enumerate((src, dst)):
        for k in range(6):
            xi = np.zeros(6)
            xi[k] = eps
            plus, minus = T_wc.copy(), T_wc.copy()
            plus[node] = se3_exp_np(xi) @ T_wc[node]
            minus[node] = se3_exp_np(-xi) @ T_wc[node]
            J[:, :, 6 * side + k] = (residuals_np(plus, src, dst, pixels, depth, target)
                                     - residuals_np(minus, src, dst, pixels, depth, target)) / (2 * eps)
    return J


def random_graph(seed: int, nodes: int, edges: list[tuple[int, int]], per_edge: int, noise_px: float = 0.0,
                 outliers: float = 0.0):
    """Poses looking at a common scene and correspondences that are exact projections (plus noise)."""
    rng = np.random.default_rng(seed)
    T_wc = np.stack([se3_exp_np(np.concatenate([rng.normal(0, 0.05, 3), rng.normal(0, 0.05, 3)]))
                     for _ in range(nodes)])
    rows = {k: [] for k in ("pixels", "depth", "target", "conf")}
    offsets = [0]
    for src, dst in edges:
        px = np.stack([rng.uniform(4, INTR.width - 4, per_edge), rng.uniform(4, INTR.height - 4, per_edge)], axis=1)
        d = rng.uniform(1.0, 3.0, per_edge)
        target = px - residuals_np(T_wc, src, dst, px, d, px)
        target += rng.normal(0, noise_px, target.shape)
        bad = rng.random(per_edge) < outliers
        target[bad] += rng.normal(0, 20.0, (int(bad.sum()), 2))
        rows["pixels"].append(px)
        rows["depth"].append(d)
        rows["target"].append(target)
        rows["conf"].append(rng.uniform(0.5, 1.0, per_edge) * (rng.random(per_edge) > 0.1))
        offsets.append(offsets[-1] + per_edge)
    cat = {k: np.concatenate(v) for k, v in rows.items()}
    return T_wc, cat, offsets


def correspondences(edges, cat, offsets, device="cpu") -> Correspondences:
    f32 = lambda a: torch.as_tensor(a, dtype=torch.float32, device=device)  # noqa: E731
    return Correspondences(src=torch.tensor([e[0] for e in edges], device=device),
                           dst=torch.tensor([e[1] for e in edges], device=device),
                           offsets=torch.tensor(offsets, dtype=torch.int32, device=device),
                           pixels=f32(cat["pixels"]), depth=f32(cat["depth"]), target=f32(cat["target"]),
                           confidence=f32(cat["conf"]))


def check_jacobians(device: str) -> None:
    edges = [(0, 1), (2, 0)]
    T_wc, cat, offsets = random_graph(3, 3, edges, 40, noise_px=2.0)
    corr = correspondences(edges, cat, offsets, device)
    jac = pixel_jacobians(torch.as_tensor(T_wc, dtype=torch.float32, device=device), corr, INTR, 0, len(edges))
    for e, (src, dst) in enumerate(edges):
        sl = slice(offsets[e], offsets[e + 1])
        ref = numeric_jacobian(T_wc, src, dst, cat["pixels"][sl], cat["depth"][sl], cat["target"][sl])
        got = np.stack([torch.cat([jac.u_src, jac.u_dst], 1).cpu().numpy()[sl],
                        torch.cat([jac.v_src, jac.v_dst], 1).cpu().numpy()[sl]], axis=1)
        rel = np.linalg.norm(got - ref, axis=2) / np.linalg.norm(ref, axis=2)
        assert rel.max() < 1e-3, f"edge {e}: worst relative Jacobian error {rel.max():.2e}"
        r_ref = residuals_np(T_wc, src, dst, cat["pixels"][sl], cat["depth"][sl], cat["target"][sl])
        np.testing.assert_allclose(jac.residual.cpu().numpy()[sl], r_ref, atol=2e-3)


def test_jacobians_match_finite_differences_cpu():
    check_jacobians("cpu")


@pytest.mark.cuda
def test_jacobians_match_finite_differences_cuda():
    check_jacobians("cuda:0")


def dense_reference(T_wc, edges, cat, offsets):
    """H, g and cost of the whole graph from numeric Jacobians, one pixel at a time, float64."""
    n = T_wc.shape[0]
    H, g, cost = np.zeros((6 * n, 6 * n)), np.zeros(6 * n), 0.0
    for e, (src, dst) in enumerate(edges):
        sl = slice(offsets[e], offsets[e + 1])
        r = residuals_np(T_wc, src, dst, cat["pixels"][sl], cat["depth"][sl], cat["target"][sl])
        J = numeric_jacobian(T_wc, src, dst, cat["pixels"][sl], cat["depth"][sl], cat["target"][sl])
        cols = np.r_[6 * src:6 * src + 6, 6 * dst:6 * dst + 6]
        for p in range(r.shape[0]):
            c, s = cat["conf"][sl][p], r[p] @ r[p] / SCALE ** 2
            H[np.ix_(cols, cols)] += c / (1 + s) * J[p].T @ J[p]
            g[cols] += c / (1 + s) * J[p].T @ r[p]
            cost += c * SCALE ** 2 * np.log1p(s)
    return H, g, cost


@pytest.mark.parametrize("chunk_pixels", [1 << 18, 70])
def test_normal_equations_equal_a_dense_reference(chunk_pixels):
    edges = [(0, 1), (1, 2), (0, 2), (2, 1)]
    T_wc, cat, offsets = random_graph(5, 3, edges, 30, noise_px=2.0)
    eq = normal_equations(torch.as_tensor(T_wc, dtype=torch.float32), correspondences(edges, cat, offsets), INTR,
                          SCALE, chunk_pixels=chunk_pixels)
    H, g, cost = dense_reference(T_wc, edges, cat, offsets)
    scale = np.abs(H).max()
    assert np.abs(eq.H.numpy() - H).max() < 1e-3 * scale
    assert np.abs(eq.g.numpy() - g).max() < 1e-3 * np.abs(g).max()
    assert eq.cost == pytest.approx(cost, rel=1e-4)
    assert eq.pixels == int((cat["conf"] > 0).sum())


def test_a_pixel_behind_the_target_camera_costs_a_lost_residual():
    """The target camera turned half a turn about its y axis sees every point behind it: no pixel
    is weighted, and each still costs the residual kernels.LOST_RESIDUAL * c, so an LM step cannot
    lower the cost by pushing pixels out of view."""
    edges = [(0, 1)]
    T_wc, cat, offsets = random_graph(3, 2, edges, 40, noise_px=0.0)
    T_wc[1] = T_wc[0] @ np.diag([-1.0, 1.0, -1.0, 1.0])
    eq = normal_equations(torch.as_tensor(T_wc, dtype=torch.float32), correspondences(edges, cat, offsets), INTR,
                          SCALE)
    expected = float(cat["conf"].sum()) * SCALE ** 2 * np.log1p(kernels.LOST_RESIDUAL ** 2)
    assert eq.pixels == 0
    assert eq.cost == pytest.approx(expected, rel=1e-5)
    assert float(eq.H.abs().max()) == 0.0 and float(eq.g.abs().max()) == 0.0


def test_chunks_cover_every_edge_once_within_the_bound():
    offsets = torch.tensor([0, 30, 60, 200, 230, 240])
    got = chunks(offsets, 70)
    assert got == [(0, 2), (2, 3), (3, 5)]


def ate(T_a: np.ndarray, T_b: np.ndarray) -> float:
    """RMSE of camera centres, metres (the graphs share the fixed first pose, so no alignment)."""
    return float(np.sqrt(np.mean(np.sum((T_a[:, :3, 3] - T_b[:, :3, 3]) ** 2, axis=1))))


def perturbed(T_true: np.ndarray, sigma: float, seed: int) -> np.ndarray:
    """The poses with every node but the first moved by a random twist of ``sigma`` per component."""
    rng = np.random.default_rng(seed)
    T = T_true.copy()
    for k in range(1, T.shape[0]):
        T[k] = se3_exp_np(rng.normal(0, sigma, 6)) @ T_true[k]
    return T


@pytest.mark.parametrize("noise_px, limit_m", [(0.0, 5e-4), (0.3, 4e-3)])
def test_levenberg_marquardt_recovers_the_poses(noise_px, limit_m):
    """4 keyframes, 6 edges, 5 % gross outliers (20 px): the 2 cm / 1 degree pose noise goes; with
    0.3 px correspondence noise what is left is the noise's own effect (about 1 mm here)."""
    edges = [(0, 1), (1, 2), (2, 3), (0, 2), (1, 3), (3, 0)]
    T_true, cat, offsets = random_graph(11, 4, edges, 300, noise_px=noise_px, outliers=0.05)
    T_init = perturbed(T_true, 0.02, 1)
    fixed = torch.tensor([True, False, False, False])
    T_out, report = bundle_adjust(torch.as_tensor(T_init, dtype=torch.float32), fixed,
                                  correspondences(edges, cat, offsets), INTR, iterations=10, scale=SCALE)
    before, after = ate(T_init, T_true), ate(T_out.double().numpy(), T_true)
    assert before > 0.015
    assert after < limit_m, f"ATE {before * 100:.2f} cm -> {after * 100:.3f} cm"
    assert report.final_cost < report.initial_cost and report.accepted >= 1
    np.testing.assert_array_equal(T_out[0].numpy(), T_init[0].astype(np.float32))
