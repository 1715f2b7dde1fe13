"""Valid-mode correlation of image planes with a 1D window along one axis, and its transpose.

With a window ``w`` of K taps, ``out[p, y, x] = sum_k w[k] in[p, y, x + k]`` along the rows (axis
2) or ``sum_k w[k] in[p, y + k, x]`` along the columns (axis 1): the output is K - 1 shorter on that
axis. The transpose (the gradient of the input from the gradient of the output) gathers instead of
scattering, so it needs no atomics and its sums have a fixed order.
"""

import warp as wp


@wp.kernel(enable_backward=False)
def correlate_valid_kernel(
    images: wp.array3d(dtype=float),  # [P, H, W] planes
    weights: wp.array(dtype=float),  # [K] window
    axis: int,  # 1: along the columns (y), 2: along the rows (x)
    out: wp.array3d(dtype=float),  # out [P, H - K + 1, W] (axis 1) or [P, H, W - K + 1] (axis 2)
):
    """One output value: the window's weighted sum of the K inputs from it along ``axis``."""
    p, y, x = wp.tid()
    total = float(0.0)
    for k in range(weights.shape[0]):
        if axis == 1:
            total += weights[k] * images[p, y + k, x]
        else:
            total += weights[k] * images[p, y, x + k]
    out[p, y, x] = total


@wp.kernel(enable_backward=False)
def correlate_valid_transpose_kernel(
    grad_out: wp.array3d(dtype=float),  # [P, H - K + 1, W] (axis 1) or [P, H, W - K + 1] (axis 2)
    weights: wp.array(dtype=float),  # [K] window
    axis: int,  # as in the forward
    grad_in: wp.array3d(dtype=float),  # out [P, H, W]
):
    """One input's gradient: the weighted sum of the output gradients whose window covers it."""
    p, y, x = wp.tid()
    total = float(0.0)
    for k in range(weights.shape[0]):
        if axis == 1:
            j = y - k
            if j >= 0 and j < grad_out.shape[1]:
                total += weights[k] * grad_out[p, j, x]
        else:
            j = x - k
            if j >= 0 and j < grad_out.shape[2]:
                total += weights[k] * grad_out[p, y, j]
    grad_in[p, y, x] = total
