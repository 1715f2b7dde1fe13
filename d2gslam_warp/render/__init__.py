"""Differentiable rendering of static 3D and dynamic 4D Gaussians (colour, depth, alpha).

``render`` is the one public entry point; the maths and conventions are specified in
:mod:`d2gslam_warp.render.types`. The same call runs on CPU and CUDA tensors.
"""

import torch

from d2gslam_warp.render._wrapper import DynamicSlice, Rasterize, StaticActivation
from d2gslam_warp.render.pairs import PairBuffer
from d2gslam_warp.render.types import Camera, DynamicGaussians, RenderOutput, StaticGaussians, as_background, detached

__all__ = ["Camera", "DynamicGaussians", "PairBuffer", "RenderOutput", "StaticGaussians", "activate_static", "render",
           "detached", "slice_dynamic"]


def check_tensor(name: str, t: torch.Tensor, shape: tuple, device: torch.device) -> None:
    """Raise ValueError unless ``t`` is a float32 tensor of ``shape`` (None = any size) on ``device``."""
    if not isinstance(t, torch.Tensor):
        raise ValueError(f"{name}: expected a torch.Tensor, got {type(t).__name__}")
    if t.dtype != torch.float32:
        raise ValueError(f"{name}: expected float32, got {t.dtype}")
    if t.device != device:
        raise ValueError(f"{name}: on {t.device}, expected {device}")
    if t.dim() != len(shape) or any(s is not None and s != d for s, d in zip(shape, t.shape)):
        raise ValueError(f"{name}: expected shape {tuple('N' if s is None else s for s in shape)}, got "
                         f"{tuple(t.shape)}")


def check_gaussians(prefix: str, g, fields: dict, device: torch.device) -> None:
    """Check every parameter tensor of a Gaussian set and that they share one length."""
    n = g.means.shape[0] if isinstance(g.means, torch.Tensor) else -1
    for field, tail in fields.items():
        check_tensor(f"{prefix}.{field}", getattr(g, field), (n, *tail), device)


STATIC_SHAPES = {"means": (3,), "log_scales": (3,), "quats": (4,), "opacity_logits": (), "colors": (3,)}
"""Trailing shape of each StaticGaussians field, in field order."""
DYNAMIC_SHAPES = {"means": (4,), "log_scales": (4,), "rotors_left": (4,), "rotors_right": (4,),
                  "opacity_logits": (), "colors": (3,)}
"""Trailing shape of each DynamicGaussians field, in field order."""


def activate_static(static: StaticGaussians) -> tuple[torch.Tensor, torch.Tensor]:
    """World covariances [N, 3, 3] metres^2 and opacities [N] of static Gaussians, differentiable
    (``R S S^T R^T`` with ``S = diag(exp(log_scales))``; ``sigmoid(opacity_logits)``)."""
    check_gaussians("static", static, STATIC_SHAPES, static.means.device)
    return StaticActivation.apply(static.log_scales.contiguous(), static.quats.contiguous(),
                                  static.opacity_logits.contiguous())


def time_tensor(time: float | torch.Tensor, device: torch.device) -> torch.Tensor:
    """[1] float32 ``time`` (seconds) on ``device``: a number written there (no host-to-device copy),
    a [1] tensor (what a captured CUDA graph reads) checked and kept."""
    if isinstance(time, torch.Tensor):
        check_tensor("time", time, (1,), device)
        return time
    return torch.full((1,), float(time), dtype=torch.float32, device=device)


def slice_dynamic(dynamic: DynamicGaussians, time: float | torch.Tensor,
                  device: torch.device | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The 3D Gaussians that 4D Gaussians are at ``time`` (seconds: a number or a [1] float32
    tensor on the device), differentiable.

    Returns:
        means [M, 3] world metres, covariances [M, 3, 3] metres^2, opacities [M] (peak opacity
        times the temporal weight; 0 before a Gaussian's birth), as specified in
        :mod:`d2gslam_warp.render.types`.
    """
    device = dynamic.means.device if device is None else device
    check_gaussians("dynamic", dynamic, DYNAMIC_SHAPES, device)
    t = time_tensor(time, device)
    means, covs, opacities = DynamicSlice.apply(dynamic.means.contiguous(), dynamic.log_scales.contiguous(),
                                                dynamic.rotors_left.contiguous(), dynamic.rotors_right.contiguous(),
                                                dynamic.opacity_logits.contiguous(), t)
    if dynamic.births is not None:
        check_tensor("dynamic.births", dynamic.births, (len(dynamic),), device)
        opacities = torch.where(dynamic.births <= t, opacities, torch.zeros_like(opacities))
    return means, covs, opacities


def render(camera: Camera, static: StaticGaussians | None = None, dynamic: DynamicGaussians | None = None,
           time: float | torch.Tensor = 0.0, background=(0.0, 0.0, 0.0),
           pairs: PairBuffer | None = None) -> RenderOutput:
    """Render static and (sliced at ``time``) dynamic Gaussians, sorted together by depth.

    Args:
        camera: pose ``T_cw`` [4, 4] float32 world-to-camera (may require grad) and intrinsics
            (pixels, pixel centres at integers; image size; near plane in metres).
        static: 3D Gaussians (means [N,3] world metres, log_scales [N,3], quats [N,4] (w,x,y,z)
            unnormalised, opacity_logits [N] (sigmoid), colors [N,3] as is), or None.
        dynamic: 4D Gaussians (means [M,4] (x,y,z metres, t seconds), log_scales [M,4],
            rotors_left/right [M,4] (w,x,y,z), opacity_logits [M], colors [M,3]), or None.
        time: seconds, the time at which the dynamic Gaussians are sliced (a number, or a [1]
            float32 tensor on the device).
        background: RGB added with the final transmittance.
        pairs: the pair capacity shared by a loop's renders (:mod:`d2gslam_warp.render.pairs`):
            then no pair count is read back, and ``fits`` says whether the render is complete.

    Returns:
        RenderOutput with color [H,W,3], depth [H,W] (alpha-weighted, metres) and alpha [H,W],
        differentiable with respect to every parameter tensor and ``camera.T_cw``; ``fits`` with
        ``pairs``, else None.

    Raises:
        ValueError: a tensor of the wrong shape, dtype or device.
    """
    device = camera.T_cw.device
    check_tensor("camera.T_cw", camera.T_cw, (4, 4), device)
    parts = []
    if static is not None:
        check_gaussians("static", static, STATIC_SHAPES, device)
        covs, opacities = activate_static(static)
        parts.append((static.means.contiguous(), covs, opacities, static.colors.contiguous()))
    if dynamic is not None:
        means, covs, opacities = slice_dynamic(dynamic, time, device)
        parts.append((means, covs, opacities, dynamic.colors.contiguous()))
    if not parts:
        empty = torch.zeros((0, 3), dtype=torch.float32, device=device)
        parts.append((empty, torch.zeros((0, 3, 3), dtype=torch.float32, device=device),
                      torch.zeros((0,), dtype=torch.float32, device=device), empty))
    means, covs, opacities, colors = (torch.cat(group) if len(parts) > 1 else group[0] for group in zip(*parts))
    color, depth, alpha, fits = Rasterize.apply(means, covs, opacities, colors, camera.T_cw.contiguous(),
                                                as_background(background, device), camera.intrinsics, pairs)
    return RenderOutput(color=color, depth=depth, alpha=alpha, fits=None if pairs is None else fits)
