"""Inputs and outputs of the Gaussian renderer, and the maths every implementation follows.

Conventions (shared by the Warp rasteriser and the dense torch reference, which take the numbers
below from ``kernels/raster/constants.py``):

* World-to-camera pose ``T_cw`` [4, 4]; camera frame x right, y down, z forward; the depth of a
  Gaussian is the camera-frame z of its (sliced) mean.
* Pixels: pixel (u, v) = (column, row) has its centre at integer coordinates; image H x W.
* Quaternions are (w, x, y, z) and need not be unit: they are normalised inside.
* Static Gaussian i: mean ``mu`` [3] (world, metres), covariance ``R S S^T R^T`` with
  ``R = R(q)`` and ``S = diag(exp(log_scales))`` (metres), opacity ``sigmoid(opacity_logit)``,
  colour [3] used as is (no activation, no view dependence).
* Dynamic (4D) Gaussian j: mean ``(x, y, z, t)`` (metres, seconds), ``S4 = diag(exp(log_scales))``
  over (x, y, z, t), and a 4D rotation given by a pair of quaternions (``rotors_left`` l,
  ``rotors_right`` r). A 4-vector ``v = (x, y, z, t)`` is identified with the quaternion
  ``t + x i + y j + z k`` (t is the real part) and rotated as ``R4 v = l v r`` (Hamilton products
  of the normalised l and r). With ``r = conj(l)`` this is the 3D rotation of (x, y, z) by l that
  keeps t. ``Sigma4 = R4 S4 S4^T R4^T = [[A, b], [b^T, c]]`` (A 3x3 over xyz, c over t).
  Sliced at time ``t``: mean ``mu_xyz + (t - mu_t) b / c``, covariance ``A - b b^T / c`` and
  opacity ``sigmoid(opacity_logit) * exp(-0.5 (t - mu_t)^2 / c)``, and 0 at times before the
  Gaussian's birth time (``births``, when given).
* Projection (EWA): ``p = R_cw mu + t_cw``; Gaussians with ``p_z < near`` are culled. Mean in
  pixels ``(fx p_x / p_z + cx, fy p_y / p_z + cy)``. Jacobian
  ``J = [[fx / z, 0, -fx x' / z], [0, fy / z, -fy y' / z]]`` with ``x' = clamp(p_x / p_z,
  -(cx + 0.15 W) / fx, (1.15 W - cx) / fx)`` (likewise y' with fy, cy, H), ``z = p_z``.
  ``Sigma2 = J R_cw Sigma3 R_cw^T J^T + 0.3 I`` (low-pass, pixels^2); culled if
  ``det(Sigma2) <= 0``. Conic = ``Sigma2^{-1}`` stored as (a, b, c) for [[a, b], [b, c]].
* Footprint: with ``lambda_max`` the larger eigenvalue of Sigma2 and ``o`` the opacity, a Gaussian
  with ``o < 1/255`` is culled, and otherwise reaches pixels within the square of half-size
  ``ceil(sqrt(2 lambda_max ln(255 o)))`` around its mean. Outside that square its alpha is below
  1/255 and it contributes nothing, so tiling never changes the image.
* Compositing, per pixel centre ``x`` over Gaussians sorted by increasing depth: ``d = mean - x``,
  ``power = -0.5 (a d_x^2 + c d_y^2) - b d_x d_y``; skip if ``power > 0``;
  ``alpha = min(0.99, o exp(power))``; skip if ``alpha < 1/255``; with T the transmittance so far
  (1 at the start), stop at the first Gaussian for which ``T (1 - alpha) < 1e-4`` (it is not
  composited); else ``color += alpha T colour_i``, ``depth += alpha T depth_i``,
  ``T *= 1 - alpha``. Outputs: ``color + T background``, ``depth`` (alpha-weighted, not divided by
  the alpha: divide by alpha for the expected depth of the visible surface), ``alpha = 1 - T``.
* Hybrid rendering: the static set and the sliced dynamic set are sorted together by depth.
"""

from dataclasses import dataclass, fields, replace

import torch
from torch import Tensor

from d2gslam_warp.geometry.camera import Intrinsics


@dataclass
class Camera:
    """A pinhole camera and its pose.

    Attributes:
        T_cw: [4, 4] float32 world-to-camera transform; may require grad.
        intrinsics: focal lengths and principal point in pixels (pixel centres at integers), image
            size in pixels, and near plane in metres (Gaussians with camera depth below it are culled).
    """

    T_cw: Tensor
    intrinsics: Intrinsics


@dataclass
class StaticGaussians:
    """Static 3D Gaussians, raw (pre-activation) parameters; all float32 on one device.

    Attributes:
        means: [N, 3] world positions, metres.
        log_scales: [N, 3] log of the standard deviations along the Gaussian's own axes, log-metres.
        quats: [N, 4] rotations (w, x, y, z), any non-zero norm.
        opacity_logits: [N] opacity = sigmoid(logit).
        colors: [N, 3] RGB, composited as is.
    """

    means: Tensor
    log_scales: Tensor
    quats: Tensor
    opacity_logits: Tensor
    colors: Tensor

    def __len__(self) -> int:
        return self.means.shape[0]


@dataclass
class DynamicGaussians:
    """Dynamic 4D Gaussians, raw parameters; all float32 on one device.

    Attributes:
        means: [M, 4] (x, y, z) world metres and t seconds.
        log_scales: [M, 4] log standard deviations over (x, y, z, t) of the unrotated Gaussian.
        rotors_left: [M, 4] left quaternions l (w, x, y, z) of the 4D rotation ``v -> l v r``.
        rotors_right: [M, 4] right quaternions r (w, x, y, z).
        opacity_logits: [M] peak opacity = sigmoid(logit).
        colors: [M, 3] RGB, composited as is.
        births: [M] the earliest time each is drawn, seconds (-inf: at every time); None: every
            Gaussian at every time.
    """

    means: Tensor
    log_scales: Tensor
    rotors_left: Tensor
    rotors_right: Tensor
    opacity_logits: Tensor
    colors: Tensor
    births: Tensor | None = None

    def __len__(self) -> int:
        return self.means.shape[0]


@dataclass
class RenderOutput:
    """What the renderer returns; every tensor float32 and differentiable.

    Attributes:
        color: [H, W, 3] composited RGB including the background.
        depth: [H, W] alpha-weighted depth, metres (sum of alpha_i T_i depth_i).
        alpha: [H, W] accumulated opacity 1 - T.
        fits: [] bool on the device, whether every (tile, Gaussian) pair fitted the render's
            :class:`~d2gslam_warp.render.pairs.PairBuffer` (None: rendered without one, always complete).
    """

    color: Tensor
    depth: Tensor
    alpha: Tensor
    fits: Tensor | None = None

    def expected_depth(self) -> Tensor:
        """[H, W] depth of the visible surface, metres (see :func:`expected_depth`)."""
        return expected_depth(self.depth, self.alpha)


def expected_depth(depth: Tensor, alpha: Tensor) -> Tensor:
    """[H, W] alpha-weighted depth [H, W] divided by alpha [H, W] (floored at 1e-6): the mean depth of
    what a pixel sees, metres."""
    return depth / alpha.clamp(min=1e-6)


def detached(gaussians: StaticGaussians | DynamicGaussians) -> StaticGaussians | DynamicGaussians:
    """The same Gaussians with every tensor detached from autograd (a map held fixed)."""
    return replace(gaussians, **{f.name: getattr(gaussians, f.name).detach() for f in fields(gaussians)
                                 if getattr(gaussians, f.name) is not None})


def as_background(background, device: torch.device) -> Tensor:
    """[3] float32 background colour on ``device`` from a sequence of three numbers or a tensor;
    the numbers are written on the device (no host-to-device copy, which would sync)."""
    if isinstance(background, Tensor):
        return background.to(device=device, dtype=torch.float32).reshape(3)
    values = [float(c) for c in background]
    if len(values) != 3:
        raise ValueError(f"background: expected three numbers (RGB), got {len(values)}")
    out = torch.full((3,), values[0], dtype=torch.float32, device=device)
    for i, value in enumerate(values[1:], start=1):
        if value != values[0]:
            out[i] = value
    return out
