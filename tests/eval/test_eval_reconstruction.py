"""Per-frame render scores, their means over a run, and the dynamic map's cover of the background."""

import math

import numpy as np
import pytest
import torch

from d2gslam_warp.eval.image import psnr, ssim_masked
from d2gslam_warp.eval.reconstruction import frame_scores, mean_scores, spread_on_background
from d2gslam_warp.losses import ssim


def test_whole_image_and_region_scores():
    g = torch.Generator().manual_seed(0)
    rgb = torch.rand(30, 40, 3, generator=g)
    rendered = rgb.clone()
    region = torch.zeros(30, 40, dtype=torch.bool)
    region[10:20, 10:30] = True
    rendered[region] = (rendered[region] + 0.2).clamp(0, 1)  # errors only inside the region
    s = frame_scores(rendered, rgb, region)
    assert s["psnr_db"] == float(psnr(rendered, rgb))
    assert s["ssim"] == float(ssim(rendered, rgb))
    assert s["dynamic_psnr_db"] < s["psnr_db"]  # the same error over fewer pixels
    assert s["dynamic_ssim"] < s["ssim"] < 1.0
    assert s["static_psnr_db"] == math.inf  # no error outside the region
    assert s["static_ssim"] == float(ssim_masked(rendered, rgb, ~region))
    assert s["ssim"] < s["static_ssim"] < 1.0  # windows near the region see some of its error
    no_region = frame_scores(rendered, rgb, None)
    assert math.isnan(no_region["dynamic_psnr_db"])
    assert (no_region["static_psnr_db"], no_region["static_ssim"]) == (s["psnr_db"], s["ssim"])
    assert math.isnan(frame_scores(rendered, rgb, torch.zeros_like(region))["dynamic_ssim"])


def test_means_skip_frames_without_a_region():
    frames = [{"psnr_db": 20.0, "ssim": 0.5, "dynamic_psnr_db": 10.0, "dynamic_ssim": 0.2, "static_psnr_db": 24.0,
               "static_ssim": 0.6},
              {"psnr_db": 30.0, "ssim": 0.7, "dynamic_psnr_db": math.nan, "dynamic_ssim": math.nan,
               "static_psnr_db": 30.0, "static_ssim": 0.7}]
    m = mean_scores(frames)
    assert m == pytest.approx({"render_psnr_db": 25.0, "render_ssim": 0.6, "render_dynamic_psnr_db": 10.0,
                               "render_dynamic_ssim": 0.2, "render_static_psnr_db": 27.0,
                               "render_static_ssim": 0.65, "render_dynamic_frames": 1})
    assert mean_scores(frames[1:])["render_dynamic_psnr_db"] is None


def test_spread_on_background_averages_the_dynamic_alpha_beyond_the_grown_region():
    """The mean of the alpha over the pixels more than ``margin`` pixels (Chebyshev distance, numpy)
    from every region pixel; over every pixel without a region; 0 when the region covers all."""
    g = torch.Generator().manual_seed(0)
    alpha = torch.rand(24, 32, generator=g)
    region = torch.zeros(24, 32, dtype=torch.bool)
    region[5:9, 10:20] = True
    region[20, 3] = True
    rows, cols = np.nonzero(region.numpy())
    v, u = np.mgrid[0:24, 0:32]
    distance = np.min(np.maximum(np.abs(v[..., None] - rows), np.abs(u[..., None] - cols)), axis=-1)
    expected = alpha.numpy()[distance > 2].mean()
    assert spread_on_background(alpha, region, 2) == pytest.approx(float(expected), rel=1e-6)
    assert spread_on_background(alpha, None, 2) == pytest.approx(float(alpha.mean()), rel=1e-6)
    assert spread_on_background(alpha, torch.ones(24, 32, dtype=torch.bool), 2) == 0.0
