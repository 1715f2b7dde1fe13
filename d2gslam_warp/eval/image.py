"""Image and depth metrics that double as mapping losses: SSIM, PSNR and masked depth L1.

Every function is differentiable, works on any device and accepts either one image or a batch.
Colour images are channel-last: ``[H, W, C]`` or ``[B, H, W, C]``, floating point in
``[0, data_range]``. Depth maps are ``[H, W]`` or ``[B, H, W]`` in metres, 0 where unobserved.
"""

import torch
import torch.nn.functional as F
from torch import Tensor


def _to_nchw(image: Tensor) -> Tensor:
    """``[B, C, H, W]`` view of a channel-last ``[H, W, C]`` or ``[B, H, W, C]`` image."""
    if image.ndim == 3:
        image = image.unsqueeze(0)
    if image.ndim != 4:
        raise ValueError(f"expected an [H, W, C] or [B, H, W, C] image, got shape {tuple(image.shape)}")
    return image.permute(0, 3, 1, 2)


def _check_pair(a: Tensor, b: Tensor) -> None:
    """Raise ValueError unless ``a`` and ``b`` have the same shape."""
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
        images: [B, C, H, W].
        weights: [K] 1D window.

    Returns:
        [B, C, H - K + 1, W - K + 1] filtered images.
    """
    channels = images.shape[1]
    k = weights.shape[0]
    rows = weights.reshape(1, 1, 1, k).expand(channels, 1, 1, k)
    cols = weights.reshape(1, 1, k, 1).expand(channels, 1, k, 1)
    return F.conv2d(F.conv2d(images, rows, groups=channels), cols, groups=channels)


def ssim_map(a: Tensor, b: Tensor, window: int = 11, sigma: float = 1.5, data_range: float = 1.0) -> Tensor:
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
        single image); 1 where the images agree.
    """
    _check_pair(a, b)
    x, y = _to_nchw(a), _to_nchw(b)
    if min(x.shape[-2:]) < window:
        raise ValueError(f"images of {x.shape[-2]}x{x.shape[-1]} pixels are smaller than the {window}-pixel window")
    weights = gaussian_window(window, sigma, x.dtype, x.device)
    mu_x, mu_y = _blur_valid(x, weights), _blur_valid(y, weights)
    var_x = _blur_valid(x * x, weights) - mu_x * mu_x
    var_y = _blur_valid(y * y, weights) - mu_y * mu_y
    cov_xy = _blur_valid(x * y, weights) - mu_x * mu_y
    c1 = (0.01 * data_range) ** 2
    c2 = (0.03 * data_range) ** 2
    luminance = (2 * mu_x * mu_y + c1) / (mu_x * mu_x + mu_y * mu_y + c1)
    structure = (2 * cov_xy + c2) / (var_x + var_y + c2)
    return luminance * structure


def ssim(a: Tensor, b: Tensor, window: int = 11, sigma: float = 1.5, data_range: float = 1.0) -> Tensor:
    """Mean SSIM of two images or two batches; arguments as in :func:`ssim_map`.

    Returns:
        Scalar tensor, the mean of :func:`ssim_map` over images, channels and valid pixels
        (dimensionless, at most 1). ``1 - ssim`` serves as the structural part of a colour loss.
    """
    return ssim_map(a, b, window, sigma, data_range).mean()


def ssim_masked(a: Tensor, b: Tensor, mask: Tensor, window: int = 11, sigma: float = 1.5,
                data_range: float = 1.0) -> Tensor:
    """Mean SSIM over the pixels of ``mask`` [H, W] bool whose whole window lies in the image
    (the local SSIM of :func:`ssim_map` at those centres, all channels); a, b: [H, W, C].

    Returns:
        Scalar tensor; NaN when no selected pixel is a window centre.
    """
    local = ssim_map(a, b, window, sigma, data_range)[0]
    r = window // 2
    centres = mask[r:mask.shape[0] - r, r:mask.shape[1] - r]
    return local[:, centres].mean()


def psnr(a: Tensor, b: Tensor, data_range: float = 1.0, mask: Tensor | None = None) -> Tensor:
    """Peak signal-to-noise ratio ``10 log10(data_range^2 / MSE)``.

    Args:
        a, b: [H, W, C] or [B, H, W, C] floating-point images in ``[0, data_range]``, same shape.
        data_range: the dynamic range L of the pixel values.
        mask: optional [H, W] (or [B, H, W]) bool; the MSE runs over all channels of the selected
            pixels only.

    Returns:
        Scalar tensor in dB of the dtype of ``a``: the PSNR of the image, or for a batch the mean
        of the per-image PSNRs. ``inf`` for identical images, NaN for an image whose mask selects
        no pixel.
    """
    _check_pair(a, b)
    x, y = _to_nchw(a), _to_nchw(b)
    squared = (x - y) ** 2
    if mask is None:
        mse = squared.mean(dim=(1, 2, 3))
    else:
        weight = mask.to(squared.dtype).expand(squared.shape[0], *squared.shape[2:]).unsqueeze(1)
        mse = (squared * weight).sum(dim=(1, 2, 3)) / (weight.sum(dim=(1, 2, 3)) * squared.shape[1])
    return (10 * torch.log10(data_range**2 / mse)).mean()


def depth_l1(rendered: Tensor, observed: Tensor, mask: Tensor | None = None) -> Tensor:
    """Mean absolute depth error over the observed pixels.

    A pixel counts where ``observed > 0`` (so 0 and NaN readings are skipped) and, when given,
    ``mask`` is true; a batch is pooled over all its counted pixels.

    Args:
        rendered: [H, W] or [B, H, W] depth, metres.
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
