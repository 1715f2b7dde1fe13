"""Per-pixel alpha compositing over each tile's depth-sorted Gaussians, forward and backward.

Both kernels are hand-written (``enable_backward=False``): one thread per pixel, threads of a
tile consecutive so they read the same Gaussians. The backward walks each pixel's list back to
front from the last composited Gaussian, recovering the transmittance from the final one.
"""

import warp as wp

from .constants import ALPHA_MAX, ALPHA_MIN, T_MIN
from .tiles import TileGrid


@wp.func
def gaussian_power(mean: wp.vec2, conic: wp.vec3, px: float, py: float) -> float:
    """Exponent -0.5 d^T Sigma2^-1 d of a 2D Gaussian at pixel centre (px, py), d = mean - pixel."""
    dx = mean[0] - px
    dy = mean[1] - py
    return -0.5 * (conic[0] * dx * dx + conic[2] * dy * dy) - conic[1] * dx * dy


@wp.func
def pixel_of_thread(tid: int, grid: TileGrid) -> wp.vec3i:
    """(tile, px, py) of a thread: tile-major order, row-major inside the tile."""
    tile_size = grid.tile_size
    tile_pixels = tile_size * tile_size
    tile = tid // tile_pixels
    local = tid - tile * tile_pixels
    ty = tile // grid.tiles_x
    tx = tile - ty * grid.tiles_x
    return wp.vec3i(tile, tx * tile_size + local % tile_size, ty * tile_size + local // tile_size)


@wp.kernel(enable_backward=False)
def composite_forward_kernel(
    ranges: wp.array2d(dtype=wp.int32),  # [tiles, 2] [start, end) into ``sorted_ids``
    sorted_ids: wp.array(dtype=wp.int32),  # [>= total] Gaussian index per sorted (tile, depth) key
    means2d: wp.array(dtype=wp.vec2),  # [K] pixels
    conics: wp.array(dtype=wp.vec3),  # [K]
    opacities: wp.array(dtype=float),  # [K]
    colors: wp.array(dtype=wp.vec3),  # [K]
    depths: wp.array(dtype=float),  # [K] metres
    background: wp.array(dtype=wp.vec3),  # [1] RGB added with the final transmittance
    grid: TileGrid,  # the image's tiles
    out_color: wp.array(dtype=wp.vec3),  # out [H * W]
    out_depth: wp.array(dtype=float),  # out [H * W] alpha-weighted depth
    out_alpha: wp.array(dtype=float),  # out [H * W]
    final_T: wp.array(dtype=float),  # out [H * W] transmittance after the last composited Gaussian
    last_index: wp.array(dtype=wp.int32),  # out [H * W] one past the last composited sorted entry
):
    """Front-to-back compositing of colour, depth and alpha for one pixel."""
    pix = pixel_of_thread(wp.tid(), grid)
    px = pix[1]
    py = pix[2]
    if px >= grid.width or py >= grid.height:
        return
    start = ranges[pix[0], 0]
    end = ranges[pix[0], 1]
    fpx = float(px)
    fpy = float(py)
    T = float(1.0)
    color = wp.vec3(0.0, 0.0, 0.0)
    depth = float(0.0)
    last = start
    for k in range(start, end):
        g = sorted_ids[k]
        power = gaussian_power(means2d[g], conics[g], fpx, fpy)
        if power > 0.0:
            continue
        alpha = wp.min(ALPHA_MAX, opacities[g] * wp.exp(power))
        if alpha < ALPHA_MIN:
            continue
        T_next = T * (1.0 - alpha)
        if T_next < T_MIN:
            break
        weight = alpha * T
        color += colors[g] * weight
        depth += depths[g] * weight
        T = T_next
        last = k + 1
    p = py * grid.width + px
    out_color[p] = color + background[0] * T
    out_depth[p] = depth
    out_alpha[p] = 1.0 - T
    final_T[p] = T
    last_index[p] = last


GradVec = wp.types.vector(length=10, dtype=float)
"""Per-Gaussian gradient, packed: mean2d (2), conic (3), opacity, colour (3), depth."""


@wp.kernel(enable_backward=False)
def composite_backward_kernel(
    ranges: wp.array2d(dtype=wp.int32),  # [tiles, 2]
    sorted_ids: wp.array(dtype=wp.int32),  # [>= total]
    means2d: wp.array(dtype=wp.vec2),  # [K]
    conics: wp.array(dtype=wp.vec3),  # [K]
    opacities: wp.array(dtype=float),  # [K]
    colors: wp.array(dtype=wp.vec3),  # [K]
    depths: wp.array(dtype=float),  # [K]
    background: wp.array(dtype=wp.vec3),  # [1] RGB added with the final transmittance
    grid: TileGrid,  # the image's tiles
    final_T: wp.array(dtype=float),  # [H * W] from the forward pass
    last_index: wp.array(dtype=wp.int32),  # [H * W] from the forward pass
    grad_color: wp.array(dtype=wp.vec3),  # [H * W] dL/d colour
    grad_depth: wp.array(dtype=float),  # [H * W] dL/d depth
    grad_alpha: wp.array(dtype=float),  # [H * W] dL/d alpha
    grads: wp.array(dtype=GradVec),  # out [K] packed gradients, accumulated
):
    """Back-to-front gradients of one pixel's composite with respect to each Gaussian it used.

    With ``T_i`` the transmittance before Gaussian i and ``S_i`` everything composited after it
    (background included), ``dC/dalpha_i = c_i T_i - S_i / (1 - alpha_i)``, likewise for depth
    (no background), and ``d alpha_out / d alpha_i = T_final / (1 - alpha_i)``.

    Only pixels that composited a Gaussian add to its gradient (one packed atomic each). Summing
    over the tile's block first (``wp.tile_sum``) was measured slower on an H100, because most
    (tile, Gaussian) pairs have few contributing pixels while the block sum costs the same for all.
    """
    pix = pixel_of_thread(wp.tid(), grid)
    px = pix[1]
    py = pix[2]
    if px >= grid.width or py >= grid.height:
        return
    p = py * grid.width + px
    start = ranges[pix[0], 0]
    last = last_index[p]
    fpx = float(px)
    fpy = float(py)
    g_color = grad_color[p]
    g_depth = grad_depth[p]
    g_alpha_out = grad_alpha[p]
    T_final = final_T[p]
    T = T_final
    after_color = background[0] * T_final
    after_depth = float(0.0)
    for step in range(last - start):
        k = last - 1 - step
        g = sorted_ids[k]
        mean = means2d[g]
        conic = conics[g]
        power = gaussian_power(mean, conic, fpx, fpy)
        if power > 0.0:
            continue
        G = wp.exp(power)
        raw_alpha = opacities[g] * G
        alpha = wp.min(ALPHA_MAX, raw_alpha)
        if alpha < ALPHA_MIN:
            continue
        one_minus = 1.0 - alpha
        T = T / one_minus
        weight = alpha * T
        c = colors[g]
        z = depths[g]
        d_alpha = (wp.dot(g_color, c * T - after_color / one_minus)
                   + g_depth * (z * T - after_depth / one_minus)
                   + g_alpha_out * T_final / one_minus)
        after_color += c * weight
        after_depth += z * weight
        d_power = float(0.0)
        d_opacity = float(0.0)
        if raw_alpha < ALPHA_MAX:
            d_power = d_alpha * alpha
            d_opacity = d_alpha * G
        dx = mean[0] - fpx
        dy = mean[1] - fpy
        wp.atomic_add(grads, g, GradVec(
            -(conic[0] * dx + conic[1] * dy) * d_power, -(conic[2] * dy + conic[1] * dx) * d_power,
            -0.5 * dx * dx * d_power, -dx * dy * d_power, -0.5 * dy * dy * d_power,
            d_opacity, g_color[0] * weight, g_color[1] * weight, g_color[2] * weight, g_depth * weight))
