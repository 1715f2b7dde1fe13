"""Pixel counts and lengths given for the paper's 640x480 images, carried over to other image sizes."""

REFERENCE_PIXELS = 640 * 480
"""Image area at which the configured pixel counts (downsample factors, sigma_d) and lengths apply."""


def area_at_resolution(area_640: float, width: int, height: int) -> int:
    """A pixel count (an area, or a downsample factor: pixels per Gaussian) given for 640x480,
    scaled with the image area; at least 1."""
    return max(1, round(area_640 * width * height / REFERENCE_PIXELS))


def length_at_resolution(length_640: float, width: int, height: int) -> int:
    """A length in pixels given for 640x480, scaled with the square root of the image area; may be 0."""
    return round(length_640 * scale_to_resolution(width, height))


def scale_to_resolution(width: int, height: int) -> float:
    """Factor from a length in pixels at 640x480 to the same length at ``width`` x ``height``
    (square root of the area ratio), for lengths kept fractional (thresholds)."""
    return (width * height / REFERENCE_PIXELS) ** 0.5
