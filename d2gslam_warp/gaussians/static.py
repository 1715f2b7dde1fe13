"""The static map: 3D Gaussians whose raw parameters are optimised with torch Adam."""

import math

import torch
from torch import Tensor

from d2gslam_warp.gaussians.parameters import GaussianParameters
from d2gslam_warp.geometry.rotation import matrix_to_quat, quat_multiply, quat_to_matrix
from d2gslam_warp.render import STATIC_SHAPES
from d2gslam_warp.render.types import StaticGaussians

SPLIT_SHRINK = 1.6
"""A split Gaussian's children are this many times narrower (3D Gaussian splatting's factor)."""


class StaticMap(GaussianParameters):
    """Static 3D Gaussians held as leaf tensors (requires_grad) on one device.

    Parameters follow :class:`d2gslam_warp.render.types.StaticGaussians`: means [N,3] world
    metres, log_scales [N,3] log std-devs, quats [N,4] (w,x,y,z), opacity_logits [N], colors [N,3]
    RGB in [0, 1]. Adding or removing Gaussians replaces the tensors, so an optimiser must be
    created after the map changes.

    Each Gaussian is anchored to the keyframe that added it (``anchor`` [N] int64, index into the
    run's keyframes; -1: none): when bundle adjustment moves a keyframe, its Gaussians move with it
    (:meth:`follow`).
    """

    SHAPES = STATIC_SHAPES
    TAGS = {"anchor": -1}

    def gaussians(self) -> StaticGaussians:
        """The current parameters as the renderer's input (shares the tensors)."""
        return StaticGaussians(*(getattr(self, f) for f in self.SHAPES))

    def add(self, means: Tensor, sigmas: Tensor, colors: Tensor, opacity: float, anchor: int = -1) -> None:
        """Append isotropic Gaussians.

        Args:
            means: [M, 3] world positions, metres.
            sigmas: [M] standard deviations, metres.
            colors: [M, 3] RGB in [0, 1].
            opacity: initial opacity in (0, 1) of every new Gaussian.
            anchor: the keyframe they belong to (-1: none).
        """
        m = means.shape[0]
        f32 = dict(dtype=torch.float32, device=self.device)
        self.append({
            "means": means,
            "log_scales": torch.log(sigmas.to(**f32))[:, None].expand(m, 3),
            "quats": torch.tensor([1.0, 0.0, 0.0, 0.0], **f32).expand(m, 4),
            "opacity_logits": torch.full((m,), logit(opacity), **f32),
            "colors": colors,
            "anchor": torch.full((m,), anchor),
        })

    def follow(self, motion: Tensor) -> int:
        """Move every anchored Gaussian rigidly with its keyframe; returns how many moved.

        Args:
            motion: [K, 4, 4] world-frame motion of each keyframe, ``T_wc_new @ inverse(T_wc_old)``
                (identity for a keyframe that stayed).
        """
        k = motion.shape[0]
        moved = (self.anchor >= 0) & (self.anchor < k)
        if not bool(moved.any()):
            return 0
        M = motion.to(torch.float32)[self.anchor[moved]]
        with torch.no_grad():
            means, quats = self.means.detach().clone(), self.quats.detach().clone()
            means[moved] = (M[:, :3, :3] @ means[moved, :, None])[..., 0] + M[:, :3, 3]
            quats[moved] = quat_multiply(matrix_to_quat(M[:, :3, :3]), quats[moved])
        self.means, self.quats = means.requires_grad_(True), quats.requires_grad_(True)
        return int(moved.sum())

    def split(self, mask: Tensor, children: int, generator: torch.Generator) -> int:
        """Replace each Gaussian where ``mask`` [N] bool holds by ``children`` drawn from it: each
        child's mean a sample of the parent's distribution, its standard deviations the parent's
        divided by ``SPLIT_SHRINK``, its rotation, opacity, colour and anchor the parent's (a
        Gaussian too coarse for the texture it covers, as in 3D Gaussian splatting's densification).
        ``generator``: random source (CPU) of the samples. Returns how many Gaussians were split."""
        if not bool(mask.any()):
            return 0
        parent = self.take(mask)
        n = parent["means"].shape[0]
        noise = torch.randn((children, n, 3), generator=generator).to(self.device)
        offsets = (quat_to_matrix(parent["quats"]) @ (parent["log_scales"].exp() * noise)[..., None])[..., 0]

        def repeated(t: Tensor) -> Tensor:
            return t.expand(children, *t.shape).reshape(children * n, *t.shape[1:])

        self.append({"means": (parent["means"] + offsets).reshape(children * n, 3),
                     "log_scales": repeated(parent["log_scales"]) - math.log(SPLIT_SHRINK),
                     **{name: repeated(parent[name]) for name in ("quats", "opacity_logits", "colors", "anchor")}})
        return n

    def prune(self, min_opacity: float, max_scale: float) -> int:
        """Remove nearly transparent and oversized Gaussians; returns how many were removed."""
        with torch.no_grad():
            opacity = torch.sigmoid(self.opacity_logits)
            largest = torch.exp(self.log_scales).amax(dim=1)
            mask = (opacity >= min_opacity) & (largest <= max_scale)
        return self.keep(mask)


def logit(p: float) -> float:
    """The opacity logit of opacity ``p`` in (0, 1)."""
    return math.log(p / (1.0 - p))
