"""New Gaussians from the pixels of a frame: the first frame, what a keyframe newly sees, and where
the map under-fits a keyframe (densification)."""

import torch
import torch.nn.functional as F
from torch import Tensor

from d2gslam_warp.config import MappingConfig
from d2gslam_warp.gaussians.static import StaticMap
from d2gslam_warp.geometry.se3 import se3_inverse
from d2gslam_warp.observation import Observation
from d2gslam_warp.render import render
from d2gslam_warp.render.types import RenderOutput
from d2gslam_warp.resolution import area_at_resolution, scale_to_resolution


def add_pixels(static: StaticMap, obs: Observation, T_wc: Tensor, candidates: Tensor, downsample: int,
               opacity: float, generator: torch.Generator, limit: int | None = None, anchor: int = -1) -> int:
    """Back-project a random 1/``downsample`` share of the candidate pixels into new Gaussians.

    Each new Gaussian sits at its pixel's depth, takes the pixel's colour, and is isotropic with a
    standard deviation of the mean spacing of the kept pixels at that depth
    (``sqrt(downsample) z / f``). Half that spacing leaves holes between randomly kept pixels
    (on fr1/xyz at 160x120 only 36 % of the first frame rendered with alpha > 0.95, against 59 %
    with the full spacing), and tracking only uses pixels the map covers.

    Args:
        static: the map to extend.
        obs: the frame.
        T_wc: [4, 4] camera-to-world pose of the frame.
        candidates: [H, W] bool pixels that may receive a Gaussian (valid depth is required too).
        downsample: keep one candidate in this many, chosen at random.
        opacity: initial opacity.
        generator: random source (on the CPU) of the subsampling.
        limit: add at most this many (a random subset of the kept pixels); None: no limit.
        anchor: the keyframe the new Gaussians belong to (:class:`StaticMap`; -1: none).

    Returns:
        The number of Gaussians added.
    """
    valid = candidates & (obs.depth > 0)
    chosen = torch.rand(valid.shape, generator=generator).to(valid.device) < 1.0 / downsample
    v, u = torch.nonzero(valid & chosen, as_tuple=True)
    if limit is not None and len(v) > limit:
        keep = torch.randperm(len(v), generator=generator)[:limit].to(v.device)
        v, u = v[keep], u[keep]
    if len(v) == 0:
        return 0
    means, footprints = backproject(obs, T_wc, v, u)
    finite = torch.isfinite(means).all(dim=1)
    static.add(means[finite], downsample ** 0.5 * footprints[finite], obs.rgb[v, u][finite], opacity, anchor)
    return int(finite.sum())


def backproject(obs: Observation, T_wc: Tensor, v: Tensor, u: Tensor) -> tuple[Tensor, Tensor]:
    """World points of pixels (row ``v``, column ``u``) [P] at their depths, with the frame at
    camera-to-world pose ``T_wc`` [4, 4].

    Returns:
        points [P, 3] world metres, and footprints [P]: the width of one pixel at that depth
        (``z / f``), metres.
    """
    k = obs.intrinsics
    z = obs.depth[v, u]
    points_c = torch.stack([(u.float() - k.cx) / k.fx * z, (v.float() - k.cy) / k.fy * z, z], dim=1)
    T = T_wc.detach()
    return points_c @ T[:3, :3].T + T[:3, 3], z / (0.5 * (k.fx + k.fy))


def unobserved_pixels(rendered: RenderOutput, obs: Observation, min_alpha: float, margin: float) -> Tensor:
    """[H, W] bool pixels the map does not explain: low rendered alpha, or observed surface nearer
    than the rendered one by more than ``margin`` metres."""
    alpha = rendered.alpha.detach()
    depth = rendered.expected_depth().detach()
    nearer = (obs.depth > 0) & (obs.depth < depth - margin)
    return (alpha < min_alpha) | nearer


def underfit_pixels(rendered: RenderOutput, obs: Observation, static_pixels: Tensor | None, max_error: float) -> Tensor:
    """[H, W] bool static pixels (``static_pixels`` [H, W] bool, None: all) with valid depth whose
    rendered colour differs from the observed one by more than ``max_error`` (mean absolute error
    over the channels, colours in [0, 1])."""
    error = (rendered.color.detach() - obs.rgb).abs().mean(dim=-1)
    underfit = (error > max_error) & (obs.depth > 0)
    return underfit if static_pixels is None else underfit & static_pixels


def coarse_on_underfit(static: StaticMap, rendered: RenderOutput, obs: Observation, T_cw: Tensor, underfit: Tensor,
                       min_pixels: float, margin: float) -> Tensor:
    """[N] bool: the Gaussians too coarse for where they lie, by a keyframe's render.

    A Gaussian is coarse when its centre projects into the image at ``T_cw`` [4, 4] (world-to-
    camera) in front of the rendered surface or within ``margin`` metres behind it (it is seen),
    its largest standard deviation spans more than ``min_pixels`` pixels there, and at least half
    of the pixels of the square around its centre pixel (side ``2 round(min_pixels) + 1``) are
    ``underfit`` ([H, W] bool).
    """
    k = obs.intrinsics
    with torch.no_grad():
        p = static.means.detach() @ T_cw[:3, :3].T + T_cw[:3, 3]
        z = p[:, 2]
        ahead = z > k.near
        zs = torch.where(ahead, z, torch.ones_like(z))
        u = torch.round(k.fx * p[:, 0] / zs + k.cx).long()
        v = torch.round(k.fy * p[:, 1] / zs + k.cy).long()
        inside = ahead & (u >= 0) & (u < k.width) & (v >= 0) & (v < k.height)
        u, v = u.clamp(0, k.width - 1), v.clamp(0, k.height - 1)
        radius = max(1, round(min_pixels))
        share = F.avg_pool2d(underfit[None, None].float(), 2 * radius + 1, stride=1, padding=radius,
                             count_include_pad=False)[0, 0]
        seen = z <= rendered.expected_depth()[v, u] + margin
        wide = static.log_scales.detach().exp().amax(dim=1) * (0.5 * (k.fx + k.fy)) / zs > min_pixels
        return inside & seen & wide & (share[v, u] >= 0.5)


def at_most(mask: Tensor, limit: int, generator: torch.Generator) -> Tensor:
    """[N] bool ``mask`` [N] bool, or a random ``limit`` of its set entries when it has more."""
    chosen = torch.nonzero(mask).flatten()
    if len(chosen) <= limit:
        return mask
    keep = chosen[torch.randperm(len(chosen), generator=generator)[:max(0, limit)].to(mask.device)]
    return torch.zeros_like(mask).index_fill_(0, keep, True)


def densify(static: StaticMap, obs: Observation, T_cw: Tensor, static_pixels: Tensor | None, cfg: MappingConfig,
            generator: torch.Generator, anchor: int = -1) -> int:
    """Split the Gaussians too coarse for a keyframe's under-fit pixels (:func:`underfit_pixels`)
    and add new ones at a share of those pixels.

    Texture finer than the spacing of the seeded Gaussians cannot be fitted by optimisation alone.
    A Gaussian wider than ``cfg.split_pixels`` (at 640x480, scaled with the image size) on
    under-fit pixels (:func:`coarse_on_underfit`) is split in two narrower ones
    (:meth:`StaticMap.split`; a random subset of them when the size cap ``cfg.max_gaussians``
    leaves less room). New Gaussians, one per ``cfg.densify_downsample`` under-fit pixels
    at 640x480 (scaled with the image area), sit on the observed surface with the pixel's colour,
    and are sized for that finer spacing (:func:`add_at_rate`).

    Args:
        static: the map to extend.
        obs: the keyframe; ``T_cw``: [4, 4] its world-to-camera pose.
        static_pixels: [H, W] bool its static pixels (None: all).
        cfg: ``densify_error``, ``densify_downsample``, ``initial_opacity`` and the size cap
            ``max_gaussians``.
        generator: random source (CPU) of the subsampling.
        anchor: the keyframe's index (the new Gaussians' anchor; -1: none).

    Returns:
        The number of Gaussians split or added.
    """
    with torch.no_grad():
        rendered = render(obs.camera(T_cw), static.gaussians())
    candidates = underfit_pixels(rendered, obs, static_pixels, cfg.densify_error)
    split = 0
    if cfg.split_pixels > 0:
        k = obs.intrinsics
        min_pixels = cfg.split_pixels * scale_to_resolution(k.width, k.height)
        coarse = coarse_on_underfit(static, rendered, obs, T_cw, candidates, min_pixels, cfg.new_surface_margin)
        split = static.split(at_most(coarse, cfg.max_gaussians - len(static), generator), 2, generator)
    return split + add_at_rate(static, obs, se3_inverse(T_cw), candidates, cfg.densify_downsample, cfg, generator,
                               anchor)


def add_at_rate(static: StaticMap, obs: Observation, T_wc: Tensor, candidates: Tensor, downsample_640: int,
                cfg: MappingConfig, generator: torch.Generator, anchor: int = -1) -> int:
    """:func:`add_pixels` at one candidate in ``downsample_640`` at 640x480 (scaled with the image
    area), with ``cfg.initial_opacity``, within the map's size cap ``cfg.max_gaussians``;
    ``T_wc`` [4, 4] camera-to-world, ``anchor`` the keyframe's index. Returns the number added."""
    k = obs.intrinsics
    return add_pixels(static, obs, T_wc, candidates, area_at_resolution(downsample_640, k.width, k.height),
                      cfg.initial_opacity, generator, max(0, cfg.max_gaussians - len(static)), anchor)
