"""The Warp separable blur (on CPU and CUDA) against torch's grouped convolutions (values and gradients)."""

import pytest
import torch
from conftest import DEVICES

from d2gslam_warp.filtering import blur_valid, blur_valid_kernels, blur_valid_reference
from d2gslam_warp.losses import gaussian_window


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("shape, window", [((2, 3, 24, 31), 11), ((1, 1, 11, 11), 11), ((3, 2, 9, 40), 5)])
def test_blur_matches_grouped_convolutions(device, shape, window):
    """Values within 1e-6 and input gradients within 1e-5 of the reference, on random images
    and random output weights (every output and every input matters)."""
    gen = torch.Generator().manual_seed(sum(shape) + window)
    images = torch.rand(shape, generator=gen).to(device)
    weights = gaussian_window(window, 1.5, torch.float32, torch.device(device))
    out_shape = (*shape[:2], shape[2] - window + 1, shape[3] - window + 1)
    probe = torch.randn(out_shape, generator=gen).to(device)
    grads = []
    for blur in (blur_valid_kernels, blur_valid_reference):
        x = images.clone().requires_grad_(True)
        out = blur(x, weights)
        assert out.shape == out_shape and out.dtype == torch.float32
        (out * probe).sum().backward()
        grads.append((out.detach(), x.grad))
    (out, grad), (ref, ref_grad) = grads
    assert float((out - ref).abs().max()) < 1e-6
    assert float((grad - ref_grad).abs().max()) < 1e-5


def test_blur_checks_its_inputs_and_keeps_other_dtypes():
    weights = gaussian_window(5, 1.0, torch.float32, torch.device("cpu"))
    with pytest.raises(ValueError, match="smaller than the 5-tap window"):
        blur_valid(torch.rand(1, 1, 4, 9), weights)
    with pytest.raises(ValueError, match="differ in dtype"):
        blur_valid(torch.rand(1, 1, 9, 9, dtype=torch.float64), weights)
    with pytest.raises(ValueError, match=r"\[B, C, H, W\]"):
        blur_valid(torch.rand(9, 9), weights)
    x = torch.rand(1, 2, 9, 9, dtype=torch.float64)
    w64 = weights.double()
    assert torch.equal(blur_valid(x, w64), blur_valid_reference(x, w64))
    with pytest.raises(ValueError, match="float32"):
        blur_valid_kernels(x, w64)
