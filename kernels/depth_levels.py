"""The depth levels of dense tracking (``tracking/pyramid.py``): each level's halved depth, its
camera-frame points and their unit normals, one thread per pixel.

A halved depth is the mean of the valid depths of a 2x2 block, or none (0) where the block has
none or its depths spread by more than a share of their mean (a depth edge). A normal is the
cross product of the differences of a pixel's back-projected neighbours, right minus left and
below minus above, turned to face the camera; pixels on the image border, without depth, or whose
four neighbours are not all within ``spread`` of its depth get none (zero).
"""

import warp as wp

from .camera import PinholeCamera, back_project


@wp.func
def point_at(depth: wp.array2d(dtype=wp.float32), camera: PinholeCamera, y: int, x: int) -> wp.vec3:
    """The back-projection of pixel (row ``y``, column ``x``) with its depth, metres."""
    return back_project(camera, float(x), float(y), depth[y, x])


@wp.func
def continuous_with(centre: float, other: float, spread: float) -> bool:
    """A neighbour's depth ``other`` is valid and within ``spread`` times ``centre`` of it."""
    return other > 0.0 and wp.abs(other - centre) <= spread * centre


@wp.kernel(enable_backward=False)
def points_normals_kernel(
    depth: wp.array2d(dtype=wp.float32),  # [H, W] metres, 0 = none
    camera: PinholeCamera,  # fx, fy, cx, cy read
    spread: float,  # largest relative depth difference to a neighbour
    points: wp.array2d(dtype=wp.vec3),  # out [H, W] camera-frame points, metres (zero without depth)
    normals: wp.array2d(dtype=wp.vec3),  # out [H, W] unit normals facing the camera, or zero
):
    y, x = wp.tid()
    p = point_at(depth, camera, y, x)
    points[y, x] = p
    normals[y, x] = wp.vec3(0.0)
    if y == 0 or x == 0 or y == depth.shape[0] - 1 or x == depth.shape[1] - 1:
        return
    centre = p[2]
    if not (centre > 0.0):
        return
    if not (continuous_with(centre, depth[y, x + 1], spread) and continuous_with(centre, depth[y, x - 1], spread)
            and continuous_with(centre, depth[y + 1, x], spread) and continuous_with(centre, depth[y - 1, x], spread)):
        return
    du = point_at(depth, camera, y, x + 1) - point_at(depth, camera, y, x - 1)
    dv = point_at(depth, camera, y + 1, x) - point_at(depth, camera, y - 1, x)
    n = wp.cross(du, dv)
    n = n / wp.max(wp.length(n), 1e-12)
    if wp.dot(n, p) > 0.0:
        n = -n
    normals[y, x] = n


@wp.kernel(enable_backward=False)
def halve_depth_kernel(
    depth: wp.array2d(dtype=wp.float32),  # [H, W] metres, 0 = none; H >= 2h, W >= 2w
    spread: float,  # largest spread of a block's valid depths, as a share of their mean
    halved: wp.array2d(dtype=wp.float32),  # out [h, w] metres, 0 = none
):
    """Each 2x2 block's mean valid depth, or none where it has none or its depths spread more."""
    y, x = wp.tid()
    total = float(0.0)
    count = int(0)
    high = float(0.0)
    low = float(1.0e30)
    for dy in range(2):
        for dx in range(2):
            d = depth[2 * y + dy, 2 * x + dx]
            total += d
            if d > 0.0:
                count += 1
                high = wp.max(high, d)
                low = wp.min(low, d)
    mean = total / float(wp.max(count, 1))
    halved[y, x] = 0.0
    if count > 0 and high - low <= spread * mean:
        halved[y, x] = mean
