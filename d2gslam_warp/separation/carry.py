"""Carrying the previous frame's motion mask into the current frame.

A slow mover shifts too little between two frames for the detector, and once the map holds it
(mapped while the mask missed it) the frame no longer sees it in front of the map either. The
previous mask, looked up through the relative pose, still covers most of the mover: a
depth-continuous segment mostly covered by it stays masked (``motion_mask``), for a bounded
number of frames without fresh evidence (the carried pixels' age).
"""

import torch
from torch import Tensor

from d2gslam_warp.data.frame import Intrinsics


def carry_values(depth: Tensor, values_prev: Tensor, T_pc: Tensor, intrinsics: Intrinsics, fill) -> Tensor:
    """[H, W] the other frame's ``values_prev`` [H, W] (any dtype) at the pixel where each current
    pixel's back-projection lands in the other camera (nearest pixel; backward lookup, so every
    current pixel gets an answer and the carried image has no splatting holes), ``fill`` where
    the pixel has no depth or lands behind that camera or off its image.

    Args:
        depth: [H, W] float32 current depth, metres, 0 = none.
        values_prev: [H, W] the other frame's image (the previous frame's, or a later frame's when
            masks are revised backwards).
        T_pc: [4, 4] relative pose, current camera -> the other frame's camera.
        intrinsics: the camera of both frames.
    """
    k = intrinsics
    height, width = depth.shape
    v, u = torch.meshgrid(torch.arange(height, device=depth.device, dtype=torch.float32),
                          torch.arange(width, device=depth.device, dtype=torch.float32), indexing="ij")
    x_c = torch.stack([(u - k.cx) / k.fx * depth, (v - k.cy) / k.fy * depth, depth], -1)  # [H, W, 3]
    T = T_pc.detach().to(depth.device, torch.float32)
    x_p = x_c @ T[:3, :3].T + T[:3, 3]
    z = x_p[..., 2]
    ahead = (depth > 0) & (z > 1e-6)
    z_safe = torch.where(ahead, z, torch.ones_like(z))
    up = torch.round(k.fx * x_p[..., 0] / z_safe + k.cx).long()
    vp = torch.round(k.fy * x_p[..., 1] / z_safe + k.cy).long()
    inside = ahead & (up >= 0) & (up < width) & (vp >= 0) & (vp < height)
    looked_up = values_prev[vp.clamp(0, height - 1), up.clamp(0, width - 1)]
    return torch.where(inside, looked_up, torch.full_like(looked_up, fill))


def carry_mask(depth: Tensor, mask_prev: Tensor, T_pc: Tensor, intrinsics: Intrinsics) -> Tensor:
    """[H, W] bool current pixels that land on a pixel of the other frame's ``mask_prev`` [H, W]
    bool (``carry_values``)."""
    return carry_values(depth, mask_prev, T_pc, intrinsics, False)
