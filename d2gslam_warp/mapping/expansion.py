"""New Gaussians from the pixels of a frame: the first frame, what a keyframe newly sees, and where
the map under-fits a keyframe (densification)."""

import torch
from torch import Tensor

from d2gslam_warp.config import MappingConfig
from d2gslam_warp.gaussians.static import StaticMap
from d2gslam_warp.geometry.se3 import se3_inverse
from d2gslam_warp.observation import Observation
from d2gslam_warp.render import render
from d2gslam_warp.render.types import RenderOutput
from d2gslam_warp.resolution import area_at_resolution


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


def densify(static: StaticMap, obs: Observation, T_cw: Tensor, static_pixels: Tensor | None, cfg: MappingConfig,
            generator: torch.Generator, anchor: int = -1) -> int:
    """Add Gaussians at a share of a keyframe's under-fit pixels (:func:`underfit_pixels`).

    Texture finer than the spacing of the seeded Gaussians cannot be fitted by optimisation alone:
    the new Gaussians, one per ``cfg.densify_downsample`` under-fit pixels at 640x480 (scaled with
    the image area), sit on the observed surface with the pixel's colour, and are sized for that
    finer spacing (:func:`add_at_rate`).

    Args:
        static: the map to extend.
        obs: the keyframe; ``T_cw``: [4, 4] its world-to-camera pose.
        static_pixels: [H, W] bool its static pixels (None: all).
        cfg: ``densify_error``, ``densify_downsample``, ``initial_opacity`` and the size cap
            ``max_gaussians``.
        generator: random source (CPU) of the subsampling.
        anchor: the keyframe's index (the new Gaussians' anchor; -1: none).

    Returns:
        The number of Gaussians added.
    """
    with torch.no_grad():
        rendered = render(obs.camera(T_cw), static.gaussians())
    candidates = underfit_pixels(rendered, obs, static_pixels, cfg.densify_error)
    return add_at_rate(static, obs, se3_inverse(T_cw), candidates, cfg.densify_downsample, cfg, generator, anchor)


def add_at_rate(static: StaticMap, obs: Observation, T_wc: Tensor, candidates: Tensor, downsample_640: int,
                cfg: MappingConfig, generator: torch.Generator, anchor: int = -1) -> int:
    """:func:`add_pixels` at one candidate in ``downsample_640`` at 640x480 (scaled with the image
    area), with ``cfg.initial_opacity``, within the map's size cap ``cfg.max_gaussians``;
    ``T_wc`` [4, 4] camera-to-world, ``anchor`` the keyframe's index. Returns the number added."""
    k = obs.intrinsics
    return add_pixels(static, obs, T_wc, candidates, area_at_resolution(downsample_640, k.width, k.height),
                      cfg.initial_opacity, generator, max(0, cfg.max_gaussians - len(static)), anchor)
