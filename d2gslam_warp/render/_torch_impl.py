"""Dense pure-torch reference renderer: the oracle the Warp tile rasteriser is tested against.

It implements the maths in the docstring of :mod:`d2gslam_warp.render.types` ("the spec")
literally and densely: every remaining Gaussian is evaluated at every pixel centre, ``O(K H W)``
time and memory (several [K, H, W] intermediates: meant for small test scenes), no tiles and no
footprint test. Every function is dtype-generic (float32 by
default, float64 for finite-difference checks) and differentiable with torch autograd w.r.t.
every Gaussian parameter and ``camera.T_cw``.

Where a formula is undefined for culled or skipped Gaussians (division by a zero depth, the
exponential of a positive power, the inverse of a singular covariance), it is evaluated on a safe
substitute value and the result masked afterwards, so that masked entries get zero, never NaN,
gradients.
"""

import torch
from torch import Tensor

from d2gslam_warp.geometry.camera import pixel_grid
from d2gslam_warp.geometry.rotation import quat_to_matrix
from d2gslam_warp.geometry.se3 import skew
from d2gslam_warp.kernels.raster.constants import ALPHA_MAX, ALPHA_MIN, CLAMP_MARGIN, LOW_PASS, T_MIN
from d2gslam_warp.render.types import Camera, DynamicGaussians, RenderOutput, StaticGaussians

# (x, y, z, t) coordinate k of a 4-vector is (w, x, y, z) quaternion component _XYZT_FROM_WXYZ[k].
_XYZT_FROM_WXYZ = (1, 2, 3, 0)


def quat_to_rotmat(q: Tensor) -> Tensor:
    """Rotation matrices of quaternions (spec: "quaternions are (w, x, y, z) ... normalised inside").

    Args:
        q: [..., 4] quaternions (w, x, y, z), any non-zero norm, floating dtype.

    Returns:
        [..., 3, 3] rotation matrices acting on column vectors, dtype of ``q``.
    """
    return quat_to_matrix(q)


def _scaled_covariances(R: Tensor, log_scales: Tensor) -> Tensor:
    """Covariances ``R S S^T R^T`` with ``S = diag(exp(log_scales))``, in any dimension n.

    Args:
        R: [K, n, n] rotations from the Gaussians' own axes to the target frame.
        log_scales: [K, n] log standard deviations along the own axes (log of the length unit).

    Returns:
        [K, n, n] symmetric covariances in the target frame (length unit squared), dtype of ``R``.
    """
    variances = torch.exp(2.0 * log_scales)
    return (R * variances[:, None, :]) @ R.transpose(-1, -2)


def static_covariances(log_scales: Tensor, quats: Tensor) -> Tensor:
    """World-frame covariances ``R S S^T R^T`` of static Gaussians (spec: "Static Gaussian i").

    Args:
        log_scales: [N, 3] log standard deviations along the Gaussian's own axes, log-metres.
        quats: [N, 4] rotations (w, x, y, z) from the Gaussian's axes to the world, any norm.

    Returns:
        [N, 3, 3] symmetric covariances in the world frame, metres^2, dtype of the inputs.
    """
    return _scaled_covariances(quat_to_rotmat(quats), log_scales)


def _product_matrices(q: Tensor) -> tuple[Tensor, Tensor]:
    """Matrices of Hamilton products with q on the left and on the right, in (w, x, y, z) coordinates.

    With ``q = (w, v)``: ``q p = (w p_w - v.p_v, p_w v + (w I + [v]x) p_v)`` and
    ``p q = (w p_w - v.p_v, p_w v + (w I - [v]x) p_v)``, ``[v]x`` the cross-product matrix.

    Args:
        q: [..., 4] quaternions (w, x, y, z).

    Returns:
        ``(L, Rm)``: [..., 4, 4] each, ``L @ p == q * p`` and ``Rm @ p == p * q``, dtype of ``q``.
    """
    w, v = q[..., :1], q[..., 1:]
    top = torch.cat([w, -v], dim=-1)[..., None, :]  # [..., 1, 4]
    diagonal = w[..., None] * torch.eye(3, dtype=q.dtype, device=q.device)
    cross = skew(v)
    left = torch.cat([v[..., :, None], diagonal + cross], dim=-1)  # [..., 3, 4]
    right = torch.cat([v[..., :, None], diagonal - cross], dim=-1)
    return torch.cat([top, left], dim=-2), torch.cat([top, right], dim=-2)


def rotor_matrices(left: Tensor, right: Tensor) -> Tensor:
    """4D rotations ``v -> l v r`` of (x, y, z, t) vectors (spec: "Dynamic (4D) Gaussian j").

    The 4-vector ``(x, y, z, t)`` is the quaternion ``t + x i + y j + z k``; ``l`` and ``r`` are
    normalised first, so the result is orthogonal with determinant +1. With ``r = conj(l)`` it is
    ``blockdiag(R(l), 1)``.

    Args:
        left: [M, 4] left quaternions l (w, x, y, z), any non-zero norm.
        right: [M, 4] right quaternions r (w, x, y, z), any non-zero norm.

    Returns:
        [M, 4, 4] rotation matrices acting on column vectors ordered (x, y, z, t), dtype of the
        inputs.
    """
    left = left / torch.linalg.norm(left, dim=-1, keepdim=True)
    right = right / torch.linalg.norm(right, dim=-1, keepdim=True)
    # l v r = L(l) Rm(r) v in (w, x, y, z) coordinates (the two products commute by associativity).
    left_matrix, _ = _product_matrices(left)
    _, right_matrix = _product_matrices(right)
    in_wxyz = left_matrix @ right_matrix
    order = list(_XYZT_FROM_WXYZ)
    return in_wxyz[..., order, :][..., :, order]


def slice_dynamic(gaussians: DynamicGaussians, time: float) -> tuple[Tensor, Tensor, Tensor]:
    """3D Gaussians of 4D Gaussians conditioned on a time (spec: "Sliced at time t").

    With ``Sigma4 = R4 S4 S4^T R4^T = [[A, b], [b^T, c]]`` over (x, y, z | t): mean
    ``mu_xyz + (t - mu_t) b / c``, covariance ``A - b b^T / c`` and opacity
    ``sigmoid(logit) exp(-0.5 (t - mu_t)^2 / c)``, 0 before the Gaussian's birth time.

    Args:
        gaussians: M dynamic Gaussians (world frame, metres and seconds).
        time: the slicing time, seconds.

    Returns:
        ``(means, covs, opacities)``: [M, 3] world means in metres, [M, 3, 3] world covariances in
        metres^2 and [M] opacities in [0, 1], dtype of the Gaussians' parameters.
    """
    R4 = rotor_matrices(gaussians.rotors_left, gaussians.rotors_right)
    sigma4 = _scaled_covariances(R4, gaussians.log_scales)
    A = sigma4[:, :3, :3]
    b = sigma4[:, :3, 3]
    c = sigma4[:, 3, 3]
    dt = time - gaussians.means[:, 3]
    means = gaussians.means[:, :3] + (dt / c)[:, None] * b
    covs = A - b[:, :, None] * b[:, None, :] / c[:, None, None]
    opacities = torch.sigmoid(gaussians.opacity_logits) * torch.exp(-0.5 * dt * dt / c)
    if gaussians.births is not None:
        opacities = opacities * (gaussians.births <= time).to(opacities.dtype)
    return means, covs, opacities


def _jacobian_clamp_limits(focal: float, centre: float, size: int) -> tuple[float, float]:
    """Range of the normalised coordinate ``p_x / p_z`` used in the EWA Jacobian (spec: "Projection").

    Args:
        focal: focal length along the axis, pixels.
        centre: principal point along the axis, pixels.
        size: image size along the axis, pixels.

    Returns:
        ``(low, high)`` = ``(-(centre + m size) / focal, ((1 + m) size - centre) / focal)`` with
        ``m = CLAMP_MARGIN`` (0.15), unitless.
    """
    return -(centre + CLAMP_MARGIN * size) / focal, ((1.0 + CLAMP_MARGIN) * size - centre) / focal


def _footprint_radii(cov2d: Tensor, opacities: Tensor, valid: Tensor) -> Tensor:
    """Half-sizes ``ceil(sqrt(2 lambda_max ln(255 o)))`` of the footprint squares (spec: "Footprint").

    Not differentiable (integer result).

    Args:
        cov2d: [K, 2, 2] image covariances, pixels^2.
        opacities: [K] opacities in [0, 1].
        valid: [K] bool, False for culled Gaussians.

    Returns:
        [K] int32 half-sizes in pixels, 0 where ``valid`` is False.
    """
    with torch.no_grad():
        a, b, c = cov2d[:, 0, 0], cov2d[:, 0, 1], cov2d[:, 1, 1]
        mid = 0.5 * (a + c)
        lambda_max = mid + torch.sqrt(torch.clamp(mid * mid - (a * c - b * b), min=0.0))
        log_ratio = torch.log(torch.clamp(opacities / ALPHA_MIN, min=1.0))
        radii = torch.ceil(torch.sqrt(torch.clamp(2.0 * lambda_max * log_ratio, min=0.0)))
        return torch.where(valid, radii, torch.zeros_like(radii)).to(torch.int32)


def project_gaussians(means: Tensor, covs: Tensor, opacities: Tensor, camera: Camera) -> dict[str, Tensor]:
    """EWA projection of 3D Gaussians into the image (spec: "Projection (EWA)" and "Footprint").

    Culled (``valid`` False): camera depth ``p_z < near``, ``det(Sigma2) <= 0`` or opacity
    ``< 1/255``. Culled entries of the float outputs hold finite placeholder values with zero
    gradients; callers must drop them.

    Args:
        means: [K, 3] world means, metres, floating dtype.
        covs: [K, 3, 3] world covariances, metres^2.
        opacities: [K] opacities in [0, 1].
        camera: pinhole camera; ``camera.T_cw`` ([4, 4] world-to-camera, x right, y down,
            z forward) is cast to the dtype of ``means``.

    Returns:
        dict with ``means2d`` [K, 2] (u, v) pixels, ``conics`` [K, 3] (a, b, c) of the inverse
        image covariance [[a, b], [b, c]] in 1/pixels^2, ``depths`` [K] camera z in metres,
        ``radii`` [K] int32 footprint half-sizes in pixels (0 when culled) and ``valid`` [K] bool.
        Float outputs have the dtype of ``means``.
    """
    k = camera.intrinsics
    T_cw = camera.T_cw.to(dtype=means.dtype, device=means.device)
    R_cw, t_cw = T_cw[:3, :3], T_cw[:3, 3]
    p = means @ R_cw.transpose(0, 1) + t_cw
    depths = p[:, 2]
    in_front = depths >= k.near
    # A culled Gaussian may have z == 0 or z < 0: divide by a safe depth instead.
    z = torch.where(in_front, depths, torch.ones_like(depths))
    x_n, y_n = p[:, 0] / z, p[:, 1] / z
    means2d = torch.stack([k.fx * x_n + k.cx, k.fy * y_n + k.cy], dim=-1)

    x_c = torch.clamp(x_n, *_jacobian_clamp_limits(k.fx, k.cx, k.width))
    y_c = torch.clamp(y_n, *_jacobian_clamp_limits(k.fy, k.cy, k.height))
    zero = torch.zeros_like(z)
    J = torch.stack([
        k.fx / z, zero, -k.fx * x_c / z,
        zero, k.fy / z, -k.fy * y_c / z,
    ], dim=-1).reshape(-1, 2, 3)
    cov_cam = R_cw @ covs @ R_cw.transpose(0, 1)
    cov2d = J @ cov_cam @ J.transpose(-1, -2) + LOW_PASS * torch.eye(2, dtype=means.dtype, device=means.device)

    a, b, c = cov2d[:, 0, 0], cov2d[:, 0, 1], cov2d[:, 1, 1]
    det = a * c - b * b
    valid = in_front & (det > 0) & (opacities >= ALPHA_MIN)
    safe_det = torch.where(valid, det, torch.ones_like(det))
    conics = torch.stack([c / safe_det, -b / safe_det, a / safe_det], dim=-1)
    return {
        "means2d": means2d,
        "conics": conics,
        "depths": depths,
        "radii": _footprint_radii(cov2d, opacities, valid),
        "valid": valid,
    }


def _scene_gaussians(camera: Camera, static: StaticGaussians | None, dynamic: DynamicGaussians | None,
                     time: float) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Static and sliced dynamic Gaussians as one set (spec: "Hybrid rendering"), static first.

    Args:
        camera: its ``T_cw`` gives the dtype and device of the empty result when both sets are None.
        static: N static Gaussians or None.
        dynamic: M dynamic Gaussians or None.
        time: slicing time of the dynamic set, seconds.

    Returns:
        ``(means, covs, opacities, colors)``: [K, 3] world metres, [K, 3, 3] metres^2, [K] in
        [0, 1] and [K, 3] RGB with ``K = N + M``; dtype of the Gaussians' parameters.
    """
    parts = []
    if static is not None:
        parts.append((static.means, static_covariances(static.log_scales, static.quats),
                      torch.sigmoid(static.opacity_logits), static.colors))
    if dynamic is not None:
        parts.append((*slice_dynamic(dynamic, time), dynamic.colors))
    if not parts:
        like = {"dtype": camera.T_cw.dtype, "device": camera.T_cw.device}
        return (torch.zeros(0, 3, **like), torch.zeros(0, 3, 3, **like), torch.zeros(0, **like),
                torch.zeros(0, 3, **like))
    return tuple(torch.cat(columns, dim=0) for columns in zip(*parts))


def _pixel_alphas(means2d: Tensor, conics: Tensor, opacities: Tensor, height: int, width: int) -> Tensor:
    """Alpha of every Gaussian at every pixel centre, with the skip rules (spec: "Compositing").

    ``power = -0.5 (a d_x^2 + c d_y^2) - b d_x d_y`` with ``d = mean - x``; alpha is 0 where
    ``power > 0``, else ``min(0.99, o exp(power))``, then 0 where below 1/255.

    Args:
        means2d: [K, 2] image means (u, v), pixels.
        conics: [K, 3] (a, b, c) inverse image covariances, 1/pixels^2.
        opacities: [K] opacities in [0, 1].
        height: image rows H.
        width: image columns W.

    Returns:
        [K, H, W] alphas in [0, 0.99], dtype of ``means2d``.
    """
    grid = pixel_grid(height, width, means2d.dtype, means2d.device)  # [H, W, 2] = (u, v)
    d = means2d[:, None, None, :] - grid[None]  # [K, H, W, 2]
    dx, dy = d[..., 0], d[..., 1]
    a, b, c = (conics[:, k, None, None] for k in range(3))
    power = -0.5 * (a * dx * dx + c * dy * dy) - b * dx * dy
    positive = power > 0
    # exp of a positive power may overflow; evaluate it at 0 there and mask.
    safe_power = torch.where(positive, torch.zeros_like(power), power)
    alpha = torch.clamp(opacities[:, None, None] * torch.exp(safe_power), max=ALPHA_MAX)
    skipped = positive | (alpha < ALPHA_MIN)
    return torch.where(skipped, torch.zeros_like(alpha), alpha)


def _exclusive_cumprod(x: Tensor) -> Tensor:
    """Products of all earlier entries along dim 0 (1 for the first).

    Args:
        x: [K, ...] factors.

    Returns:
        [K, ...] ``out[k] = prod_{j < k} x[j]``, dtype of ``x``.
    """
    ones = torch.ones_like(x[:1])
    return torch.cat([ones, torch.cumprod(x, dim=0)[:-1]], dim=0)


def _composite_weights(alphas: Tensor) -> tuple[Tensor, Tensor]:
    """Front-to-back blending weights with the early stop (spec: "Compositing").

    The first Gaussian whose inclusive transmittance ``T (1 - alpha)`` falls below 1e-4 and every
    Gaussian after it get alpha 0. Skipped Gaussians (alpha 0) never trigger the stop, because the
    transmittance of composited ones stays at or above 1e-4.

    Args:
        alphas: [K, H, W] alphas in [0, 0.99] of depth-sorted Gaussians (nearest first).

    Returns:
        ``(weights, transmittance)``: [K, H, W] ``alpha_k T_k`` and [H, W] the final T.
    """
    inclusive = torch.cumprod(1.0 - alphas, dim=0)
    stopped = torch.cumsum((inclusive < T_MIN).to(torch.int32), dim=0) > 0
    alphas = torch.where(stopped, torch.zeros_like(alphas), alphas)
    before = _exclusive_cumprod(1.0 - alphas)
    transmittance = torch.prod(1.0 - alphas, dim=0)
    return alphas * before, transmittance


def render_reference(camera: Camera, static: StaticGaussians | None = None, dynamic: DynamicGaussians | None = None,
                     time: float = 0.0, background=(0.0, 0.0, 0.0)) -> RenderOutput:
    """Render static and dynamic Gaussians densely (every Gaussian at every pixel).

    Static opacities are ``sigmoid(logit)``; dynamic Gaussians are sliced at ``time``. Culled
    Gaussians are dropped, the rest sorted by increasing camera depth (stable: on equal depths,
    static before dynamic and input order within a set), and composited per the spec. Either set
    may be None or empty; with no Gaussian left the image is the background with zero depth and
    alpha.

    Args:
        camera: pinhole camera; ``T_cw`` [4, 4] world-to-camera (x right, y down, z forward).
        static: static Gaussians or None.
        dynamic: dynamic Gaussians or None.
        time: time at which the dynamic Gaussians are sliced, seconds.
        background: 3 RGB values (sequence or tensor) added with weight T.

    Returns:
        RenderOutput with color [H, W, 3], depth [H, W] (alpha-weighted camera z, metres) and
        alpha [H, W], in the dtype of the Gaussians (of ``T_cw`` when there are none).
    """
    means, covs, opacities, colors = _scene_gaussians(camera, static, dynamic, time)
    projected = project_gaussians(means, covs, opacities, camera)
    keep = projected["valid"]
    depths = projected["depths"][keep]
    order = torch.sort(depths, stable=True).indices
    alphas = _pixel_alphas(projected["means2d"][keep][order], projected["conics"][keep][order],
                           opacities[keep][order], camera.intrinsics.height, camera.intrinsics.width)
    weights, transmittance = _composite_weights(alphas)

    bg = torch.as_tensor(background, dtype=means.dtype, device=means.device).reshape(3)
    color = torch.einsum("khw,kc->hwc", weights, colors[keep][order]) + transmittance[..., None] * bg
    depth = torch.einsum("khw,k->hw", weights, depths[order])
    return RenderOutput(color=color, depth=depth, alpha=1.0 - transmittance)
