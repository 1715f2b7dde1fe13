"""The image's tile layout as the raster kernels read it (tiles of ``constants.TILE_SIZE`` pixels)."""

import warp as wp


@wp.struct
class TileGrid:
    """An image of ``width`` x ``height`` pixels cut into ``tiles_x`` x ``tiles_y`` square tiles of
    ``tile_size`` pixels, row-major (tile ``ty * tiles_x + tx``); the last row and column of tiles
    may reach past the image."""

    width: int
    height: int
    tile_size: int
    tiles_x: int
    tiles_y: int
