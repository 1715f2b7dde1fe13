"""The dynamic map: 4D Gaussians (space and time) of moving content, optimised with torch Adam.

Times are seconds since the sequence's first frame (float32 cannot hold Unix timestamps to the
millisecond). A new 4D Gaussian has identity rotors (``l = r = 1``), so its space and time axes
are uncoupled: it does not move, and it fades in and out around its time centre with standard
deviation ``time_sigma``. Optimisation couples them (a rotor pair that mixes t into x, y, z), which
makes it move with velocity ``b / c`` (see :mod:`d2gslam_warp.render.types`). A Gaussian added
for new moving content has a birth time, before which it is not drawn (the frames before it never
constrained it); one converted from the static map has none (-inf): the object was there before.
"""

import math

import torch
from torch import Tensor

from d2gslam_warp.gaussians.parameters import GaussianParameters
from d2gslam_warp.gaussians.static import logit
from d2gslam_warp.render import DYNAMIC_SHAPES, slice_dynamic
from d2gslam_warp.render.types import DynamicGaussians

IDENTITY = (1.0, 0.0, 0.0, 0.0)


def conjugate(q: Tensor) -> Tensor:
    """[M, 4] quaternion conjugates (w, -x, -y, -z)."""
    return q * q.new_tensor([1.0, -1.0, -1.0, -1.0])


class DynamicMap(GaussianParameters):
    """Dynamic 4D Gaussians held as leaf tensors (requires_grad) on one device.

    Parameters follow :class:`d2gslam_warp.render.types.DynamicGaussians`, with the 4D mean held
    as two tensors so that space and time get their own learning rates: positions [M,3] world
    metres and times [M] seconds; log_scales [M,4] log std-devs over (x, y, z, t), rotors_left
    and rotors_right [M,4] (w,x,y,z), opacity_logits [M], colors [M,3] RGB in [0, 1]; and the tag
    births [M] float32 seconds (not optimised; -inf: drawn at every time).
    """

    SHAPES = {"positions": (3,), "times": (), **{k: v for k, v in DYNAMIC_SHAPES.items() if k != "means"}}
    TAGS = {"births": -math.inf}

    @property
    def means(self) -> Tensor:
        """[M, 4] (x, y, z, t) means, differentiable with respect to positions and times."""
        return torch.cat([self.positions, self.times[:, None]], dim=1)

    def gaussians(self) -> DynamicGaussians:
        """The current parameters as the renderer's input."""
        return DynamicGaussians(self.means, *(getattr(self, f) for f in DYNAMIC_SHAPES if f != "means"),
                                births=self.births)

    def add(self, means: Tensor, time: float, sigmas: Tensor, time_sigma: float, colors: Tensor,
            opacity: float, birth: float = -math.inf) -> None:
        """Append still, isotropic 4D Gaussians centred at ``time``, drawn from ``birth`` on.

        Args:
            means: [M, 3] world positions, metres.
            time: time centre of every new Gaussian, seconds since the first frame.
            sigmas: [M] spatial standard deviations, metres.
            time_sigma: temporal standard deviation, seconds.
            colors: [M, 3] RGB in [0, 1].
            opacity: initial peak opacity in (0, 1).
            birth: the earliest time they are drawn, seconds (-inf: at every time).
        """
        m = means.shape[0]
        f32 = dict(dtype=torch.float32, device=self.device)
        log_sigmas = torch.log(sigmas.to(**f32))[:, None].expand(m, 3)
        self.append({
            "positions": means,
            "times": torch.full((m,), float(time), **f32),
            "log_scales": torch.cat([log_sigmas, torch.full((m, 1), math.log(time_sigma), **f32)], 1),
            "rotors_left": torch.tensor(IDENTITY, **f32).expand(m, 4),
            "rotors_right": torch.tensor(IDENTITY, **f32).expand(m, 4),
            "opacity_logits": torch.full((m,), logit(opacity), **f32),
            "colors": colors,
            "births": torch.full((m,), float(birth), **f32),
        })

    def add_from_static(self, static: dict[str, Tensor], time: float, time_sigma: float) -> None:
        """Append static 3D Gaussians (fields as taken from a :class:`StaticMap`) as 4D Gaussians
        centred at ``time`` that render, sliced at ``time``, exactly as they did: rotors
        ``(q, conj(q))`` rotate space by the 3D rotation q and keep time, so the 4D covariance is
        ``diag(R S^2 R^T, time_sigma^2)``, the slice has the 3D mean and covariance and the
        temporal weight there is 1."""
        m = static["means"].shape[0]
        f32 = dict(dtype=torch.float32, device=self.device)
        q = torch.nn.functional.normalize(static["quats"].to(**f32), dim=1)
        self.append({
            "positions": static["means"],
            "times": torch.full((m,), float(time), **f32),
            "log_scales": torch.cat([static["log_scales"].to(**f32),
                                     torch.full((m, 1), math.log(time_sigma), **f32)], dim=1),
            "rotors_left": q,
            "rotors_right": conjugate(q),
            "opacity_logits": static["opacity_logits"],
            "colors": static["colors"],
        })

    def velocities(self, at: float | None = None) -> Tensor:
        """[M, 3] velocity ``b / c`` of every Gaussian, metres per second, differentiable.

        The sliced mean ``mu_xyz + (t - mu_t) b / c`` is linear in t, so the velocity is the
        difference of the slices one second apart (the slicing kernel and its adjoint), taken from
        time ``at`` (seconds; None: the Gaussians' mean time, one readback), which should lie
        near their times to keep the difference precise."""
        g = self.gaussians()
        t0 = at if at is not None else float(self.times.detach().mean()) if len(self) else 0.0
        return slice_dynamic(g, t0 + 1.0)[0] - slice_dynamic(g, t0)[0]

    def prune(self, min_opacity: float) -> int:
        """Remove Gaussians whose peak opacity is below ``min_opacity``; returns how many."""
        with torch.no_grad():
            mask = torch.sigmoid(self.opacity_logits) >= min_opacity
        return self.keep(mask)
