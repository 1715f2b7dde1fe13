"""The registration-tolerant comparisons of motion evidence against a per-pixel reference."""

import numpy as np
import pytest
import torch
from conftest import DEVICES

from d2gslam_warp.separation.evidence import agrees_with


def agrees_reference(depth: np.ndarray, expected: np.ndarray, margin: float, reach: int) -> np.ndarray:
    """Pixel by pixel (float32): a pixel with depth agrees when some covered pixel of ``expected``
    within ``reach`` (on the image) lies within ``margin`` of it."""
    height, width = depth.shape
    out = np.zeros(depth.shape, dtype=bool)
    for y in range(height):
        for x in range(width):
            if depth[y, x] <= 0:
                continue
            window = expected[max(y - reach, 0):y + reach + 1, max(x - reach, 0):x + reach + 1]
            out[y, x] = bool(((window > 0) & (np.abs(depth[y, x] - window) <= np.float32(margin))).any())
    return out


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("reach", [1, 4])
def test_agrees_with_matches_a_per_pixel_reference(device, reach):
    """A rough observed surface against a rough render with holes (uncovered pixels, 0), at the
    image border too: about half the pixels agree."""
    g = torch.Generator().manual_seed(2)
    depth = 2.0 + 0.2 * torch.rand(48, 64, generator=g)
    depth[torch.rand(48, 64, generator=g) < 0.1] = 0.0
    expected = 2.0 + 0.2 * torch.rand(48, 64, generator=g)
    expected[torch.rand(48, 64, generator=g) < 0.3] = 0.0
    margin = 0.002 if reach == 4 else 0.02
    agree = agrees_with(depth.to(device), expected.to(device), margin, reach).cpu().numpy()
    reference = agrees_reference(depth.numpy(), expected.numpy(), margin, reach)
    assert np.array_equal(agree, reference)
    assert 0.2 < reference.mean() < 0.8
