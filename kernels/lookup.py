"""Backward lookup: where each pixel of a depth image lands in another camera.

Every pixel with depth is lifted to 3D, moved into the other camera by a relative pose and
projected there, rounded to the nearest pixel (ties to even). Motion separation compares and
carries masks along these landings (``separation/carry.py``). One thread per pixel; the pose is
read from a device array, so nothing is copied to the host.
"""

import warp as wp

from .camera import PinholeCamera, back_project


@wp.kernel(enable_backward=False)
def lookup_kernel(
    depth: wp.array2d(dtype=wp.float32),  # [H, W] depth, metres, 0 = none
    T_oc: wp.array(dtype=wp.mat44),  # [1] this camera -> the other camera
    camera: PinholeCamera,  # intrinsics of both images (fx, fy, cx, cy read; both images are H x W)
    rows: wp.array2d(dtype=wp.int64),  # out [H, W] row landed on, clamped into the image
    columns: wp.array2d(dtype=wp.int64),  # out [H, W] column landed on, clamped into the image
    inside: wp.array2d(dtype=wp.bool),  # out [H, W] has depth, lands ahead of the camera and on its image
    z: wp.array2d(dtype=wp.float32),  # out [H, W] depth along the other camera's axis, metres
):
    y, x = wp.tid()
    d = depth[y, x]
    p = wp.transform_point(T_oc[0], back_project(camera, float(x), float(y), d))
    ahead = d > 0.0 and p[2] > 1e-6
    z_safe = float(1.0)
    if ahead:
        z_safe = p[2]
    u = wp.rint(camera.fx * p[0] / z_safe + camera.cx)
    v = wp.rint(camera.fy * p[1] / z_safe + camera.cy)
    height = float(depth.shape[0])
    width = float(depth.shape[1])
    inside[y, x] = ahead and u >= 0.0 and u < width and v >= 0.0 and v < height
    columns[y, x] = wp.int64(wp.clamp(u, 0.0, width - 1.0))
    rows[y, x] = wp.int64(wp.clamp(v, 0.0, height - 1.0))
    z[y, x] = p[2]
