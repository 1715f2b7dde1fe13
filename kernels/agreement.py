"""Depth agreement within a window: whether a point's depth lies within a margin of any valid depth
of a reference image within ``reach`` pixels of a pixel (a square of 2 reach + 1 pixels).

Motion separation compares depths this way wherever registration is uncertain by a few pixels: a
frame's pixel agrees with the static map's render if the render holds its depth anywhere near
(``agree_kernel``), and a mask carried into an earlier frame keeps the pixels whose depth that
frame saw near where they land (``agree_at_landing_kernel``). One thread per pixel scans its
window and stops at the first agreeing depth: one launch, where a loop over the window's offsets
costs a handful of whole-image operations per offset.
"""

import warp as wp


@wp.func
def agrees_near(reference: wp.array2d(dtype=wp.float32), v: int, u: int, z: float, margin: float, reach: int,
                clamp_to_image: bool) -> bool:
    """Whether some valid depth (> 0) of ``reference`` [H, W] (metres) within ``reach`` pixels of
    row ``v``, column ``u`` lies within ``margin`` metres of ``z``. Window pixels off the image are
    the nearest image pixel with ``clamp_to_image``, else skipped."""
    height = reference.shape[0]
    width = reference.shape[1]
    for dv in range(-reach, reach + 1):
        for du in range(-reach, reach + 1):
            y = v + dv
            x = u + du
            if clamp_to_image:
                y = wp.clamp(y, 0, height - 1)
                x = wp.clamp(x, 0, width - 1)
            elif y < 0 or y >= height or x < 0 or x >= width:
                continue
            there = reference[y, x]
            if there > 0.0 and wp.abs(z - there) <= margin:
                return True
    return False


@wp.kernel(enable_backward=False)
def agree_kernel(
    depth: wp.array2d(dtype=wp.float32),  # [H, W] observed depth, metres, 0 = none
    reference: wp.array2d(dtype=wp.float32),  # [H, W] depth on the same pixel grid, metres, 0 = none
    margin: float,  # metres
    reach: int,  # window half-width, pixels
    agree: wp.array2d(dtype=wp.bool),  # out [H, W] the pixel has depth and it agrees near itself
):
    """Each pixel with depth against the reference's depths around the same pixel."""
    y, x = wp.tid()
    z = depth[y, x]
    agree[y, x] = z > 0.0 and agrees_near(reference, y, x, z, margin, reach, False)


@wp.kernel(enable_backward=False)
def agree_at_landing_kernel(
    where: wp.array2d(dtype=wp.bool),  # [H, W] the pixels to compare
    inside: wp.array2d(dtype=wp.bool),  # [H, W] they land on the other image, ahead of its camera
    v: wp.array2d(dtype=wp.int64),  # [H, W] row they land on (within the image)
    u: wp.array2d(dtype=wp.int64),  # [H, W] column they land on (within the image)
    z: wp.array2d(dtype=wp.float32),  # [H, W] their depth along the other camera's axis, metres
    reference: wp.array2d(dtype=wp.float32),  # [H', W'] the other image's depth, metres, 0 = none
    margin: float,  # metres
    reach: int,  # window half-width, pixels
    agree: wp.array2d(dtype=wp.bool),  # out [H, W]
):
    """Each pixel of ``where`` that lands on the other image against that image's depths around
    where it lands (window clamped into the image)."""
    y, x = wp.tid()
    keep = False
    if where[y, x] and inside[y, x]:
        keep = agrees_near(reference, int(v[y, x]), int(u[y, x]), z[y, x], margin, reach, True)
    agree[y, x] = keep
