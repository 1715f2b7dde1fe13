"""SO(3)/SE(3) maps against scipy, matrix exponentials, closed forms and exact identities."""

import numpy as np
import pytest
import scipy.linalg
import torch
from scipy.spatial.transform import Rotation

from d2gslam_warp.geometry.se3 import (
    se3_compose,
    se3_exp,
    se3_from_Rt,
    se3_inverse,
    se3_log,
    se3_orthonormalize,
    se3_transform_points,
    skew,
    so3_exp,
    so3_log,
)

DTYPES = [(torch.float32, 2e-6), (torch.float64, 1e-12)]
# Angles spanning zero, the series/closed-form switch (0.2 rad) and pi.
ANGLES = [0.0, 1e-9, 1e-5, 1e-2, 0.1999, 0.2001, 1.0, 2.5, np.pi - 1e-3]


def random_rotvecs(n: int, angle: float, seed: int) -> np.ndarray:
    """[n, 3] float64 rotation vectors of the given angle and random axes."""
    axes = np.random.default_rng(seed).normal(size=(n, 3))
    return axes / np.linalg.norm(axes, axis=1, keepdims=True) * angle


def twist_matrix_exp(xi: np.ndarray) -> np.ndarray:
    """Reference SE(3) exponential: scipy expm of the twist matrix [[skew(phi), rho], [0, 0]]."""
    out = []
    for rho, phi in zip(xi[:, :3], xi[:, 3:]):
        A = np.zeros((4, 4))
        A[:3, :3] = [[0, -phi[2], phi[1]], [phi[2], 0, -phi[0]], [-phi[1], phi[0], 0]]
        A[:3, 3] = rho
        out.append(scipy.linalg.expm(A))
    return np.stack(out)


def test_skew_is_cross_product():
    g = torch.Generator().manual_seed(0)
    v, w = torch.randn(2, 5, 3, dtype=torch.float64, generator=g)
    assert torch.allclose(skew(v) @ w[..., None], torch.linalg.cross(v, w)[..., None], atol=1e-15)
    assert torch.equal(skew(v), -skew(v).transpose(-1, -2))


@pytest.mark.parametrize("dtype,tol", DTYPES)
@pytest.mark.parametrize("angle", ANGLES)
def test_so3_exp_log_match_scipy(dtype, tol, angle):
    phi = random_rotvecs(20, angle, seed=1)
    R_ref = Rotation.from_rotvec(phi).as_matrix()
    R = so3_exp(torch.from_numpy(phi).to(dtype))
    assert R.dtype == dtype
    np.testing.assert_allclose(R.double().numpy(), R_ref, atol=tol)
    phi_back = so3_log(torch.from_numpy(R_ref).to(dtype))
    assert phi_back.dtype == dtype
    np.testing.assert_allclose(phi_back.double().numpy(), Rotation.from_matrix(R_ref).as_rotvec(),
                               atol=tol * 10)


@pytest.mark.parametrize("dtype,tol", DTYPES)
@pytest.mark.parametrize("gap", [0.0, 1e-9, 1e-6, 1e-4])
def test_so3_log_near_pi(dtype, tol, gap):
    angle = np.pi - gap
    phi = random_rotvecs(20, angle, seed=2)
    R_ref = torch.from_numpy(Rotation.from_rotvec(phi).as_matrix()).to(dtype)
    phi_back = so3_log(R_ref).double()
    np.testing.assert_allclose(torch.linalg.norm(phi_back, dim=-1).numpy(), angle, atol=tol * 10)
    # The axis is defined up to sign only at exactly pi; the rotation is always recovered.
    np.testing.assert_allclose(so3_exp(phi_back).numpy(), R_ref.double().numpy(), atol=tol * 10)
    if dtype == torch.float64 and gap >= 1e-6:
        np.testing.assert_allclose(phi_back.numpy(), phi, atol=1e-9)


def test_so3_closed_forms():
    theta = 0.7
    Rz = torch.tensor([[np.cos(theta), -np.sin(theta), 0], [np.sin(theta), np.cos(theta), 0],
                       [0, 0, 1]], dtype=torch.float64)
    assert torch.allclose(so3_exp(torch.tensor([0, 0, theta], dtype=torch.float64)), Rz, atol=1e-15)
    half_turn = torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=torch.float64))
    expected = torch.tensor([np.pi, 0, 0], dtype=torch.float64)
    assert torch.allclose(so3_log(half_turn).abs(), expected, atol=1e-15)
    # Small angle: R = I + K + K^2/2 up to O(theta^3).
    phi = torch.tensor([1e-6, -2e-6, 3e-6], dtype=torch.float64)
    K = skew(phi)
    assert torch.allclose(so3_exp(phi), torch.eye(3, dtype=torch.float64) + K + K @ K / 2,
                          atol=1e-17)


@pytest.mark.parametrize("dtype,tol", DTYPES)
@pytest.mark.parametrize("angle", ANGLES)
def test_se3_exp_matches_matrix_exponential(dtype, tol, angle):
    rng = np.random.default_rng(3)
    xi = np.concatenate([rng.normal(size=(10, 3)), random_rotvecs(10, angle, seed=4)], axis=1)
    T = se3_exp(torch.from_numpy(xi).to(dtype))
    assert T.dtype == dtype and T.shape == (10, 4, 4)
    np.testing.assert_allclose(T.double().numpy(), twist_matrix_exp(xi), atol=tol * 5)


def test_se3_exp_closed_form_translation():
    # rho = x, phi = theta z: t = integral_0^1 Rz(s theta) x ds = (sin t / t, (1 - cos t) / t, 0).
    for theta in [1e-7, 0.1, 1.3, 3.0]:
        T = se3_exp(torch.tensor([1.0, 0, 0, 0, 0, theta], dtype=torch.float64))
        expected = torch.tensor([np.sin(theta) / theta, 2 * np.sin(theta / 2) ** 2 / theta, 0],
                                dtype=torch.float64)
        assert torch.allclose(T[:3, 3], expected, atol=1e-14)
    T = se3_exp(torch.tensor([0.3, -0.2, 0.5, 0, 0, 0], dtype=torch.float64))
    assert torch.equal(T[:3, :3], torch.eye(3, dtype=torch.float64))
    assert torch.allclose(T[:3, 3], torch.tensor([0.3, -0.2, 0.5], dtype=torch.float64))


@pytest.mark.parametrize("dtype,tol", DTYPES)
@pytest.mark.parametrize("angle", ANGLES)
def test_se3_log_inverts_exp(dtype, tol, angle):
    rng = np.random.default_rng(5)
    xi = np.concatenate([rng.normal(size=(10, 3)), random_rotvecs(10, angle, seed=6)], axis=1)
    xi_t = torch.from_numpy(xi).to(dtype)
    back = se3_log(se3_exp(xi_t))
    assert back.dtype == dtype
    np.testing.assert_allclose(back.double().numpy(), xi_t.double().numpy(), atol=tol * 20)


@pytest.mark.parametrize("dtype,tol", DTYPES)
def test_se3_exp_of_log_at_pi(dtype, tol):
    rng = np.random.default_rng(7)
    R = Rotation.from_rotvec(random_rotvecs(10, np.pi, seed=8)).as_matrix()
    T = torch.from_numpy(np.concatenate([np.concatenate([R, rng.normal(size=(10, 3, 1))], 2),
                                         np.tile([[[0, 0, 0, 1.0]]], (10, 1, 1))], 1)).to(dtype)
    np.testing.assert_allclose(se3_exp(se3_log(T)).double().numpy(), T.double().numpy(),
                               atol=tol * 20)


def random_transforms(n: int, seed: int) -> torch.Tensor:
    """[n, 4, 4] float64 random rigid transforms."""
    rng = np.random.default_rng(seed)
    R = torch.from_numpy(Rotation.random(n, random_state=seed).as_matrix())
    return se3_from_Rt(R, torch.from_numpy(rng.normal(size=(n, 3))))


def test_inverse_and_compose():
    T = random_transforms(8, seed=9)
    eye = torch.eye(4, dtype=torch.float64).expand(8, 4, 4)
    assert torch.allclose(se3_compose(T, se3_inverse(T)), eye, atol=1e-14)
    assert torch.allclose(se3_compose(se3_inverse(T), T), eye, atol=1e-14)
    assert torch.allclose(se3_inverse(T), torch.linalg.inv(T), atol=1e-14)
    A, B = T[:4], T[4:]
    assert torch.allclose(se3_compose(A, B), torch.einsum("nij,njk->nik", A, B), atol=1e-15)


def test_adjoint_identity():
    T = random_transforms(6, seed=10)
    rng = np.random.default_rng(11)
    xi = torch.from_numpy(rng.normal(size=(6, 6)))
    R, t = T[:, :3, :3], T[:, :3, 3]
    Ad = torch.zeros(6, 6, 6, dtype=torch.float64)
    Ad[:, :3, :3] = R
    Ad[:, :3, 3:] = skew(t) @ R
    Ad[:, 3:, 3:] = R
    lhs = se3_exp((Ad @ xi[..., None]).squeeze(-1))
    rhs = T @ se3_exp(xi) @ se3_inverse(T)
    assert torch.allclose(lhs, rhs, atol=1e-12)


def test_transform_points_and_from_Rt():
    T = random_transforms(3, seed=12)
    p = torch.from_numpy(np.random.default_rng(13).normal(size=(3, 7, 3)))
    p_h = torch.cat([p, torch.ones(3, 7, 1, dtype=torch.float64)], -1)
    expected = (T[:, None] @ p_h[..., None]).squeeze(-1)[..., :3]
    assert torch.allclose(se3_transform_points(T, p), expected, atol=1e-14)
    single = se3_transform_points(T[0], p)  # one transform broadcast over a batch of point sets
    assert torch.allclose(single[1], (p[1] @ T[0, :3, :3].T) + T[0, :3, 3], atol=1e-14)
    M = se3_from_Rt(T[:, :3, :3], T[:, :3, 3])
    assert torch.equal(M, T)


def test_batched_leading_dims_float32():
    xi = torch.randn(2, 3, 6, generator=torch.Generator().manual_seed(14))
    T = se3_exp(xi)
    assert T.shape == (2, 3, 4, 4) and T.dtype == torch.float32
    assert se3_log(T).shape == (2, 3, 6)
    assert so3_log(T[..., :3, :3]).shape == (2, 3, 3)


@pytest.mark.parametrize("angle", [0.0, 1e-8, 1e-4, 0.1999, 0.2001, 1.0])
def test_se3_exp_gradcheck(angle):
    rng = np.random.default_rng(15)
    xi = np.concatenate([rng.normal(size=(3, 3)), random_rotvecs(3, angle, seed=16)], axis=1)
    xi_t = torch.from_numpy(xi).requires_grad_(True)
    assert torch.autograd.gradcheck(se3_exp, (xi_t,), eps=1e-7, atol=1e-7)


def test_se3_exp_gradient_at_zero_is_generators():
    J = torch.autograd.functional.jacobian(se3_exp, torch.zeros(6, dtype=torch.float64))
    generators = torch.zeros(6, 4, 4, dtype=torch.float64)
    for i in range(3):
        generators[i, i, 3] = 1.0
        generators[3 + i, :3, :3] = skew(torch.eye(3, dtype=torch.float64)[i])
    assert torch.equal(J.permute(2, 0, 1), generators)
    J32 = torch.autograd.functional.jacobian(se3_exp, torch.zeros(6))
    assert torch.isfinite(J32).all()
    assert torch.allclose(J32.permute(2, 0, 1), generators.float())


def test_log_gradient_finite_at_identity_and_near_pi():
    for angle in [0.0, 3.1]:
        xi = torch.zeros(6, dtype=torch.float64)
        xi[5] = angle
        T = se3_exp(xi).requires_grad_(True)
        se3_log(T).sum().backward()
        assert torch.isfinite(T.grad).all()


def test_se3_orthonormalize_projects_onto_rigid_transforms():
    """A perturbed rotation block becomes the SVD-nearest rotation; translation is kept."""
    R = torch.tensor(Rotation.random(4, random_state=7).as_matrix())
    T = torch.eye(4, dtype=torch.float64).repeat(4, 1, 1)
    T[:, :3, :3] = R + 1e-3 * torch.randn(4, 3, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    T[:, :3, 3] = torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64)
    out = se3_orthonormalize(T)
    Rn = out[:, :3, :3]
    torch.testing.assert_close(Rn @ Rn.transpose(1, 2), torch.eye(3, dtype=torch.float64).expand(4, 3, 3))
    assert torch.all(torch.linalg.det(Rn) > 0)
    assert (Rn - R).abs().max() < 5e-3
    torch.testing.assert_close(out[:, :3, 3], T[:, :3, 3])
    torch.testing.assert_close(se3_orthonormalize(out), out)
