"""Gauss-Newton tracking: align a frame to the latest keyframe's RGB-D image, to a render of the
map, or to the previous frame.

With ``tracking.photometric`` keyframe, the frame is aligned to the latest keyframe's own colour
and depth at its tracked pose (``align_to_frame``; recovery's odometry does the same against the
previous frame). With render, the map is rendered once at the pose the alignment starts from
(colour, expected depth, alpha), and the frame is aligned to its pixels with alpha above
``tracking.min_alpha``. Either way the alignment runs coarse to fine (``tracking/gauss_newton.py``)
with the frame as the reference: its pixels stay on their grid and the other image is sampled
where they land. The point-to-plane residuals are taken against a depth image (``SurfaceView``):
the latest keyframe's own depth (``tracking.geometry`` keyframe) or the render's. The loss
reported is ``lambda_c`` times the mean intensity error plus ``lambda_d`` times the mean depth
error of the pixels compared at the final pose; it decides whether the frame failed
(``tracking/stage.py``)."""

import functools
from dataclasses import dataclass

import torch
from torch import Tensor

from d2gslam_warp.config import TrackingConfig
from d2gslam_warp.geometry.se3 import se3_inverse, se3_orthonormalize
from d2gslam_warp.observation import Observation
from d2gslam_warp.render import RenderOutput
from d2gslam_warp.tracking.gauss_newton import Alignment, GaussNewtonAligner, Noise
from d2gslam_warp.tracking.pyramid import (
    Moving,
    Reference,
    Surface,
    level_sizes,
    moving_pyramid,
    reference_pyramid,
    surface_pyramid,
)
from d2gslam_warp.tracking.track import TrackingResult

MIN_PIXELS = 50
"""An alignment that compares fewer pixels than this has failed."""


def aligner(cfg: TrackingConfig) -> GaussNewtonAligner:
    """The aligner with the ``tracking`` settings' noise model."""
    return GaussNewtonAligner(Noise(cfg.sigma_color, cfg.sigma_depth, cfg.max_depth_gap, cfg.damping, MIN_PIXELS))


class FrameLevels:
    """A frame's pyramid as the reference of its alignments, built once per frame and per set of
    usable pixels, on first use (an Adam-tracked frame needs it only for recovery): the frame's
    pixels stay where they are and what it is compared with (a render, the previous frame) is
    sampled where they land, as the Adam tracker's loss compares them."""

    def __init__(self, obs: Observation, usable: Tensor | None, cfg: TrackingConfig):
        """``usable`` [H, W] bool: the frame's pixels that may take part (None: all)."""
        w, h = obs.intrinsics.width, obs.intrinsics.height
        self.sizes = level_sizes(w, h, max(len(cfg.levels), len(cfg.odometry_levels)), cfg.min_level_width)
        self.obs = obs
        self._usable = usable

    @functools.cached_property
    def levels(self) -> list[Reference]:
        """The reference pyramid, finest first."""
        obs, usable = self.obs, self._usable
        depth = obs.depth if usable is None else torch.where(usable, obs.depth, torch.zeros_like(obs.depth))
        return reference_pyramid(obs.rgb, depth, obs.intrinsics, self.sizes)


def loss_of(alignment: Alignment, cfg: TrackingConfig) -> float:
    """The tracking loss of an alignment (module docstring); inf when it compared too few pixels."""
    if alignment.pixels < MIN_PIXELS:
        return float("inf")
    return cfg.lambda_color * alignment.color_error + cfg.lambda_depth * alignment.depth_error


@dataclass
class SurfaceView:
    """A depth image the geometric residuals are taken against, and where it was seen from.

    Attributes:
        levels: its pyramid at the frame's sizes.
        T_cw: [4, 4] world-to-camera pose of its camera.
    """

    levels: list[Surface]
    T_cw: Tensor

    @classmethod
    def of(cls, depth: Tensor, usable: Tensor | None, T_cw: Tensor, frame: "FrameLevels") -> "SurfaceView":
        """``depth`` [H, W] metres seen from ``T_cw`` [4, 4], its pixels in ``usable`` [H, W] bool
        (None: all), at ``frame``'s pyramid sizes."""
        return cls(surface_pyramid(depth, usable, frame.obs.intrinsics, frame.sizes), T_cw)


def keyframe_surface(keyframe, frame: "FrameLevels", cfg: TrackingConfig) -> SurfaceView | None:
    """The latest keyframe's own depth (its static pixels, at its pose) as the surface of
    ``frame``'s geometric residuals with ``tracking.geometry`` keyframe; None (the render's depth)
    otherwise, or when the keyframe (a ``mapping.keyframes.Keyframe``, or None) has no images."""
    if cfg.geometry != "keyframe" or keyframe is None or keyframe.obs is None:
        return None
    return SurfaceView.of(keyframe.obs.depth, keyframe.static_pixels, keyframe.T_cw, frame)


def _result(frame: FrameLevels, moving: list[Moving], T_cw_moving: Tensor, surface: SurfaceView, T_cw_init: Tensor,
            cfg: TrackingConfig, iterations: list[int]) -> TrackingResult:
    """Align ``frame`` to the image ``moving`` seen from ``T_cw_moving`` [4, 4] and to ``surface``,
    from the frame's pose ``T_cw_init`` [4, 4]; the alignment finds frame camera -> moving camera."""
    M_init = T_cw_moving @ se3_inverse(T_cw_init)
    B = surface.T_cw @ se3_inverse(T_cw_moving)
    alignment = aligner(cfg).align(frame.levels, moving, surface.levels, B, M_init, iterations)
    T_cw = se3_orthonormalize(se3_inverse(alignment.M) @ T_cw_moving) if alignment.pixels else T_cw_init
    return TrackingResult(T_cw.detach(), alignment.iterations, loss_of(alignment, cfg), alignment.pixels)


def align_to_render(frame: FrameLevels, out: RenderOutput, T_cw_render: Tensor, T_cw_init: Tensor,
                    cfg: TrackingConfig, iterations: list[int], surface: SurfaceView | None = None) -> TrackingResult:
    """Align ``frame`` to the render ``out`` made at ``T_cw_render`` [4, 4], from ``T_cw_init`` [4, 4]
    (both world-to-camera); the render's pixels with alpha above ``cfg.min_alpha`` take part. The
    geometric residuals are taken against ``surface`` (None: the render's own depth)."""
    with torch.no_grad():
        covered = out.alpha > cfg.min_alpha
        moving = moving_pyramid(out.color.clamp(0, 1), covered, frame.obs.intrinsics, frame.sizes)
        if surface is None:
            surface = SurfaceView.of(out.expected_depth(), covered, T_cw_render, frame)
        return _result(frame, moving, T_cw_render, surface, T_cw_init, cfg, iterations)


def align_to_frame(frame: FrameLevels, other: Observation, other_usable: Tensor | None, T_cw_other: Tensor,
                   T_cw_init: Tensor, cfg: TrackingConfig, iterations: list[int]) -> TrackingResult:
    """Align ``frame`` to another frame's RGB-D image (the latest keyframe, or the previous frame
    for odometry), seen from ``T_cw_other`` [4, 4], its pixels in ``other_usable`` [H, W] bool
    (None: all) taking part, from ``T_cw_init`` [4, 4]; returns the frame's world-to-camera pose so
    found. ``iterations`` per pyramid level, coarsest first."""
    with torch.no_grad():
        moving = moving_pyramid(other.rgb, other_usable, other.intrinsics, frame.sizes)
        surface = SurfaceView.of(other.depth, other_usable, T_cw_other, frame)
        return _result(frame, moving, T_cw_other, surface, T_cw_init, cfg, iterations)
