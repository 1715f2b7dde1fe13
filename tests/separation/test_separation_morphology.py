"""Square-window morphology on exact masks."""

import torch

from d2gslam_warp.separation.morphology import dilate, eroded, opened


def test_dilate():
    mask = torch.zeros(7, 9, dtype=torch.bool)
    mask[3, 0] = True
    grown = dilate(mask, 1)
    expected = torch.zeros(7, 9, dtype=torch.bool)
    expected[2:5, 0:2] = True
    assert torch.equal(grown, expected)
    assert torch.equal(dilate(mask, 0), mask)


def test_eroded_keeps_pixels_whose_neighbourhood_is_in_the_mask():
    """A 4 x 5 block (rows 1..4, columns 2..6) keeps its 2 x 3 interior; a block on the image's
    corner (rows 0..2, columns 0..2) keeps its 2 x 2 part off the inner edges (off-image counts as
    in the mask)."""
    mask = torch.zeros(8, 10, dtype=torch.bool)
    mask[1:5, 2:7] = True
    expected = torch.zeros_like(mask)
    expected[2:4, 3:6] = True
    assert torch.equal(eroded(mask, 1), expected)
    corner = torch.zeros_like(mask)
    corner[0:3, 0:3] = True
    expected = torch.zeros_like(mask)
    expected[0:2, 0:2] = True
    assert torch.equal(eroded(corner, 1), expected)


def test_opening_removes_thin_lines_and_keeps_blobs():
    """A line 3 pixels wide goes with a 5 x 5 square (radius 2) and stays with a 3 x 3 one; a
    6 x 7 block comes back whole from either; radius 0 changes nothing."""
    mask = torch.zeros(20, 30, dtype=torch.bool)
    mask[2:5, 3:27] = True  # the line
    mask[10:16, 8:15] = True  # the block
    block = torch.zeros_like(mask)
    block[10:16, 8:15] = True
    assert torch.equal(opened(mask, 2), block)
    assert torch.equal(opened(mask, 1), mask)
    assert torch.equal(opened(mask, 0), mask)
