"""Tile binning: one (tile, depth) key per Gaussian and touched tile, sorted once, then per-tile ranges.

A render that knows its pair count bins exactly that many pairs. One with a fixed capacity (no
readback of the count) bins the first ``capacity`` pairs in Gaussian order and pads the rest of
the buffer with the sentinel key of tile ``tiles`` (one past the last), which sorts after every
real key and belongs to no tile's range.
"""

import warp as wp


@wp.kernel(enable_backward=False)
def emit_keys_kernel(
    tile_rects: wp.array(dtype=wp.vec4i),  # [K] tiles [x0, x1) x [y0, y1)
    offsets: wp.array(dtype=wp.int32),  # [K] exclusive prefix sum of the tile counts
    depth_bits: wp.array(dtype=wp.int32),  # [K] bit patterns of the positive float32 depths
    tiles_x: int,
    capacity: int,  # pairs that fit in ``keys``; later ones are dropped
    keys: wp.array(dtype=wp.int64),  # out [2 * capacity] (tile << 32) | depth bits
    values: wp.array(dtype=wp.int32),  # out [2 * capacity] Gaussian index
):
    """Write the sort keys of every (Gaussian, tile) pair that fits; positive floats order like their bits."""
    i = wp.tid()
    rect = tile_rects[i]
    k = offsets[i]
    d = wp.int64(depth_bits[i])
    for ty in range(rect[2], rect[3]):
        for tx in range(rect[0], rect[1]):
            if k < capacity:
                keys[k] = (wp.int64(ty * tiles_x + tx) << wp.int64(32)) | d
                values[k] = i
            k += 1


@wp.kernel(enable_backward=False)
def tile_ranges_kernel(
    keys: wp.array(dtype=wp.int64),  # [>= count] sorted keys, sentinel keys (tile ``tiles``) last
    count: int,  # keys to scan
    tiles: int,  # tiles of the image; a key of this tile is padding
    ranges: wp.array2d(dtype=wp.int32),  # out [tiles, 2] [start, end) into the sorted list; zeroed before
):
    """Mark where each tile's run of sorted keys starts and ends (each entry written by one thread)."""
    i = wp.tid()
    tile = wp.int32(keys[i] >> wp.int64(32))
    prev = tiles
    if i > 0:
        prev = wp.int32(keys[i - 1] >> wp.int64(32))
    if tile >= tiles:
        if prev < tiles:
            ranges[prev, 1] = i
        return
    if i == 0:
        ranges[tile, 0] = 0
    elif prev != tile:
        ranges[prev, 1] = i
        ranges[tile, 0] = i
    if i == count - 1:
        ranges[tile, 1] = count
