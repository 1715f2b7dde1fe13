"""How well the final maps reproduce the input frames: PSNR and SSIM of every frame rendered
(static and dynamic Gaussians at the frame's estimated pose and time) against its colour image,
over the whole image, over the frame's moving region and over the rest of the image (its static
region); and how far the dynamic map alone covers the background."""

import math
import statistics

import torch
from torch import Tensor

from d2gslam_warp.eval.image import psnr, ssim_masked
from d2gslam_warp.losses import depth_l1, ssim
from d2gslam_warp.observation import Observation
from d2gslam_warp.render import StaticGaussians, render
from d2gslam_warp.separation.morphology import dilate

KEYS = ("psnr_db", "ssim", "dynamic_psnr_db", "dynamic_ssim", "static_psnr_db", "static_ssim")


def frame_scores(rendered: Tensor, rgb: Tensor, region: Tensor | None) -> dict[str, float]:
    """Scores of one frame; ``rendered`` and ``rgb`` [H, W, 3] in [0, 1], ``region`` [H, W] bool
    moving pixels (or None): the dynamic scores are NaN without a region, the static ones (outside
    the region) equal the whole image's then."""
    image = rendered.detach().clamp(0, 1)
    whole = {"psnr_db": float(psnr(image, rgb)), "ssim": float(ssim(image, rgb))}
    scores = {**whole, "dynamic_psnr_db": math.nan, "dynamic_ssim": math.nan,
              "static_psnr_db": whole["psnr_db"], "static_ssim": whole["ssim"]}
    if region is not None and bool(region.any()):
        scores["dynamic_psnr_db"] = float(psnr(image, rgb, mask=region))
        scores["dynamic_ssim"] = float(ssim_masked(image, rgb, region))
        scores["static_psnr_db"] = float(psnr(image, rgb, mask=~region))
        scores["static_ssim"] = float(ssim_masked(image, rgb, ~region))
    return scores


def mean_scores(per_frame: list[dict[str, float]], prefix: str = "render_") -> dict[str, float | int | None]:
    """Means over frames of each score (the dynamic ones over the frames that have a finite one;
    None where no frame has one), keyed ``prefix + key``, and the number of frames with a
    dynamic score."""
    out: dict[str, float | int | None] = {}
    for key in KEYS:
        values = [s[key] for s in per_frame if math.isfinite(s[key])]
        out[prefix + key] = statistics.fmean(values) if values else None
    out[prefix + "dynamic_frames"] = sum(math.isfinite(s["dynamic_psnr_db"]) for s in per_frame)
    return out


def spread_on_background(dynamic_alpha: Tensor, region: Tensor | None, margin: int) -> float:
    """How far the dynamic map spreads over the background of one frame: the mean alpha of the
    dynamic Gaussians rendered alone (``dynamic_alpha`` [H, W] in [0, 1]) over the pixels outside
    the moving region ``region`` [H, W] bool grown by ``margin`` pixels (every pixel without a
    region); 0 when no dynamic Gaussian covers the background at all."""
    background = torch.ones_like(dynamic_alpha, dtype=torch.bool) if region is None else ~dilate(region, margin)
    if not bool(background.any()):
        return 0.0
    return float(dynamic_alpha.detach()[background].mean())


def render_quality(static: StaticGaussians, obs: Observation, T_cw: Tensor) -> tuple[float, float]:
    """(PSNR dB, depth L1 m) of the static Gaussians rendered at world-to-camera ``T_cw`` [4, 4]
    against the frame ``obs``, over the whole image and its valid depth."""
    with torch.no_grad():
        out = render(obs.camera(T_cw), static)
    return float(psnr(out.color.clamp(0, 1), obs.rgb)), float(depth_l1(out.expected_depth(), obs.depth))
