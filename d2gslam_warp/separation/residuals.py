"""The detector's depth residuals R_g and R_p as torch tensors; the maths is in ``kernels/residuals.py``."""

from dataclasses import dataclass

import torch
import warp as wp
from torch import Tensor

from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.kernels import residuals as kernels
from d2gslam_warp.warp_interop import launch, pinhole_camera


@dataclass
class Residual:
    """A per-pixel residual.

    Attributes:
        value: [H, W] float32 signed depth difference, metres, positive where the current frame sees
            something nearer than the reference (previous frame or static map); 0 where ``valid``
            is False. Sign conventions in ``kernels/residuals.py``.
        valid: [H, W] bool pixels where the residual could be computed.
    """

    value: Tensor
    valid: Tensor


def check_depths(*depths: Tensor) -> None:
    shape = depths[0].shape
    for d in depths:
        if d.dim() != 2 or d.shape != shape or d.dtype != torch.float32 or d.device != depths[0].device:
            raise ValueError(f"depth images: expected [H, W] float32 tensors of one size and device, got "
                             f"{[(tuple(x.shape), x.dtype, str(x.device)) for x in depths]}")


def launch_residual(kernel, shape: torch.Size, device: torch.device, **inputs) -> Residual:
    value = torch.empty(shape, dtype=torch.float32, device=device)
    valid = torch.empty(shape, dtype=torch.uint8, device=device)
    launch(kernel, tuple(shape), device, **inputs, residual=value, valid=valid)
    return Residual(value, valid.bool())


def geometric_residual(depth: Tensor, depth_prev: Tensor, T_pc: Tensor, intrinsics: Intrinsics) -> Residual:
    """R_g of the current frame against the previous one.

    Args:
        depth: [H, W] float32 current depth, metres, 0 = no reading.
        depth_prev: [H, W] float32 previous depth, metres, 0 = no reading.
        T_pc: [4, 4] the predicted relative pose, current camera -> previous camera
            (``T_cw_prev @ inv(T_cw_current)``).
        intrinsics: the camera of both images.
    """
    check_depths(depth, depth_prev)
    k = intrinsics
    T = wp.mat44(*T_pc.detach().to("cpu", torch.float32).reshape(-1).tolist())
    return launch_residual(kernels.geometric_residual_kernel, depth.shape, depth.device, depth=depth.contiguous(),
                           depth_prev=depth_prev.contiguous(), T_pc=T, camera=pinhole_camera(k))


def prediction_residual(depth: Tensor, rendered_depth: Tensor, alpha: Tensor, min_alpha: float) -> Residual:
    """R_p: current depth against the static map's render at the predicted pose.

    Args:
        depth: [H, W] float32 current depth, metres, 0 = no reading.
        rendered_depth: [H, W] float32 alpha-weighted rendered depth (``RenderOutput.depth``), metres.
        alpha: [H, W] float32 rendered alpha; pixels at or below ``min_alpha`` are invalid.
    """
    check_depths(depth, rendered_depth, alpha)
    return launch_residual(kernels.prediction_residual_kernel, depth.shape, depth.device, depth=depth.contiguous(),
                           rendered_depth=rendered_depth.contiguous(), alpha=alpha.contiguous(),
                           min_alpha=float(min_alpha))
