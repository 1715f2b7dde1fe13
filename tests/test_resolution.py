"""Pixel counts and lengths carried from 640x480 to other image sizes."""

from d2gslam_warp.resolution import area_at_resolution, length_at_resolution


def test_area_scales_with_image_area():
    assert area_at_resolution(400, 640, 480) == 400
    assert area_at_resolution(400, 320, 240) == 100
    assert area_at_resolution(400, 64, 48) == 4
    assert area_at_resolution(0.1, 64, 48) == 1
    assert area_at_resolution(32, 160, 120) == 2


def test_length_scales_with_image_width():
    assert length_at_resolution(4, 640, 480) == 4
    assert length_at_resolution(4, 320, 240) == 2
    assert length_at_resolution(4, 64, 48) == 0
