"""Image metrics: PSNR against its closed form and OpenCV, masked SSIM against the definition."""

import cv2
import numpy as np
import pytest
import torch
from test_losses import structured

from d2gslam_warp.eval.image import psnr, ssim_masked
from d2gslam_warp.losses import ssim


def test_psnr_closed_form():
    a = torch.full((16, 20, 3), 0.3)
    assert psnr(a, a + 0.1).item() == pytest.approx(20.0, abs=1e-4)
    assert psnr(255 * a, 255 * a + 2.55, data_range=255).item() == pytest.approx(40.0, abs=1e-3)
    assert psnr(a, a).item() == float("inf")


def test_psnr_mask_selects_pixels():
    a = torch.zeros(10, 10, 3)
    b = a.clone()
    b[:, :5] = 0.1
    b[:, 5:] = 0.5
    mask = torch.zeros(10, 10, dtype=torch.bool)
    mask[:, :5] = True
    assert psnr(a, b, mask=mask).item() == pytest.approx(20.0, abs=1e-4)
    batch_mask = torch.stack([mask, ~mask])
    expected = (20.0 + 10 * np.log10(1 / 0.25)) / 2
    assert psnr(torch.stack([a, a]), torch.stack([b, b]), mask=batch_mask).item() == pytest.approx(expected, abs=1e-4)


def test_psnr_matches_opencv_on_uint8():
    rng = np.random.default_rng(3)
    a8 = rng.integers(0, 256, (30, 40, 3), dtype=np.uint8)
    b8 = np.clip(a8.astype(np.int16) + rng.integers(-20, 21, a8.shape), 0, 255).astype(np.uint8)
    expected = cv2.PSNR(a8, b8)
    a, b = (torch.from_numpy(x).double() / 255 for x in (a8, b8))
    assert psnr(a, b).item() == pytest.approx(expected, abs=1e-6)


def test_psnr_batch_is_mean_of_images():
    gen = torch.Generator().manual_seed(4)
    a, b = torch.rand(2, 3, 8, 9, 3, generator=gen)
    assert psnr(a, b).item() == pytest.approx(np.mean([psnr(x, y).item() for x, y in zip(a, b)]), abs=1e-5)


def _local_ssim_brute_force(a: np.ndarray, b: np.ndarray, y: int, x: int, window: int = 11, sigma: float = 1.5):
    """SSIM of the window centred at (y, x), per channel, from the definition (numpy, float64)."""
    r = window // 2
    g = np.exp(-0.5 * (np.arange(window) - r) ** 2 / sigma**2)
    w = np.outer(g, g) / np.outer(g, g).sum()
    out = []
    for c in range(a.shape[2]):
        pa, pb = a[y - r:y + r + 1, x - r:x + r + 1, c], b[y - r:y + r + 1, x - r:x + r + 1, c]
        ma, mb = (w * pa).sum(), (w * pb).sum()
        va, vb = (w * pa * pa).sum() - ma**2, (w * pb * pb).sum() - mb**2
        cov = (w * pa * pb).sum() - ma * mb
        c1, c2 = 0.01**2, 0.03**2
        out.append((2 * ma * mb + c1) * (2 * cov + c2) / ((ma**2 + mb**2 + c1) * (va + vb + c2)))
    return out


def test_masked_ssim_is_the_mean_local_ssim_over_the_region():
    gen = torch.Generator().manual_seed(3)
    a = structured(24, 30)
    b = (a + 0.15 * torch.randn(a.shape, generator=gen)).clamp(0, 1)
    mask = torch.zeros(24, 30, dtype=torch.bool)
    mask[3:17, 8:25] = True  # partly within 5 px of the border: those centres have no full window
    ys, xs = torch.nonzero(mask[5:19, 5:25], as_tuple=True)
    values = [v for y, x in zip(ys + 5, xs + 5)
              for v in _local_ssim_brute_force(a.double().numpy(), b.double().numpy(), int(y), int(x))]
    assert abs(float(ssim_masked(a, b, mask)) - np.mean(values)) < 1e-5
    assert abs(float(ssim_masked(a, b, torch.ones(24, 30, dtype=torch.bool))) - float(ssim(a, b))) < 1e-6
    assert torch.isnan(ssim_masked(a, b, torch.zeros(24, 30, dtype=torch.bool)))
