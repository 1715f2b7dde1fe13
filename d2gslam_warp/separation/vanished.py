"""Pixels of an earlier keyframe whose surface has since gone (a mover that left, or started moving).

A later frame that sees past a keyframe's point, farther than the point by more than a margin
along its line of sight, shows that the point is no longer there: nothing static can be seen
through. Those pixels leave the keyframe's static set, so the static map stops learning a surface
that moved away (above all the movers seen by frame 0, which seeds the map unmasked), and the
Gaussians on that surface leave the map. The test is
R_g with the roles swapped: the keyframe is the "current" frame, the later frame the reference,
and only the positive side counts (the later frame saw farther). Uncovered pixels of the later
frame land behind the keyframe's point (negative) and are left alone.
"""

import torch
from torch import Tensor

from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.separation.components import connected_components
from d2gslam_warp.separation.detector import Detection
from d2gslam_warp.separation.residuals import geometric_residual


def vanished_pixels(depth: Tensor, later_depth: Tensor, T_lk: Tensor, intrinsics: Intrinsics, margin: float,
                    min_area: int) -> Tensor:
    """[H, W] bool pixels of a keyframe that the later frame sees through.

    Args:
        depth: [H, W] float32 the keyframe's depth, metres, 0 = none.
        later_depth: [H, W] float32 the later frame's depth, metres, 0 = none.
        T_lk: [4, 4] keyframe camera -> later camera (``T_cw_later @ inv(T_cw_keyframe)``).
        intrinsics: the camera of both images.
        margin: the later frame must see farther than the keyframe's point by more than this, metres.
        min_area: connected regions (8-connected) of at most this many pixels are ignored (depth
            edges under a small pose error).
    """
    r = geometric_residual(depth, later_depth, T_lk, intrinsics)
    components = connected_components(r.valid & (r.value > margin), 8, measure=False)
    return Detection(components, components.area > min_area).mask()


def on_vanished_surface(means_w: Tensor, T_cw: Tensor, depth: Tensor, gone: Tensor, intrinsics: Intrinsics,
                        margin: float) -> Tensor:
    """[N] bool Gaussians that lay on a keyframe's vanished surface: their centre projects into a
    ``gone`` pixel of the keyframe within ``margin`` metres of its depth there.

    Args:
        means_w: [N, 3] float32 Gaussian centres, world frame, metres.
        T_cw: [4, 4] the keyframe's world-to-camera pose.
        depth: [H, W] float32 the keyframe's depth, metres.
        gone: [H, W] bool its vanished pixels.
        intrinsics: the keyframe's camera.
    """
    k = intrinsics
    p = means_w @ T_cw[:3, :3].T + T_cw[:3, 3]
    z = p[:, 2]
    front = z > 1e-6
    safe_z = torch.where(front, z, torch.ones_like(z))
    u = torch.round(k.fx * p[:, 0] / safe_z + k.cx).long()
    v = torch.round(k.fy * p[:, 1] / safe_z + k.cy).long()
    inside = front & (u >= 0) & (u < k.width) & (v >= 0) & (v < k.height)
    u, v = u.clamp(0, k.width - 1), v.clamp(0, k.height - 1)
    return inside & gone[v, u] & ((z - depth[v, u]).abs() < margin)
