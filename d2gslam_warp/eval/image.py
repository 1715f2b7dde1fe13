"""Image metrics of rendered frames against their colour images: PSNR and masked SSIM.

Every function is differentiable, works on any device and accepts channel-last colour images,
floating point in ``[0, data_range]``: :func:`psnr` takes ``[H, W, C]`` or ``[B, H, W, C]``,
:func:`ssim_masked` one ``[H, W, C]`` image. The whole-image SSIM is :func:`d2gslam_warp.losses.ssim`.
"""

import torch
from torch import Tensor

from d2gslam_warp.losses import check_pair, ssim_map, to_nchw


def ssim_masked(a: Tensor, b: Tensor, mask: Tensor, window: int = 11, sigma: float = 1.5,
                data_range: float = 1.0) -> Tensor:
    """Mean SSIM over the pixels of ``mask`` [H, W] bool whose whole window lies in the image
    (the local SSIM of :func:`d2gslam_warp.losses.ssim_map` at those centres, all channels).

    Args:
        a, b: [H, W, C] floating-point images in ``[0, data_range]``, same shape.
        mask: [H, W] bool pixels to score.
        window, sigma, data_range: as in :func:`d2gslam_warp.losses.ssim_map`.

    Returns:
        Scalar tensor of the dtype of ``a``, dimensionless; NaN when no selected pixel is a window
        centre.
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
    check_pair(a, b)
    x, y = to_nchw(a), to_nchw(b)
    squared = (x - y) ** 2
    if mask is None:
        mse = squared.mean(dim=(1, 2, 3))
    else:
        weight = mask.to(squared.dtype).expand(squared.shape[0], *squared.shape[2:]).unsqueeze(1)
        mse = (squared * weight).sum(dim=(1, 2, 3)) / (weight.sum(dim=(1, 2, 3)) * squared.shape[1])
    return (10 * torch.log10(data_range**2 / mse)).mean()

