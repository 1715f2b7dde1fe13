"""Carrying the previous frame's motion mask into the current frame.

A slow mover shifts too little between two frames for the detector, and once the map holds it
(mapped while the mask missed it) the frame no longer sees it in front of the map either. The
previous mask, looked up through the predicted relative pose, still covers most of the mover:
the refiner takes a depth-continuous segment whole when enough of it is covered
(``refine.grow_prompts``).
"""

import torch
from torch import Tensor

from d2gslam_warp.data.frame import Intrinsics


def carry_mask(depth: Tensor, mask_prev: Tensor, T_pc: Tensor, intrinsics: Intrinsics) -> Tensor:
    """[H, W] bool current pixels whose back-projection lands, in the other camera, on a pixel of
    ``mask_prev`` (nearest pixel; backward lookup, so every current pixel gets an answer and the
    carried mask has no splatting holes).

    Args:
        depth: [H, W] float32 current depth, metres, 0 = none (never carried).
        mask_prev: [H, W] bool the other frame's motion mask (the previous frame's, or a later
            frame's when masks are revised backwards).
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
    return inside & mask_prev[vp.clamp(0, height - 1), up.clamp(0, width - 1)]
