"""World-to-camera transform and EWA projection of 3D Gaussians, then their screen footprint.

``project_kernel`` is differentiated by Warp's generated adjoint (to means, covariances and the
pose); ``footprint_kernel`` produces integer tile ranges and has no backward.
"""

import warp as wp

from ..camera import PinholeCamera
from .constants import ALPHA_MIN, CLAMP_MARGIN, LOW_PASS
from .tiles import TileGrid

mat23 = wp.types.matrix(shape=(2, 3), dtype=float)


@wp.kernel
def project_kernel(
    means: wp.array(dtype=wp.vec3),  # [K] world metres
    covs: wp.array(dtype=wp.mat33),  # [K] world covariances, m^2
    T_cw: wp.array(dtype=wp.mat44),  # [K] world-to-camera, one (broadcast) entry per Gaussian
    camera: PinholeCamera,  # intrinsics, pixels; near plane, metres
    means2d: wp.array(dtype=wp.vec2),  # out [K] pixels
    conics: wp.array(dtype=wp.vec3),  # out [K] (a, b, c) of the inverse 2D covariance, 1/pixels^2
    depths: wp.array(dtype=float),  # out [K] camera z, metres; 0 marks a culled Gaussian
):
    """EWA projection; culled Gaussians (behind ``near`` or degenerate) get zeros.

    The pose is read per Gaussian so that the adjoint writes one pose gradient per Gaussian
    (summed afterwards) instead of all threads adding atomically into one matrix.
    """
    i = wp.tid()
    T = T_cw[i]
    rot = wp.mat33(T[0, 0], T[0, 1], T[0, 2], T[1, 0], T[1, 1], T[1, 2], T[2, 0], T[2, 1], T[2, 2])
    p = rot @ means[i] + wp.vec3(T[0, 3], T[1, 3], T[2, 3])
    if p[2] < camera.near:
        means2d[i] = wp.vec2(0.0, 0.0)
        conics[i] = wp.vec3(0.0, 0.0, 0.0)
        depths[i] = 0.0
        return
    fx = camera.fx
    fy = camera.fy
    cx = camera.cx
    cy = camera.cy
    width = camera.width
    height = camera.height
    inv_z = 1.0 / p[2]
    xn = wp.clamp(p[0] * inv_z, -(cx + CLAMP_MARGIN * width) / fx, ((1.0 + CLAMP_MARGIN) * width - cx) / fx)
    yn = wp.clamp(p[1] * inv_z, -(cy + CLAMP_MARGIN * height) / fy, ((1.0 + CLAMP_MARGIN) * height - cy) / fy)
    jac = mat23(fx * inv_z, 0.0, -fx * xn * inv_z, 0.0, fy * inv_z, -fy * yn * inv_z)
    jw = jac @ rot
    cov2 = jw @ covs[i] @ wp.transpose(jw)
    a = cov2[0, 0] + LOW_PASS
    b = cov2[0, 1]
    c = cov2[1, 1] + LOW_PASS
    det = a * c - b * b
    if det <= 0.0:
        means2d[i] = wp.vec2(0.0, 0.0)
        conics[i] = wp.vec3(0.0, 0.0, 0.0)
        depths[i] = 0.0
        return
    means2d[i] = wp.vec2(fx * p[0] * inv_z + cx, fy * p[1] * inv_z + cy)
    conics[i] = wp.vec3(c / det, -b / det, a / det)
    depths[i] = p[2]


@wp.kernel(enable_backward=False)
def footprint_kernel(
    means2d: wp.array(dtype=wp.vec2),  # [K] pixels
    conics: wp.array(dtype=wp.vec3),  # [K]
    depths: wp.array(dtype=float),  # [K] 0 = culled
    opacities: wp.array(dtype=float),  # [K]
    grid: TileGrid,  # the image's tiles
    tile_rects: wp.array(dtype=wp.vec4i),  # out [K] tiles [x0, x1) x [y0, y1)
    tile_counts: wp.array(dtype=wp.int32),  # out [K] number of tiles touched
):
    """Footprint square outside which alpha < 1/255, and the tiles it touches."""
    i = wp.tid()
    tile_rects[i] = wp.vec4i(0, 0, 0, 0)
    tile_counts[i] = 0
    o = opacities[i]
    if depths[i] <= 0.0 or o < ALPHA_MIN:
        return
    q = conics[i]
    det_inv = q[0] * q[2] - q[1] * q[1]
    if det_inv <= 0.0:
        return
    # Sigma2 = inverse of the conic; its larger eigenvalue bounds the spread in every direction.
    a = q[2] / det_inv
    c = q[0] / det_inv
    det = 1.0 / det_inv
    mid = 0.5 * (a + c)
    lam = mid + wp.sqrt(wp.max(mid * mid - det, 0.0))
    r = wp.int32(wp.ceil(wp.sqrt(2.0 * lam * wp.log(o / ALPHA_MIN))))
    m = means2d[i]
    tile_size = float(grid.tile_size)
    x0 = wp.clamp(wp.int32(wp.floor((m[0] - float(r)) / tile_size)), 0, grid.tiles_x)
    x1 = wp.clamp(wp.int32(wp.floor((m[0] + float(r)) / tile_size)) + 1, 0, grid.tiles_x)
    y0 = wp.clamp(wp.int32(wp.floor((m[1] - float(r)) / tile_size)), 0, grid.tiles_y)
    y1 = wp.clamp(wp.int32(wp.floor((m[1] + float(r)) / tile_size)) + 1, 0, grid.tiles_y)
    if x1 <= x0 or y1 <= y0:
        return
    tile_rects[i] = wp.vec4i(x0, x1, y0, y1)
    tile_counts[i] = (x1 - x0) * (y1 - y0)
