"""Separable valid-mode filtering of images, differentiable: what the SSIM of ``losses.py`` filters with.

:func:`blur_valid` runs, on CUDA, two 1D passes (columns, then rows) of the Warp kernels of
``kernels/blur.py``, each one launch forward and one backward (a gather, no atomics): cuDNN's
grouped convolutions took about 2 ms of every mapping step at 640x480 on an H200 (ten calls,
five moments of three channels). Elsewhere it runs :func:`blur_valid_reference`, torch's grouped
convolutions, which on the CPU are about ten times faster than the same Warp kernels (one thread
per output value): 1 against 10 ms forward and backward for the SSIM of a 64x48 image on two
cores. The tests compare the kernels, on the CPU as well, with the reference.
"""

import torch
import torch.nn.functional as F
from torch import Tensor

from d2gslam_warp.kernels import blur
from d2gslam_warp.warp_interop import launch


def _correlate(planes: Tensor, weights: Tensor, axis: int) -> Tensor:
    """[P, H, W] planes correlated with ``weights`` [K] along ``axis`` (1: y, 2: x), valid part."""
    shape = list(planes.shape)
    shape[axis] -= weights.shape[0] - 1
    out = planes.new_empty(shape)
    launch(blur.correlate_valid_kernel, tuple(shape), planes.device, images=planes, weights=weights, axis=axis,
           out=out)
    return out


def _correlate_transpose(grad_out: Tensor, weights: Tensor, axis: int) -> Tensor:
    """The gradient of :func:`_correlate`'s input from its output's gradient ``grad_out``."""
    shape = list(grad_out.shape)
    shape[axis] += weights.shape[0] - 1
    grad_in = grad_out.new_empty(shape)
    launch(blur.correlate_valid_transpose_kernel, tuple(shape), grad_out.device, grad_out=grad_out,
           weights=weights, axis=axis, grad_in=grad_in)
    return grad_in


class _SeparableBlur(torch.autograd.Function):
    """planes [P, H, W], weights [K] (not differentiated) -> [P, H - K + 1, W - K + 1]."""

    @staticmethod
    def forward(ctx, planes, weights):
        ctx.save_for_backward(weights)
        return _correlate(_correlate(planes, weights, 1), weights, 2)

    @staticmethod
    def backward(ctx, grad):
        (weights,) = ctx.saved_tensors
        return _correlate_transpose(_correlate_transpose(grad.contiguous(), weights, 2), weights, 1), None


def check_blur_inputs(images: Tensor, weights: Tensor) -> None:
    """Raise ValueError unless ``images`` is [B, C, H, W] and ``weights`` [K] of its dtype and
    device, with H and W at least K."""
    if images.dim() != 4 or weights.dim() != 1:
        raise ValueError(f"expected [B, C, H, W] images and a [K] window, got {tuple(images.shape)} and "
                         f"{tuple(weights.shape)}")
    if weights.dtype != images.dtype or weights.device != images.device:
        raise ValueError(f"window ({weights.dtype} on {weights.device}) and images ({images.dtype} on "
                         f"{images.device}) differ in dtype or device")
    if min(images.shape[-2:]) < weights.shape[0]:
        raise ValueError(f"images of {images.shape[-2]}x{images.shape[-1]} pixels are smaller than the "
                         f"{weights.shape[0]}-tap window")


def blur_valid(images: Tensor, weights: Tensor) -> Tensor:
    """Per-channel separable filter without padding, differentiable in ``images``.

    Args:
        images: [B, C, H, W] floating point, H and W at least K.
        weights: [K] 1D window (the same along both axes), dtype and device of ``images``.

    Returns:
        [B, C, H - K + 1, W - K + 1] of the dtype of ``images``:
        ``sum_ij w[i] w[j] images[b, c, y + i, x + j]``. Float32 on CUDA runs on the Warp kernels
        (:func:`blur_valid_kernels`), other dtypes and devices on :func:`blur_valid_reference`
        (module docstring).

    Raises:
        ValueError: tensors of another rank, dtype or device, or images smaller than the window.
    """
    check_blur_inputs(images, weights)
    if images.dtype != torch.float32 or images.device.type != "cuda":
        return blur_valid_reference(images, weights)
    return blur_valid_kernels(images, weights)


def blur_valid_kernels(images: Tensor, weights: Tensor) -> Tensor:
    """:func:`blur_valid` on the Warp kernels, on any device; float32 only."""
    check_blur_inputs(images, weights)
    if images.dtype != torch.float32:
        raise ValueError(f"the blur kernels take float32 images, got {images.dtype}")
    b, c, h, w = images.shape
    k = weights.shape[0]
    out = _SeparableBlur.apply(images.reshape(b * c, h, w).contiguous(), weights.contiguous())
    return out.reshape(b, c, h - k + 1, w - k + 1)


def blur_valid_reference(images: Tensor, weights: Tensor) -> Tensor:
    """:func:`blur_valid` with torch's grouped 2D convolutions (rows, then columns); same arguments."""
    check_blur_inputs(images, weights)
    channels = images.shape[1]
    k = weights.shape[0]
    rows = weights.reshape(1, 1, 1, k).expand(channels, 1, 1, k)
    cols = weights.reshape(1, 1, k, 1).expand(channels, 1, k, 1)
    return F.conv2d(F.conv2d(images, rows, groups=channels), cols, groups=channels)
