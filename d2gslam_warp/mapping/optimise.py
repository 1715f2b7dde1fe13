"""Keyframe optimisation of the static map (paper Sec. 3.C, static part; losses of Sec. 3.E).

After each new keyframe, ``iterations`` Adam steps: each step renders the new keyframe or one of
up to ``window`` earlier keyframes (alternating: the new keyframe every other step, a random
earlier one otherwise) and minimises ``lambda_c L_c + lambda_d L_d`` with
``L_c = (1 - w) L1 + w (1 - SSIM)`` (w = ssim_weight) and ``L_d`` the L1 of the rendered expected
depth over valid pixels, both over the keyframe's static pixels only. Learning rates per parameter
group from the config. Every ``densify_every`` steps (before the last) the new keyframe's
under-fit pixels receive new Gaussians (``expansion.densify``) and the optimiser starts afresh
over the grown map.
"""

import torch
from torch import Tensor

from d2gslam_warp.config import MappingConfig
from d2gslam_warp.gaussians.static import StaticMap
from d2gslam_warp.losses import color_loss, depth_l1
from d2gslam_warp.mapping.expansion import densify
from d2gslam_warp.mapping.keyframes import Keyframe
from d2gslam_warp.render import render


def mapping_loss(static: StaticMap, kf: Keyframe, cfg: MappingConfig) -> Tensor:
    """``lambda_c L_c + lambda_d L_d`` of one keyframe rendered from the map."""
    out = render(kf.obs.camera(kf.T_cw), static.gaussians())
    color, target = out.color, kf.obs.rgb
    if kf.static_pixels is not None:
        # pixels of moving content are compared with the render itself: no L1 error there, and SSIM
        # windows across the mask border see only the static side's mismatch
        keep = kf.static_pixels[..., None]
        target = torch.where(keep, target, color.detach())
    l_color = color_loss(color, target, cfg.ssim_weight)
    l_depth = depth_l1(out.expected_depth(), kf.obs.depth, kf.static_pixels)
    return cfg.lambda_color * l_color + cfg.lambda_depth * l_depth


def optimise_map(static: StaticMap, keyframes: list[Keyframe], cfg: MappingConfig,
                 generator: torch.Generator) -> float:
    """Run the keyframe optimisation; ``keyframes[-1]`` is the new one. Returns the last loss
    (NaN when the last step was skipped: its loss was not finite)."""
    optimiser = map_optimiser(static, cfg)
    new = keyframes[-1]
    window = keyframes[-1 - cfg.window:-1]
    loss_value = float("nan")
    for step in range(cfg.iterations):
        if cfg.densify_every and step and step % cfg.densify_every == 0:
            if densify(static, new.obs, new.T_cw, new.static_pixels, cfg, generator, len(keyframes) - 1):
                optimiser = map_optimiser(static, cfg)
        past = replayed(step, len(window), generator)
        kf = new if past is None else window[past]
        loss = mapping_loss(static, kf, cfg)
        if step_if_finite(optimiser, loss, static.colors) and step == cfg.iterations - 1:
            loss_value = float(loss.detach())
    return loss_value


def map_optimiser(static: StaticMap, cfg: MappingConfig) -> torch.optim.Adam:
    """Adam over the static map's parameters at the configured learning rates."""
    return adam(static.parameters(), {"means": cfg.lr_means, "log_scales": cfg.lr_scales, "quats": cfg.lr_rotation,
                                      "opacity_logits": cfg.lr_opacity, "colors": cfg.lr_color})


def adam(params: dict[str, Tensor], lrs: dict[str, float]) -> torch.optim.Adam:
    """Adam over the named parameter tensors, one group (learning rate) per name in ``lrs``."""
    return torch.optim.Adam([{"params": [params[name]], "lr": lr} for name, lr in lrs.items()])


def replayed(step: int, past: int, generator: torch.Generator) -> int | None:
    """Which frame a step optimises: None for the newest one (every even step, and every step when
    there are no ``past`` frames), else the index of a random one among the ``past``."""
    if past and step % 2 == 1:
        return int(torch.randint(past, (1,), generator=generator))
    return None


def step_if_finite(optimiser: torch.optim.Optimizer, loss: Tensor, colors: Tensor) -> bool:
    """One optimiser step on ``loss``, then ``colors`` clamped to [0, 1]; a loss that is not
    finite is skipped (one bad render cannot poison the map). Returns whether the step ran."""
    if not torch.isfinite(loss):
        return False
    optimiser.zero_grad()
    loss.backward()
    optimiser.step()
    with torch.no_grad():
        colors.clamp_(0.0, 1.0)
    return True
