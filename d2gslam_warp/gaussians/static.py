"""The static map: 3D Gaussians whose raw parameters are optimised with torch Adam."""

import math

import torch
from torch import Tensor

from d2gslam_warp.render.types import StaticGaussians

FIELDS = ("means", "log_scales", "quats", "opacity_logits", "colors")


class StaticMap:
    """Static 3D Gaussians held as leaf tensors (requires_grad) on one device.

    Parameters follow :class:`d2gslam_warp.render.types.StaticGaussians`: means [N,3] world
    metres, log_scales [N,3] log std-devs, quats [N,4] (w,x,y,z), opacity_logits [N], colors [N,3]
    RGB in [0, 1]. Adding or removing Gaussians replaces the tensors, so an optimiser must be
    created after the map changes.
    """

    def __init__(self, device: torch.device | str):
        self.device = torch.device(device)
        f32 = dict(dtype=torch.float32, device=self.device)
        self.means = torch.zeros((0, 3), **f32)
        self.log_scales = torch.zeros((0, 3), **f32)
        self.quats = torch.zeros((0, 4), **f32)
        self.opacity_logits = torch.zeros((0,), **f32)
        self.colors = torch.zeros((0, 3), **f32)

    def __len__(self) -> int:
        return self.means.shape[0]

    def gaussians(self) -> StaticGaussians:
        """The current parameters as the renderer's input (shares the tensors)."""
        return StaticGaussians(*(getattr(self, f) for f in FIELDS))

    def parameters(self) -> dict[str, Tensor]:
        """Leaf parameter tensors by field name, for building an optimiser."""
        return {f: getattr(self, f) for f in FIELDS}

    def add(self, means: Tensor, sigmas: Tensor, colors: Tensor, opacity: float) -> None:
        """Append isotropic Gaussians.

        Args:
            means: [M, 3] world positions, metres.
            sigmas: [M] standard deviations, metres.
            colors: [M, 3] RGB in [0, 1].
            opacity: initial opacity in (0, 1) of every new Gaussian.
        """
        m = means.shape[0]
        f32 = dict(dtype=torch.float32, device=self.device)
        new = {
            "means": means.to(**f32),
            "log_scales": torch.log(sigmas.to(**f32))[:, None].expand(m, 3),
            "quats": torch.tensor([1.0, 0.0, 0.0, 0.0], **f32).expand(m, 4),
            "opacity_logits": torch.full((m,), math.log(opacity / (1.0 - opacity)), **f32),
            "colors": colors.to(**f32),
        }
        for f in FIELDS:
            setattr(self, f, torch.cat([getattr(self, f).detach(), new[f]]).contiguous().requires_grad_(True))

    def keep(self, mask: Tensor) -> int:
        """Keep only the Gaussians where ``mask`` [N] bool is True; returns how many were removed."""
        removed = int((~mask).sum())
        for f in FIELDS:
            setattr(self, f, getattr(self, f).detach()[mask].contiguous().requires_grad_(True))
        return removed

    def prune(self, min_opacity: float, max_scale: float) -> int:
        """Remove nearly transparent and oversized Gaussians; returns how many were removed."""
        with torch.no_grad():
            opacity = torch.sigmoid(self.opacity_logits)
            largest = torch.exp(self.log_scales).amax(dim=1)
            mask = (opacity >= min_opacity) & (largest <= max_scale)
        return self.keep(mask)
