"""Rigid transforms: SO(3) and SE(3) exponential and logarithm maps on torch.

All functions are batched over leading dimensions, accept float32 and float64 and return the
input dtype. Transforms are 4x4 homogeneous matrices acting on column vectors, named by frames:
``T_ab`` maps coordinates in frame b to frame a (``p_a = T_ab p_b``).

Twists are ``xi = (rho, phi)``: translation part first (metres), rotation vector second (radians).
``se3_exp`` is the true SE(3) exponential: ``R = so3_exp(phi)``, ``t = V(phi) rho`` with the left
Jacobian ``V`` of SO(3). Near zero angle the trigonometric coefficients switch to Taylor series in
``theta^2`` so that values and autograd gradients stay finite and exact at ``xi = 0``.
"""

import math

import torch
from torch import Tensor

# Below this squared angle (rad^2) the coefficient series replace the closed forms.
_SERIES_THETA2 = 0.04
# Below this squared sine of the angle, ``so3_log`` uses the series of asin(s) / s.
_LOG_SMALL_S2 = 1e-4
_SERIES_TERMS = 5


def skew(v: Tensor) -> Tensor:
    """Cross-product matrices: ``skew(v) @ w == cross(v, w)``.

    Args:
        v: [..., 3] vectors.

    Returns:
        [..., 3, 3] skew-symmetric matrices, dtype of ``v``.
    """
    x, y, z = v.unbind(-1)
    zero = torch.zeros_like(x)
    rows = (zero, -z, y, z, zero, -x, -y, x, zero)
    return torch.stack(rows, dim=-1).reshape(v.shape[:-1] + (3, 3))


def _vee(M: Tensor) -> Tensor:
    """Twice the vector of the antisymmetric part: ``M - M^T = skew(_vee(M))``.

    Args:
        M: [..., 3, 3] matrices.

    Returns:
        [..., 3] ``(M21 - M12, M02 - M20, M10 - M01)``, dtype of ``M``.
    """
    return torch.stack([M[..., 2, 1] - M[..., 1, 2], M[..., 0, 2] - M[..., 2, 0],
                        M[..., 1, 0] - M[..., 0, 1]], dim=-1)


def _alternating_series(theta2: Tensor, first: int) -> Tensor:
    """Truncated ``sum_k (-theta2)^k / (2k + first)!`` (Horner form).

    ``first`` = 1, 2, 3 gives the Taylor series of ``sin(t)/t``, ``(1 - cos t)/t^2`` and
    ``(t - sin t)/t^3`` in ``theta2 = t^2``; accurate to double precision for ``theta2 < 0.04``.

    Args:
        theta2: [...] squared angles, rad^2.
        first: factorial offset of the leading term.

    Returns:
        [...] series values, dtype of ``theta2``.
    """
    out = torch.zeros_like(theta2)
    for k in reversed(range(_SERIES_TERMS)):
        out = 1.0 / math.factorial(2 * k + first) - theta2 * out
    return out


def _safe_theta(theta2: Tensor, small: Tensor) -> Tensor:
    """Angles ``sqrt(theta2)``, replaced by 1 where ``small`` so no branch divides by zero.

    Args:
        theta2: [...] squared angles, rad^2.
        small: [...] bool, entries that take the series branch.

    Returns:
        [...] angles in radians (1 where ``small``).
    """
    return torch.sqrt(torch.where(small, torch.ones_like(theta2), theta2))


def _so3_coefficients(phi: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Rodrigues coefficients of rotation vectors.

    Args:
        phi: [..., 3] rotation vectors, radians.

    Returns:
        ``(a, b, c)``: each [..., 1, 1], ``a = sin(t)/t``, ``b = (1 - cos t)/t^2``,
        ``c = (t - sin t)/t^3`` with ``t = |phi|``.
    """
    theta2 = (phi * phi).sum(-1)
    small = theta2 < _SERIES_THETA2
    theta = _safe_theta(theta2, small)
    sin_t = torch.sin(theta)
    half_sin = torch.sin(0.5 * theta)
    a = torch.where(small, _alternating_series(theta2, 1), sin_t / theta)
    b = torch.where(small, _alternating_series(theta2, 2), 2.0 * half_sin * half_sin / theta ** 2)
    c = torch.where(small, _alternating_series(theta2, 3), (theta - sin_t) / theta ** 3)
    return a[..., None, None], b[..., None, None], c[..., None, None]


def _identity_like(M: Tensor) -> Tensor:
    """[..., 3, 3] identities with the batch shape, dtype and device of ``M`` [..., 3, 3]."""
    return torch.eye(3, dtype=M.dtype, device=M.device).expand(M.shape)


def so3_exp(phi: Tensor) -> Tensor:
    """Rotation matrices of rotation vectors (Rodrigues' formula).

    Args:
        phi: [..., 3] rotation vectors (axis times angle), radians.

    Returns:
        [..., 3, 3] rotation matrices, dtype of ``phi``.
    """
    K = skew(phi)
    a, b, _ = _so3_coefficients(phi)
    return _identity_like(K) + a * K + b * (K @ K)


def so3_log(R: Tensor) -> Tensor:
    """Rotation vectors of rotation matrices, angle in [0, pi].

    The angle is ``atan2(sin, cos)`` of the antisymmetric and trace parts, accurate at every
    angle. For angles above pi/2 the axis is read from the symmetric part ``(R + R^T)/2``,
    which stays well conditioned up to and at pi (where the sign of the axis is arbitrary).

    Args:
        R: [..., 3, 3] rotation matrices.

    Returns:
        [..., 3] rotation vectors, radians, dtype of ``R``.
    """
    w2 = _vee(R)  # 2 sin(t) * axis
    s2 = 0.25 * (w2 * w2).sum(-1)  # sin(t)^2
    cos_t = (0.5 * (R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1.0)).clamp(-1.0, 1.0)
    zero_s = s2 <= 0
    sin_t = torch.where(zero_s, torch.zeros_like(s2),
                        torch.sqrt(torch.where(zero_s, torch.ones_like(s2), s2)))
    theta = torch.atan2(sin_t, cos_t)
    small = (s2 < _LOG_SMALL_S2) & (cos_t > 0)
    obtuse = cos_t < 0

    # asin(s)/s = 1 + s^2/6 + 3 s^4/40 + 5 s^6/112 for small angles.
    ratio_series = 1.0 + s2 * (1.0 / 6.0 + s2 * (3.0 / 40.0 + s2 * (5.0 / 112.0)))
    safe_sin = torch.where(small | obtuse, torch.ones_like(sin_t), sin_t)
    ratio = torch.where(small, ratio_series, theta / safe_sin)
    phi_regular = 0.5 * w2 * ratio[..., None]

    # axis axis^T = ((R + R^T)/2 - cos(t) I) / (1 - cos(t)); take its largest column.
    one_minus_cos = torch.where(obtuse, 1.0 - cos_t, torch.ones_like(cos_t))
    sym = 0.5 * (R + R.transpose(-1, -2)) - cos_t[..., None, None] * _identity_like(R)
    outer = sym / one_minus_cos[..., None, None]
    diag = torch.diagonal(outer, dim1=-2, dim2=-1)
    col = diag.argmax(dim=-1, keepdim=True)
    column = torch.take_along_dim(outer, col[..., None, :].expand(outer.shape[:-1] + (1,)), dim=-1)
    column = column.squeeze(-1)
    lead = torch.take_along_dim(diag, col, dim=-1)
    lead = torch.where(obtuse[..., None], lead, torch.ones_like(lead))
    axis = column / torch.sqrt(lead)
    axis = torch.where((axis * w2).sum(-1, keepdim=True) < 0, -axis, axis)
    phi_obtuse = axis * theta[..., None]

    return torch.where(obtuse[..., None], phi_obtuse, phi_regular)


def se3_from_Rt(R: Tensor, t: Tensor) -> Tensor:
    """Homogeneous transforms from rotation and translation.

    Args:
        R: [..., 3, 3] rotation matrices.
        t: [..., 3] translations (same units as the points they move, metres).

    Returns:
        [..., 4, 4] transforms ``[[R, t], [0, 1]]``, dtype of ``R``.
    """
    batch = torch.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    top = torch.cat([R.expand(batch + (3, 3)), t.expand(batch + (3,))[..., None]], dim=-1)
    bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=R.dtype, device=R.device)
    bottom = bottom.expand(batch + (1, 4))
    return torch.cat([top, bottom], dim=-2)


def se3_exp(xi: Tensor) -> Tensor:
    """SE(3) exponential of twists.

    Args:
        xi: [..., 6] twists ``(rho, phi)``: rho in metres, phi a rotation vector in radians.

    Returns:
        [..., 4, 4] transforms ``[[so3_exp(phi), V(phi) rho], [0, 1]]``, dtype of ``xi``.
    """
    rho, phi = xi[..., :3], xi[..., 3:]
    K = skew(phi)
    K2 = K @ K
    a, b, c = _so3_coefficients(phi)
    eye = _identity_like(K)
    R = eye + a * K + b * K2
    V = eye + b * K + c * K2
    return se3_from_Rt(R, (V @ rho[..., None]).squeeze(-1))


def se3_log(T: Tensor) -> Tensor:
    """SE(3) logarithm, the inverse of ``se3_exp`` for rotation angles in [0, pi].

    Args:
        T: [..., 4, 4] rigid transforms.

    Returns:
        [..., 6] twists ``(rho, phi)``: rho in metres, phi in radians, dtype of ``T``.
    """
    R, t = T[..., :3, :3], T[..., :3, 3]
    phi = so3_log(R)
    theta2 = (phi * phi).sum(-1)
    small = theta2 < _SERIES_THETA2
    theta = _safe_theta(theta2, small)
    # V^-1 = I - K/2 + d K^2 with d = 1/t^2 - cot(t/2) / (2 t); series from cot's expansion.
    d_series = 1.0 / 12.0 + theta2 * (1.0 / 720.0 + theta2 * (1.0 / 30240.0 + theta2 * (
        1.0 / 1209600.0 + theta2 * (1.0 / 47900160.0))))
    half = 0.5 * theta
    d_closed = 1.0 / theta ** 2 - torch.cos(half) / (2.0 * theta * torch.sin(half))
    d = torch.where(small, d_series, d_closed)[..., None, None]
    K = skew(phi)
    V_inv = _identity_like(K) - 0.5 * K + d * (K @ K)
    rho = (V_inv @ t[..., None]).squeeze(-1)
    return torch.cat([rho, phi], dim=-1)


def se3_inverse(T: Tensor) -> Tensor:
    """Inverse rigid transforms: ``T_ba`` from ``T_ab``.

    Args:
        T: [..., 4, 4] rigid transforms (rotation block orthonormal).

    Returns:
        [..., 4, 4] inverses ``[[R^T, -R^T t], [0, 1]]``, dtype of ``T``.
    """
    R_t = T[..., :3, :3].transpose(-1, -2)
    t = T[..., :3, 3]
    return se3_from_Rt(R_t, -(R_t @ t[..., None]).squeeze(-1))


def se3_compose(T_ab: Tensor, T_bc: Tensor) -> Tensor:
    """Chain transforms: ``T_ac = T_ab @ T_bc`` (apply ``T_bc`` first, then ``T_ab``).

    Args:
        T_ab: [..., 4, 4] transforms from frame b to frame a.
        T_bc: [..., 4, 4] transforms from frame c to frame b, broadcastable with ``T_ab``.

    Returns:
        [..., 4, 4] transforms from frame c to frame a.
    """
    return T_ab @ T_bc


def se3_transform_points(T: Tensor, p: Tensor) -> Tensor:
    """Apply rigid transforms to point sets: ``T_ab`` maps points in frame b to frame a.

    Args:
        T: [..., 4, 4] transforms ``T_ab``.
        p: [..., N, 3] points in frame b (metres); batch dims broadcast with ``T``'s.

    Returns:
        [..., N, 3] the points in frame a, metres.
    """
    R = T[..., :3, :3]
    t = T[..., None, :3, 3]
    return p @ R.transpose(-1, -2) + t


def se3_orthonormalize(T: Tensor) -> Tensor:
    """The nearest rigid transform: rotation block replaced by its closest rotation (SVD).

    Long chains of float32 products let a pose's rotation drift off SO(3); ``se3_inverse``
    assumes an orthonormal rotation, so poses that are inverted repeatedly should be projected.

    Args:
        T: [..., 4, 4] homogeneous transforms.

    Returns:
        [..., 4, 4] rigid transforms with the same translation, dtype of the input.
    """
    U, _, Vh = torch.linalg.svd(T[..., :3, :3])
    d = torch.linalg.det(U @ Vh)
    ones = torch.ones_like(d)
    R = U @ torch.diag_embed(torch.stack([ones, ones, d], dim=-1)) @ Vh
    return se3_from_Rt(R, T[..., :3, 3])
