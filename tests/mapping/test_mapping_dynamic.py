"""Dynamic map expansion and retrospective optimisation on tiny rendered scenes with exact truth."""

import torch
from dynamic_scene import T_CW, observe, patch, wall

from d2gslam_warp.config import DynamicConfig, MappingConfig
from d2gslam_warp.gaussians.dynamic import DynamicMap
from d2gslam_warp.gaussians.static import StaticMap
from d2gslam_warp.mapping.dynamic_expansion import expand_dynamic
from d2gslam_warp.mapping.dynamic_optimise import DynamicFrame, optimise_dynamic

def test_static_gaussians_on_a_moving_object_are_converted_not_duplicated():
    """Frame 0 mapped the patch as static; when it moves, its Gaussians become dynamic (none are
    added where they already explain the frame) and the wall stays static."""
    background, centre = wall(), torch.tensor([0.0, 0.0, 1.5])
    obj = patch(centre)
    static = StaticMap("cpu")
    both = {f: torch.cat([a.detach(), b.detach()]) for f, a, b in
            zip(static.SHAPES, background.parameters().values(), obj.parameters().values())}
    static.append(both)
    obs, mask = observe(1, 0.1, background, obj)
    dynamic = DynamicMap("cpu")
    report = expand_dynamic(static, dynamic, obs, T_CW, mask, 0.1, DynamicConfig(), MappingConfig(),
                            torch.Generator().manual_seed(0))
    assert report.converted >= 60  # most of the 81 patch Gaussians (the rest are off-mask edges)
    assert len(static) >= 2000 - 4 and len(static) + len(dynamic) - report.added == 2081
    assert (dynamic.positions[:report.converted, 2] < 2.0).all()  # converted ones are on the patch
    assert report.added < 0.1 * int(mask.sum())


def test_new_moving_object_gets_one_gaussian_per_pixel():
    background = wall()
    obs, mask = observe(0, 0.0, background, patch(torch.tensor([0.1, 0.0, 1.5])))
    dynamic = DynamicMap("cpu")
    report = expand_dynamic(background, dynamic, obs, T_CW, mask, 0.0, DynamicConfig(), MappingConfig(),
                            torch.Generator().manual_seed(0))
    assert report.converted == 0 and len(background) == 2000
    assert report.added == int((mask & (obs.depth > 0)).sum()) == len(dynamic)
    capped = DynamicMap("cpu")
    small = expand_dynamic(background, capped, obs, T_CW, mask, 0.0, DynamicConfig(max_gaussians=10),
                           MappingConfig(), torch.Generator().manual_seed(0))
    assert small.added == 10 == len(capped)


def test_retrospective_optimisation_recovers_a_constant_velocity():
    """A patch moving at a constant 0.32 m/s (in x, y and z) seen in 8 frames 1/15 s apart: after
    expansion and optimisation per frame, the opacity-weighted mean velocity of the dynamic
    Gaussians alive at the last frame is within 25 % of the truth (length of the error vector)."""
    velocity = torch.tensor([-0.25, 0.18, 0.08])
    background, start = wall(), torch.tensor([0.15, -0.05, 1.6])
    cfg = DynamicConfig(iterations=60)
    dynamic, buffer, generator = DynamicMap("cpu"), [], torch.Generator().manual_seed(0)
    for i in range(8):
        t = i / 15.0
        obs, mask = observe(i, t, background, patch(start + velocity * t))
        expand_dynamic(background, dynamic, obs, T_CW, mask, t, cfg, MappingConfig(), generator)
        buffer = (buffer + [DynamicFrame(obs, T_CW, mask, t)])[-cfg.replay_frames:]
        assert optimise_dynamic(background, dynamic, buffer, cfg, 0.2, generator) is not None
    with torch.no_grad():
        v = dynamic.velocities()
        sigma_t = torch.exp(dynamic.log_scales[:, 3])
        weight = torch.sigmoid(dynamic.opacity_logits) * torch.exp(-0.5 * ((t - dynamic.times) / sigma_t) ** 2)
        mean = (v * weight[:, None]).sum(0) / weight.sum()
    assert float((mean - velocity).norm()) < 0.25 * float(velocity.norm()), mean
