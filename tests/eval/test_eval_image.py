"""Image metrics: SSIM against pytorch-msssim, PSNR against its closed form and OpenCV, masked depth L1."""

import cv2
import numpy as np
import pytest
import torch

from d2gslam_warp.eval.image import depth_l1, psnr, ssim, ssim_map, ssim_masked


def _structured(h: int, w: int) -> torch.Tensor:
    """[h, w, 3] float32 image in [0, 1]: a ramp, a checkerboard and a sine grating."""
    v, u = torch.meshgrid(torch.arange(h, dtype=torch.float32), torch.arange(w, dtype=torch.float32), indexing="ij")
    ramp = u / (w - 1)
    checker = ((u // 4 + v // 4) % 2).float()
    grating = 0.5 + 0.5 * torch.sin(0.3 * u + 0.2 * v)
    return torch.stack([ramp, checker, grating], dim=-1)


def _msssim_reference(a: torch.Tensor, b: torch.Tensor, **kwargs) -> torch.Tensor:
    """pytorch-msssim's SSIM of channel-last images, or a skip when the package is absent."""
    pytorch_msssim = pytest.importorskip("pytorch_msssim", reason="pytorch-msssim is the test-only SSIM reference")
    if a.ndim == 3:
        a, b = a[None], b[None]
    return pytorch_msssim.ssim(a.permute(0, 3, 1, 2), b.permute(0, 3, 1, 2), size_average=True, **kwargs)


def _image_pairs():
    gen = torch.Generator().manual_seed(0)
    noisy = _structured(40, 52)
    blurred = torch.from_numpy(cv2.GaussianBlur(noisy.numpy(), (5, 5), 1.0))
    return {
        "random": (torch.rand(32, 48, 3, generator=gen), torch.rand(32, 48, 3, generator=gen)),
        "structured_noise": (noisy, (noisy + 0.1 * torch.randn(noisy.shape, generator=gen)).clamp(0, 1)),
        "structured_blur": (noisy, blurred),
        "batch": (torch.rand(3, 24, 30, 2, generator=gen), torch.rand(3, 24, 30, 2, generator=gen)),
    }


@pytest.mark.parametrize("case", ["random", "structured_noise", "structured_blur", "batch"])
def test_ssim_matches_pytorch_msssim(case):
    a, b = _image_pairs()[case]
    expected = _msssim_reference(a, b, data_range=1, win_size=11, win_sigma=1.5)
    assert ssim(a, b).item() == pytest.approx(expected.item(), abs=1e-5)


def test_ssim_matches_pytorch_msssim_other_window_and_range():
    a, b = _image_pairs()["structured_noise"]
    expected = _msssim_reference(255 * a, 255 * b, data_range=255, win_size=7, win_sigma=2.0)
    assert ssim(255 * a, 255 * b, window=7, sigma=2.0, data_range=255).item() == pytest.approx(expected.item(),
                                                                                               abs=1e-5)


def test_ssim_of_identical_images_is_one():
    a = _structured(20, 24)
    assert ssim(a, a).item() == pytest.approx(1.0, abs=1e-6)


def test_ssim_decreases_with_noise():
    gen = torch.Generator().manual_seed(1)
    a = _structured(32, 32)
    noise = torch.randn(a.shape, generator=gen)
    values = [ssim(a, (a + s * noise).clamp(0, 1)).item() for s in (0.0, 0.02, 0.05, 0.1, 0.3)]
    assert all(hi > lo for hi, lo in zip(values, values[1:]))


def test_ssim_map_shape_and_small_image_error():
    a = torch.rand(2, 20, 25, 3)
    assert ssim_map(a, a, window=5).shape == (2, 3, 16, 21)
    with pytest.raises(ValueError, match="smaller than the 11-pixel window"):
        ssim(a[:, :10], a[:, :10])
    with pytest.raises(ValueError, match="differ in shape"):
        ssim(a, a[:1])


def test_ssim_gradcheck():
    gen = torch.Generator().manual_seed(2)
    a = torch.rand(7, 8, 2, generator=gen, dtype=torch.float64, requires_grad=True)
    b = torch.rand(7, 8, 2, generator=gen, dtype=torch.float64)
    assert torch.autograd.gradcheck(lambda x: ssim(x, b, window=5, sigma=1.0), (a,))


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


def test_depth_l1_skips_invalid_pixels():
    observed = torch.tensor([[1.0, 2.0, 0.0], [4.0, float("nan"), 0.0]])
    rendered = torch.tensor([[1.5, 1.0, 9.0], [4.0, 7.0, 3.0]], requires_grad=True)
    loss = depth_l1(rendered, observed)
    assert loss.item() == pytest.approx((0.5 + 1.0 + 0.0) / 3)
    loss.backward()
    expected_grad = torch.tensor([[1.0, -1.0, 0.0], [0.0, 0.0, 0.0]]) / 3
    torch.testing.assert_close(rendered.grad, expected_grad)


def test_depth_l1_mask_and_batch():
    observed = torch.full((2, 4, 5), 2.0)
    rendered = observed + torch.arange(2.0).reshape(2, 1, 1)
    mask = torch.zeros(4, 5, dtype=torch.bool)
    mask[0, 0] = True
    assert depth_l1(rendered, observed).item() == pytest.approx(0.5)
    assert depth_l1(rendered, observed, mask=mask).item() == pytest.approx(0.5)
    assert depth_l1(rendered[0], observed[0], mask=mask).item() == 0.0
    assert depth_l1(rendered, torch.zeros_like(observed)).item() == 0.0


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
    a = _structured(24, 30)
    b = (a + 0.15 * torch.randn(a.shape, generator=gen)).clamp(0, 1)
    mask = torch.zeros(24, 30, dtype=torch.bool)
    mask[3:17, 8:25] = True  # partly within 5 px of the border: those centres have no full window
    ys, xs = torch.nonzero(mask[5:19, 5:25], as_tuple=True)
    values = [v for y, x in zip(ys + 5, xs + 5)
              for v in _local_ssim_brute_force(a.double().numpy(), b.double().numpy(), int(y), int(x))]
    assert abs(float(ssim_masked(a, b, mask)) - np.mean(values)) < 1e-5
    assert abs(float(ssim_masked(a, b, torch.ones(24, 30, dtype=torch.bool))) - float(ssim(a, b))) < 1e-6
    assert torch.isnan(ssim_masked(a, b, torch.zeros(24, 30, dtype=torch.bool)))
