"""Training losses of mapping and tracking (paper Sec. 3.D, 3.E); the SSIM here also serves evaluation.

Colours are float32 [H, W, 3] in [0, 1], depths float32 [H, W] in metres with 0 where invalid.
Every loss is a differentiable scalar tensor on the device of its inputs.

* :func:`ssim` (and its local map :func:`ssim_map`): Gaussian-window SSIM, dimensionless, at most
  1; also takes a batch [B, H, W, C] and other value ranges.
* :func:`depth_l1`: mean absolute depth error over the pixels with valid observed depth, metres.
* :func:`color_loss`: the mapping colour loss ``(1 - w) L1 + w (1 - SSIM)``, in colour units.
* :func:`photometric_geometric_loss`: the tracking loss ``lambda_c |C - C_obs| + lambda_d |D - D_obs|``
  over valid, covered pixels.
"""

import torch
import torch.nn.functional as F
from torch import Tensor

from d2gslam_warp.observation import Observation
from d2gslam_warp.render.types import RenderOutput

SSIM_WINDOW = 11
"""Side of the SSIM window, pixels: every image the losses compare is at least this large."""


def to_nchw(image: Tensor) -> Tensor:
    """``[B, C, H, W]`` view of a channel-last ``[H, W, C]`` or ``[B, H, W, C]`` image (B = 1 for a
    single image), same dtype and values."""
    if image.ndim == 3:
        image = image.unsqueeze(0)
    if image.ndim != 4:
        raise ValueError(f"expected an [H, W, C] or [B, H, W, C] image, got shape {tuple(image.shape)}")
    return image.permute(0, 3, 1, 2)


def check_pair(a: Tensor, b: Tensor) -> None:
    """Raise ValueError unless the images ``a`` and ``b`` (tensors of any shape) have the same shape."""
    if a.shape != b.shape:
        raise ValueError(f"images differ in shape: {tuple(a.shape)} and {tuple(b.shape)}")


def gaussian_window(window: int, sigma: float, dtype: torch.dtype, device: torch.device) -> Tensor:
    """Normalised 1D Gaussian.

    Args:
        window: number of taps, centred at ``(window - 1) / 2``.
        sigma: standard deviation in pixels.

    Returns:
        [window] weights summing to 1, of ``dtype`` on ``device``.
    """
    x = torch.arange(window, dtype=dtype, device=device) - (window - 1) / 2
    weights = torch.exp(-0.5 * (x / sigma) ** 2)
    return weights / weights.sum()


def _blur_valid(images: Tensor, weights: Tensor) -> Tensor:
    """Per-channel separable Gaussian filter without padding.

    Args:
        images: [B, C, H, W] floating point.
        weights: [K] 1D window of the dtype of ``images``.

    Returns:
        [B, C, H - K + 1, W - K + 1] filtered images, dtype of ``images``.
    """
    channels = images.shape[1]
    k = weights.shape[0]
    rows = weights.reshape(1, 1, 1, k).expand(channels, 1, 1, k)
    cols = weights.reshape(1, 1, k, 1).expand(channels, 1, k, 1)
    return F.conv2d(F.conv2d(images, rows, groups=channels), cols, groups=channels)


def ssim_map(a: Tensor, b: Tensor, window: int = SSIM_WINDOW, sigma: float = 1.5, data_range: float = 1.0) -> Tensor:
    """Local SSIM (Wang et al. 2004) over the valid (unpadded) region, channel by channel.

    Local means, variances and the covariance come from a Gaussian window; the stabilisers are
    ``C1 = (0.01 data_range)^2`` and ``C2 = (0.03 data_range)^2``.

    Args:
        a, b: [H, W, C] or [B, H, W, C] floating-point images in ``[0, data_range]``, same shape,
            with H and W at least ``window``.
        window: side of the Gaussian window in pixels.
        sigma: standard deviation of the window in pixels.
        data_range: the dynamic range L of the pixel values (1 for [0, 1] images, 255 for 8-bit).

    Returns:
        [B, C, H - window + 1, W - window + 1] SSIM values of the dtype of ``a`` (B = 1 for a
        single image), dimensionless; 1 where the images agree.
    """
    check_pair(a, b)
    x, y = to_nchw(a), to_nchw(b)
    if min(x.shape[-2:]) < window:
        raise ValueError(f"images of {x.shape[-2]}x{x.shape[-1]} pixels are smaller than the {window}-pixel window")
    weights = gaussian_window(window, sigma, x.dtype, x.device)
    # the five local moments in one filtering pass over [B, 5C, H, W]: on an H100 the SSIM of a
    # 640x480 image and its gradient took 1.4 ms against 1.9 ms with five passes (and on two CPU
    # cores 1.0 against 2.4 ms at 64x48)
    moments = _blur_valid(torch.cat([x, y, x * x, y * y, x * y], dim=1), weights).chunk(5, dim=1)
    mu_x, mu_y = moments[0], moments[1]
    var_x = moments[2] - mu_x * mu_x
    var_y = moments[3] - mu_y * mu_y
    cov_xy = moments[4] - mu_x * mu_y
    c1 = (0.01 * data_range) ** 2
    c2 = (0.03 * data_range) ** 2
    luminance = (2 * mu_x * mu_y + c1) / (mu_x * mu_x + mu_y * mu_y + c1)
    structure = (2 * cov_xy + c2) / (var_x + var_y + c2)
    return luminance * structure


def ssim(a: Tensor, b: Tensor, window: int = SSIM_WINDOW, sigma: float = 1.5, data_range: float = 1.0) -> Tensor:
    """Mean SSIM of two images or two batches; arguments as in :func:`ssim_map`.

    Returns:
        Scalar tensor of the dtype of ``a``, the mean of :func:`ssim_map` over images, channels
        and valid pixels (dimensionless, at most 1).
    """
    return ssim_map(a, b, window, sigma, data_range).mean()


def depth_l1(rendered: Tensor, observed: Tensor, mask: Tensor | None = None) -> Tensor:
    """Mean absolute depth error over the observed pixels.

    A pixel counts where ``observed > 0`` (so 0 and NaN readings are skipped) and, when given,
    ``mask`` is true; a batch is pooled over all its counted pixels.

    Args:
        rendered: [H, W] or [B, H, W] floating-point depth, metres.
        observed: same shape, measured depth, metres; 0 where there is no reading.
        mask: optional bool of the same shape or broadcastable to it (e.g. [H, W] for a batch).

    Returns:
        Scalar tensor, metres, of the dtype of ``rendered``; 0 when no pixel counts.
    """
    if rendered.shape != observed.shape:
        raise ValueError(f"depth maps differ in shape: {tuple(rendered.shape)} and {tuple(observed.shape)}")
    valid = observed > 0
    if mask is not None:
        valid = valid & mask
    observed = torch.where(valid, observed, torch.zeros_like(observed))
    error = torch.where(valid, (rendered - observed).abs(), torch.zeros_like(rendered))
    return error.sum() / valid.sum().clamp(min=1)


def color_loss(color: Tensor, target: Tensor, ssim_weight: float) -> Tensor:
    """Mapping colour loss ``L_c = (1 - w) L1 + w (1 - SSIM)``, w = ``ssim_weight`` in [0, 1].

    Args:
        color: [H, W, 3] float32 rendered colour in [0, 1].
        target: [H, W, 3] float32 observed colour in [0, 1].
        ssim_weight: w, the weight of the structural term.

    Returns:
        Scalar float32 tensor in colour units: L1 is the mean absolute difference over all pixels
        and channels, SSIM the :func:`ssim` with its default window.
    """
    return (1.0 - ssim_weight) * (color - target).abs().mean() + ssim_weight * (1.0 - ssim(color, target))


def photometric_geometric_loss(obs: Observation, out: RenderOutput, min_alpha: float, lambda_color: float,
                               lambda_depth: float, mask: Tensor | None = None) -> tuple[Tensor, int]:
    """Tracking loss ``lambda_c |C - C_obs| + lambda_d |D - D_obs|`` and the number of pixels used.

    Both terms are means over the pixels used: those with observed depth > 0, a rendered alpha
    (detached) above ``min_alpha`` and, when given, in ``mask``. The colour term sums the absolute
    error over the 3 channels of a pixel; ``D`` is the expected depth of the render.

    Args:
        obs: the observed frame: ``rgb`` [H, W, 3] float32 in [0, 1], ``depth`` [H, W] float32 metres.
        out: the render at the pose being evaluated: ``color`` [H, W, 3], ``alpha`` [H, W].
        min_alpha: pixels with a smaller rendered alpha are left out.
        lambda_color: weight of the colour term, per colour unit.
        lambda_depth: weight of the depth term, per metre.
        mask: optional [H, W] bool pixels allowed in the loss (e.g. static pixels).

    Returns:
        (scalar float32 loss tensor, pixels used); with no pixel used, a zero still attached to
        ``out.color``'s graph and 0.
    """
    use = (obs.depth > 0) & (out.alpha.detach() > min_alpha)
    if mask is not None:
        use &= mask
    n = int(use.sum())
    if n == 0:
        return out.color.sum() * 0.0, 0
    l_color = (out.color - obs.rgb).abs().sum(dim=-1)[use].mean()
    l_depth = (out.expected_depth() - obs.depth).abs()[use].mean()
    return lambda_color * l_color + lambda_depth * l_depth, n
