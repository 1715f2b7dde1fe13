"""Tile binning: one (tile, depth) key per Gaussian and touched tile, sorted once, then per-tile ranges."""

import warp as wp


@wp.kernel(enable_backward=False)
def emit_keys_kernel(
    tile_rects: wp.array(dtype=wp.vec4i),  # [K] tiles [x0, x1) x [y0, y1)
    offsets: wp.array(dtype=wp.int32),  # [K] exclusive prefix sum of the tile counts
    depth_bits: wp.array(dtype=wp.int32),  # [K] bit patterns of the positive float32 depths
    tiles_x: int,
    keys: wp.array(dtype=wp.int64),  # out [2 * total] (tile << 32) | depth bits
    values: wp.array(dtype=wp.int32),  # out [2 * total] Gaussian index
):
    """Write the sort keys of every (Gaussian, tile) pair; positive floats order like their bits."""
    i = wp.tid()
    rect = tile_rects[i]
    k = offsets[i]
    d = wp.int64(depth_bits[i])
    for ty in range(rect[2], rect[3]):
        for tx in range(rect[0], rect[1]):
            keys[k] = (wp.int64(ty * tiles_x + tx) << wp.int64(32)) | d
            values[k] = i
            k += 1


@wp.kernel(enable_backward=False)
def tile_ranges_kernel(
    keys: wp.array(dtype=wp.int64),  # [>= total] sorted keys
    total: int,
    ranges: wp.array2d(dtype=wp.int32),  # out [tiles, 2] [start, end) into the sorted list; zeroed before
):
    """Mark where each tile's run of sorted keys starts and ends (each entry written by one thread)."""
    i = wp.tid()
    tile = wp.int32(keys[i] >> wp.int64(32))
    if i == 0:
        ranges[tile, 0] = 0
    else:
        prev = wp.int32(keys[i - 1] >> wp.int64(32))
        if prev != tile:
            ranges[prev, 1] = i
            ranges[tile, 0] = i
    if i == total - 1:
        ranges[tile, 1] = total
