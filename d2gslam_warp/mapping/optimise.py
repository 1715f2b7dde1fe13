"""Keyframe optimisation of the static map (paper Sec. 3.C, static part; losses of Sec. 3.E).

After each new keyframe, ``iterations`` Adam steps: each step renders the new keyframe or one of
up to ``window`` earlier keyframes (alternating: the new keyframe every other step, a random
earlier one otherwise) and minimises ``lambda_c L_c + lambda_d L_d`` with
``L_c = (1 - w) L1 + w (1 - SSIM)`` (w = ssim_weight) and ``L_d`` the L1 of the rendered expected
depth over valid pixels, both over the keyframe's static pixels only. Learning rates per parameter
group from the config. Every ``densify_every`` steps (before the last) the coarse Gaussians on the
new keyframe's under-fit pixels are split and those pixels receive new Gaussians
(``expansion.densify``), and the optimiser starts afresh over the grown map.

The steps between read nothing back from the device (``MapSteps.step``): the renders share a
pair buffer (``render/pairs.py``) sized by the first, a step whose loss is not finite or whose
render lost pairs is skipped by fused Adam on the device, and the buffer may grow every
``CHECK_EVERY`` steps (one readback).
"""

import torch
from torch import Tensor

from d2gslam_warp.config import MappingConfig
from d2gslam_warp.cuda_graph import StepGraph
from d2gslam_warp.gaussians.static import StaticMap
from d2gslam_warp.losses import color_loss, depth_l1
from d2gslam_warp.mapping.expansion import densify
from d2gslam_warp.mapping.keyframes import Keyframe
from d2gslam_warp.observation import Observation
from d2gslam_warp.render import PairBuffer, render

CHECK_EVERY = 10
"""Steps between the readbacks that let an optimisation loop's pair buffer grow."""


def mapping_loss(static: StaticMap, kf: Keyframe, cfg: MappingConfig,
                 pairs: PairBuffer | None = None) -> tuple[Tensor, Tensor | None]:
    """``lambda_c L_c + lambda_d L_d`` of one keyframe rendered from the map, and the render's
    ``fits`` (None without ``pairs``)."""
    out = render(kf.obs.camera(kf.T_cw), static.gaussians(), pairs=pairs)
    color, target = out.color, kf.obs.rgb
    if kf.static_pixels is not None:
        # pixels of moving content are compared with the render itself: no L1 error there, and SSIM
        # windows across the mask border see only the static side's mismatch
        keep = kf.static_pixels[..., None]
        target = torch.where(keep, target, color.detach())
    l_color = color_loss(color, target, cfg.ssim_weight)
    l_depth = depth_l1(out.expected_depth(), kf.obs.depth, kf.static_pixels)
    return cfg.lambda_color * l_color + cfg.lambda_depth * l_depth, out.fits


def fixed_keyframe(like: Keyframe) -> Keyframe:
    """A keyframe of fixed tensors shaped like ``like``'s (every pixel static): what a captured
    step reads, each step's keyframe copied in with :func:`load_keyframe`."""
    obs = like.obs
    fixed = Observation(like.index, obs.timestamp, torch.empty_like(obs.rgb), torch.empty_like(obs.depth),
                        obs.intrinsics)
    return Keyframe(like.index, fixed, torch.empty_like(like.T_cw), torch.ones_like(obs.depth, dtype=torch.bool))


def load_keyframe(fixed: Keyframe, kf: Keyframe) -> None:
    """Copy ``kf``'s images, pose and static pixels (all, when it has none) into ``fixed``."""
    fixed.obs.rgb.copy_(kf.obs.rgb)
    fixed.obs.depth.copy_(kf.obs.depth)
    fixed.T_cw.copy_(kf.T_cw)
    if kf.static_pixels is None:
        fixed.static_pixels.fill_(True)
    else:
        fixed.static_pixels.copy_(kf.static_pixels)


class MapSteps:
    """The keyframe optimisation between its steps: the map's optimiser and the renders' pair
    buffer. ``keyframes[-1]`` is the new keyframe, the ``cfg.window`` before it the window. With
    ``cfg.cuda_graphs`` on a CUDA map the steps are replayed from a CUDA graph (``cuda_graph.py``),
    which reads the step's keyframe from fixed tensors; a keyframe without static pixels is read
    with all of its pixels static, which gives the same loss."""

    def __init__(self, static: StaticMap, keyframes: list[Keyframe], cfg: MappingConfig,
                 generator: torch.Generator):
        self._static, self._cfg, self._generator = static, cfg, generator
        self._new = keyframes[-1]
        self._window = keyframes[-1 - cfg.window:-1]
        self._anchor = len(keyframes) - 1
        self._graphs = cfg.cuda_graphs and static.device.type == "cuda"
        self._fixed = fixed_keyframe(self._new) if self._graphs else None
        self._restart()

    def step(self, step: int) -> Tensor:
        """Optimisation step ``step`` (the new keyframe or a window keyframe, ``replayed``); no
        host sync once the pair buffer is sized. Returns [] the loss, NaN if the step was skipped."""
        past = replayed(step, len(self._window), self._generator)
        kf = self._new if past is None else self._window[past]
        if self._graph is None:
            return self._step_on(kf)
        load_keyframe(self._fixed, kf)
        return self._graph()

    @property
    def replaying(self) -> bool:
        """Whether the steps are replayed from a captured CUDA graph now."""
        return self._graph is not None and self._graph.captured

    def densify(self) -> None:
        """Grow the map at the new keyframe's under-fit pixels; a grown map gets a fresh optimiser,
        pair buffer and graph."""
        new = self._new
        if densify(self._static, new.obs, new.T_cw, new.static_pixels, self._cfg, self._generator, self._anchor):
            self._restart()

    def grow(self) -> None:
        """Let the pair buffer grow (one readback); a grown buffer needs a new graph."""
        if self.pairs.grow() and self._graph is not None:
            self._graph = StepGraph(lambda: self._step_on(self._fixed), self._static.device)

    def _restart(self) -> None:
        self.optimiser = map_optimiser(self._static, self._cfg, capturable=self._graphs)
        self.pairs = PairBuffer()
        self._graph = StepGraph(lambda: self._step_on(self._fixed), self._static.device) if self._graphs else None

    def _step_on(self, kf: Keyframe) -> Tensor:
        loss, fits = mapping_loss(self._static, kf, self._cfg, self.pairs)
        ran = masked_step(self.optimiser, loss, fits, self._static.colors)
        loss = loss.detach()
        return torch.where(ran, loss, torch.full_like(loss, float("nan")))


def optimise_map(static: StaticMap, keyframes: list[Keyframe], cfg: MappingConfig,
                 generator: torch.Generator) -> float:
    """Run the keyframe optimisation; ``keyframes[-1]`` is the new one. Returns the last loss
    (NaN when the last step was skipped: its loss was not finite)."""
    steps = MapSteps(static, keyframes, cfg, generator)
    loss = None
    for step in range(cfg.iterations):
        if cfg.densify_every and step and step % cfg.densify_every == 0:
            steps.densify()
        elif step and step % CHECK_EVERY == 0:
            steps.grow()
        loss = steps.step(step)
    return float("nan") if loss is None else float(loss)


def map_optimiser(static: StaticMap, cfg: MappingConfig, capturable: bool = False) -> torch.optim.Adam:
    """Adam over the static map's parameters at the configured learning rates (:func:`adam`)."""
    return adam(static.parameters(), {"means": cfg.lr_means, "log_scales": cfg.lr_scales, "quats": cfg.lr_rotation,
                                      "opacity_logits": cfg.lr_opacity, "colors": cfg.lr_color}, capturable)


def adam(params: dict[str, Tensor], lrs: dict[str, float], capturable: bool = False) -> torch.optim.Adam:
    """Fused Adam over the named parameter tensors, one group (learning rate) per name in ``lrs``
    (fused: it can skip a step on the device, :func:`masked_step`); ``capturable`` (CUDA only)
    lets a CUDA graph capture its steps."""
    return torch.optim.Adam([{"params": [params[name]], "lr": lr} for name, lr in lrs.items()], fused=True,
                            capturable=capturable)


def replayed(step: int, past: int, generator: torch.Generator) -> int | None:
    """Which frame a step optimises: None for the newest one (every even step, and every step when
    there are no ``past`` frames), else the index of a random one among the ``past``."""
    if past and step % 2 == 1:
        return int(torch.randint(past, (1,), generator=generator))
    return None


def masked_step(optimiser: torch.optim.Adam, loss: Tensor, fits: Tensor | None, colors: Tensor) -> Tensor:
    """One step of a fused Adam (:func:`adam`) on ``loss``, then ``colors`` clamped to [0, 1], all
    on the device: the step is skipped (parameters, moments and step count unchanged) when the
    loss is not finite (one bad render cannot poison the map) or ``fits`` ([] bool) says its
    render lost pairs. Fused Adam skips on its ``found_inf`` flag, the one mixed-precision
    gradient scaling sets. Returns [] bool whether the step ran."""
    usable = torch.isfinite(loss) if fits is None else torch.isfinite(loss) & fits
    optimiser.zero_grad()
    loss.backward()
    optimiser.found_inf = (~usable).to(torch.float32)
    optimiser.step()
    with torch.no_grad():
        colors.clamp_(0.0, 1.0)
    return usable
