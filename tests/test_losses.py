"""Training losses: SSIM against pytorch-msssim, masked depth L1, and the mapping colour loss and the
tracking loss against hand computations."""

import cv2
import numpy as np
import pytest
import torch

from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.losses import color_loss, depth_l1, photometric_geometric_loss, ssim, ssim_map
from d2gslam_warp.observation import Observation
from d2gslam_warp.render.types import RenderOutput


def structured(h: int, w: int) -> torch.Tensor:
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
    noisy = structured(40, 52)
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
    a = structured(20, 24)
    assert ssim(a, a).item() == pytest.approx(1.0, abs=1e-6)


def test_ssim_decreases_with_noise():
    gen = torch.Generator().manual_seed(1)
    a = structured(32, 32)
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


def test_color_loss_weighs_l1_and_ssim():
    a, b = _image_pairs()["structured_noise"]
    l1 = float(np.abs(a.double().numpy() - b.double().numpy()).mean())
    reference_ssim = _msssim_reference(a, b, data_range=1, win_size=11, win_sigma=1.5).item()
    assert color_loss(a, b, 0.0).item() == pytest.approx(l1, abs=1e-6)
    assert color_loss(a, b, 1.0).item() == pytest.approx(1.0 - reference_ssim, abs=1e-5)
    assert color_loss(a, b, 0.2).item() == pytest.approx(0.8 * l1 + 0.2 * (1.0 - reference_ssim), abs=1e-5)
    assert color_loss(a, a, 0.2).item() == pytest.approx(0.0, abs=1e-6)


def _tracking_case() -> tuple[Observation, RenderOutput, torch.Tensor]:
    """A 2x3 frame and render, and a mask leaving out pixel (1, 2). Of the rest, (0, 2) has no depth
    and (1, 0) an alpha below 0.1, so the loss uses (0, 0), (0, 1) and (1, 1)."""
    rgb = torch.full((2, 3, 3), 0.5)
    depth = torch.tensor([[1.0, 2.0, 0.0], [4.0, 1.0, 3.0]])
    obs = Observation(0, 0.0, rgb, depth, Intrinsics(1.0, 1.0, 1.0, 0.5, 3, 2))
    color = rgb + torch.tensor([[[0.1, -0.2, 0.0], [0.05, 0.05, 0.05], [0.4, 0.4, 0.4]],
                                [[0.4, 0.4, 0.4], [-0.4, 0.1, 0.1], [0.4, 0.4, 0.4]]])
    alpha = torch.tensor([[0.5, 1.0, 1.0], [0.05, 0.8, 1.0]])
    expected_depth = torch.tensor([[1.5, 2.0, 9.0], [9.0, 0.7, 9.0]])
    out = RenderOutput(color.requires_grad_(), expected_depth * alpha, alpha)
    mask = torch.ones(2, 3, dtype=torch.bool)
    mask[1, 2] = False
    return obs, out, mask


def test_photometric_geometric_loss_by_hand():
    obs, out, mask = _tracking_case()
    loss, used = photometric_geometric_loss(obs, out, 0.1, 0.9, 0.1, mask)
    color_l1 = (0.3 + 0.15 + 0.6) / 3  # absolute errors summed over channels, mean over the pixels used
    depth_l1_m = (0.5 + 0.0 + 0.3) / 3
    assert used == 3
    assert loss.item() == pytest.approx(0.9 * color_l1 + 0.1 * depth_l1_m, abs=1e-6)
    loss.backward()
    sign = torch.sign(out.color.detach() - obs.rgb)
    expected_grad = torch.zeros(2, 3, 3)
    for v, u in ((0, 0), (0, 1), (1, 1)):
        expected_grad[v, u] = 0.9 * sign[v, u] / 3
    torch.testing.assert_close(out.color.grad, expected_grad)
    assert photometric_geometric_loss(obs, out, 0.1, 0.9, 0.1)[1] == 4


def test_photometric_geometric_loss_without_pixels_is_an_attached_zero():
    obs, out, _ = _tracking_case()
    loss, used = photometric_geometric_loss(obs, out, 0.1, 0.9, 0.1, torch.zeros(2, 3, dtype=torch.bool))
    assert used == 0 and loss.item() == 0.0 and loss.requires_grad
