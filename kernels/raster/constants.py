"""The renderer's numbers, shared by the Warp kernels and the dense torch reference.

The maths they enter is specified in ``d2gslam_warp/render/types.py``.
"""

LOW_PASS = 0.3
"""Added to the diagonal of every 2D covariance, pixels^2."""
CLAMP_MARGIN = 0.15
"""The EWA Jacobian is evaluated with ``x / z`` clamped to the image widened by this fraction of its
size on each side (likewise ``y / z``)."""
ALPHA_MIN = 1.0 / 255.0
"""Contributions with a smaller alpha are skipped; a Gaussian with a smaller opacity is culled."""
ALPHA_MAX = 0.99
"""Largest alpha of one Gaussian at one pixel."""
T_MIN = 1.0e-4
"""Compositing stops before the Gaussian that would take the transmittance below this."""
TILE_SIZE = 16
"""Side of the square pixel tiles the rasteriser bins Gaussians into, pixels."""
