"""Per-pixel depth residuals of the dynamic detector (paper Sec. 3.B).

Geometry-consistency residual ``R_g`` (backward lookup): every current pixel with depth is lifted
to 3D, moved into the previous camera by the predicted relative pose and compared, in depth along
the previous camera's axis, with the previous depth image at the pixel it projects to (nearest
pixel, so no value mixes two surfaces at a depth edge). A backward lookup puts the residual on the
current frame's pixel grid with one value per pixel and no write conflicts, which a forward splat
of the previous frame would need a z-buffer for. A moving object shows up twice: where it is now
(its points land on a different surface in the previous frame) and where it was (the uncovered
background lands behind the object's previous depth). Pixels without a residual (no current or
previous depth, a projection outside the previous image or behind its camera) are marked invalid.
The value is signed, ``D_prev(pi(x)) - z_prev(x)``: positive where the previous frame saw past the
current point (content that arrived in front: where a mover is now), negative where the current
point lies behind the previous surface (uncovered background: where a mover was). The paper's R_g
is the magnitude.

Prediction residual ``R_p``: the static map's expected depth (rendered at the predicted pose) minus
the current depth, where the map covers the pixel (rendered alpha above a threshold). Positive:
the frame sees something in front of the static scene (moving content); negative: the map holds
a surface in front of what the frame sees (content that has left, which mapping must remove).
The paper's R_p is the magnitude.
"""

import warp as wp

from .camera import PinholeCamera, back_project


@wp.kernel(enable_backward=False)
def geometric_residual_kernel(
    depth: wp.array2d(dtype=wp.float32),  # [H, W] current depth, metres, 0 = none
    depth_prev: wp.array2d(dtype=wp.float32),  # [H, W] previous depth, metres, 0 = none
    T_pc: wp.mat44,  # current camera -> previous camera
    camera: PinholeCamera,  # intrinsics of both images (fx, fy, cx, cy read)
    residual: wp.array2d(dtype=wp.float32),  # out [H, W] D_prev(pi(x)) - z_prev, metres; 0 where invalid
    valid: wp.array2d(dtype=wp.uint8),  # out [H, W] 1 where the residual exists
):
    y, x = wp.tid()
    fx = camera.fx
    fy = camera.fy
    cx = camera.cx
    cy = camera.cy
    residual[y, x] = 0.0
    valid[y, x] = wp.uint8(0)
    z = depth[y, x]
    if not (z > 0.0):
        return
    p_c = back_project(camera, float(x), float(y), z)
    p_p = wp.transform_point(T_pc, p_c)
    if not (p_p[2] > 0.0):
        return
    u = wp.round(fx * p_p[0] / p_p[2] + cx)
    v = wp.round(fy * p_p[1] / p_p[2] + cy)
    if u < 0.0 or v < 0.0 or u > float(depth_prev.shape[1] - 1) or v > float(depth_prev.shape[0] - 1):
        return
    z_prev = depth_prev[int(v), int(u)]
    if not (z_prev > 0.0):
        return
    residual[y, x] = z_prev - p_p[2]
    valid[y, x] = wp.uint8(1)


@wp.kernel(enable_backward=False)
def prediction_residual_kernel(
    depth: wp.array2d(dtype=wp.float32),  # [H, W] current depth, metres, 0 = none
    rendered_depth: wp.array2d(dtype=wp.float32),  # [H, W] alpha-weighted rendered depth, metres
    alpha: wp.array2d(dtype=wp.float32),  # [H, W] rendered alpha
    min_alpha: float,
    residual: wp.array2d(dtype=wp.float32),  # out [H, W] rendered_depth / alpha - D, metres; 0 where invalid
    valid: wp.array2d(dtype=wp.uint8),  # out [H, W] 1 where the residual exists
):
    y, x = wp.tid()
    z = depth[y, x]
    a = alpha[y, x]
    if z > 0.0 and a > min_alpha:
        residual[y, x] = rendered_depth[y, x] / a - z
        valid[y, x] = wp.uint8(1)
    else:
        residual[y, x] = 0.0
        valid[y, x] = wp.uint8(0)
