"""Carrying the previous frame's motion mask into the current frame.

A slow mover shifts too little between two frames for the detector, and once the map holds it
(mapped while the mask missed it) the frame no longer sees it in front of the map either. The
previous mask, looked up through the relative pose, still covers most of the mover: a
depth-continuous segment mostly covered by it stays masked (``motion_mask``), for a bounded
number of frames without fresh evidence (the carried pixels' age).
"""

from dataclasses import dataclass

import torch
from torch import Tensor

from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.kernels import agreement
from d2gslam_warp.kernels import lookup as lookup_kernel
from d2gslam_warp.warp_interop import launch, pinhole_camera


@dataclass
class Lookup:
    """Where each current pixel's back-projection lands in the other camera (nearest pixel).

    Attributes:
        v: [H, W] long row in the other image (clamped into it).
        u: [H, W] long column in the other image (clamped into it).
        inside: [H, W] bool pixels with depth that land ahead of that camera and on its image.
        z: [H, W] float32 each pixel's depth along the other camera's axis, metres.
    """

    v: Tensor
    u: Tensor
    inside: Tensor
    z: Tensor

    def values(self, values_prev: Tensor, fill) -> Tensor:
        """[H, W] ``values_prev`` [H, W] (any dtype) at the landing pixels, ``fill`` off them."""
        looked_up = values_prev[self.v, self.u]
        return torch.where(self.inside, looked_up, torch.full_like(looked_up, fill))

    def agreeing(self, where: Tensor, depth_prev: Tensor, margin: float, reach: int) -> Tensor:
        """[H, W] bool the pixels of ``where`` [H, W] bool landing within ``margin`` metres, along
        the other camera's axis, of its depth ``depth_prev`` [H, W] (metres, 0 = none) somewhere
        within ``reach`` pixels of where they land: the other frame saw the same point, as far as
        depth and registration tell (not what stood in front of it or behind it then); the window
        is clamped into the other image. One Warp launch (``kernels/agreement.py``)."""
        agreeing = torch.empty_like(where)
        launch(agreement.agree_at_landing_kernel, where.shape, where.device, where=where.contiguous(),
               inside=self.inside.contiguous(), v=self.v.contiguous(), u=self.u.contiguous(), z=self.z.contiguous(),
               reference=depth_prev.contiguous(), margin=float(margin), reach=int(reach), agree=agreeing)
        return agreeing


def lookup(depth: Tensor, T_pc: Tensor, intrinsics: Intrinsics) -> Lookup:
    """Back-project every current pixel with its depth, move it into the other camera and round
    its projection (backward lookup, so every current pixel gets an answer and a carried image has
    no splatting holes); one Warp launch (``kernels/lookup.py``).

    Args:
        depth: [H, W] float32 current depth, metres, 0 = none.
        T_pc: [4, 4] relative pose, current camera -> the other frame's camera (the previous
            frame's, or a later frame's when masks are revised backwards).
        intrinsics: the camera of both frames.
    """
    rows = torch.empty(depth.shape, dtype=torch.int64, device=depth.device)
    columns, inside = torch.empty_like(rows), torch.empty(depth.shape, dtype=torch.bool, device=depth.device)
    z = torch.empty_like(depth)
    launch(lookup_kernel.lookup_kernel, depth.shape, depth.device, depth=depth.contiguous(),
           T_oc=T_pc.detach().to(depth.device, torch.float32).reshape(1, 4, 4).contiguous(),
           camera=pinhole_camera(intrinsics), rows=rows, columns=columns, inside=inside, z=z)
    return Lookup(rows, columns, inside, z)
