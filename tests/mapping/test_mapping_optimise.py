"""Keyframe optimisation improves the renders of the keyframes it optimises."""

import dataclasses
import math

import pytest
import torch
from conftest import DEVICES
from test_mapping_expansion import striped_frame

from d2gslam_warp.config import load_config
from d2gslam_warp.data.tum import open_tum_sequence
from d2gslam_warp.eval.image import psnr
from d2gslam_warp.eval.reconstruction import render_quality
from d2gslam_warp.gaussians.static import StaticMap
from d2gslam_warp.geometry.se3 import se3_inverse
from d2gslam_warp.mapping.expansion import add_pixels
from d2gslam_warp.mapping.keyframes import Keyframe
from d2gslam_warp.mapping.optimise import MapSteps, optimise_map
from d2gslam_warp.observation import Observation
from d2gslam_warp.render import render


@pytest.mark.parametrize("device", DEVICES)
def test_iterations_raise_psnr_of_every_keyframe(static_synthetic, device):
    """Two keyframes 10 frames apart, both seeded at the paper's downsample: 60 steps raise the PSNR
    of each by more than 3 dB and do not worsen its depth."""
    sequence = open_tum_sequence(static_synthetic)
    T_wc0 = torch.tensor(sequence.gt_poses()[0], dtype=torch.float32, device=device)
    static = StaticMap(device)
    generator = torch.Generator().manual_seed(0)
    config = load_config(None, ["mapping.iterations=60", "mapping.window=1"])
    keyframes = []
    for index in (0, 10):
        obs = Observation.from_frame(sequence[index], sequence.intrinsics, device)
        T_wc = torch.linalg.inv(T_wc0) @ torch.tensor(sequence.gt_poses()[index], dtype=torch.float32,
                                                      device=device)
        add_pixels(static, obs, T_wc, obs.depth > 0, 2, config.mapping.initial_opacity, generator)
        keyframes.append(Keyframe(obs.index, obs, se3_inverse(T_wc)))
    before = [render_quality(static.gaussians(), kf.obs, kf.T_cw) for kf in keyframes]
    optimise_map(static, keyframes, config.mapping, generator)
    after = [render_quality(static.gaussians(), kf.obs, kf.T_cw) for kf in keyframes]
    for (psnr_before, l1_before), (psnr_after, l1_after) in zip(before, after):
        assert psnr_after > psnr_before + 3.0, (before, after)
        assert l1_after <= l1_before, (before, after)


def test_densification_fits_texture_finer_than_the_seeding():
    """Seeded at one pixel in 9, stripes 4 pixels wide cannot be fitted by optimisation alone;
    with densification every 20 of 60 steps they render > 5 dB better, and the uniform half
    stays within 1 dB."""
    obs = striped_frame()
    stripes = torch.zeros(32, 48, dtype=torch.bool)
    stripes[:, 24:] = True
    scores = {}
    for every in (0, 20):
        static = StaticMap("cpu")
        generator = torch.Generator().manual_seed(0)
        add_pixels(static, obs, torch.eye(4), obs.depth > 0, 9, 0.5, generator)
        config = load_config(None, ["mapping.iterations=60", f"mapping.densify_every={every}",
                                    "mapping.densify_downsample=1"])
        optimise_map(static, [Keyframe(obs.index, obs, torch.eye(4))], config.mapping, generator)
        with torch.no_grad():
            color = render(obs.camera(torch.eye(4)), static.gaussians()).color.clamp(0, 1)
        valid = obs.depth > 0
        scores[every] = (float(psnr(color, obs.rgb, mask=stripes & valid)),
                         float(psnr(color, obs.rgb, mask=~stripes & valid)))
    assert scores[20][0] > scores[0][0] + 5.0, scores
    assert scores[20][1] > scores[0][1] - 1.0, scores


@pytest.mark.cuda
def test_optimisation_steps_run_without_a_host_sync(static_synthetic):
    """On CUDA, after the first step (which sizes the renders' pair buffer), nine steps of the
    keyframe optimisation run with torch's sync debug mode set to raise on any host
    synchronisation, and lower the loss; ``.item()`` under the same mode raises, so the mode is on
    and the check can fail."""
    device = "cuda:0"
    sequence = open_tum_sequence(static_synthetic)
    obs = Observation.from_frame(sequence[0], sequence.intrinsics, device)
    static = StaticMap(device)
    generator = torch.Generator().manual_seed(0)
    config = load_config(None, ["mapping.window=0"])
    add_pixels(static, obs, torch.eye(4, device=device), obs.depth > 0, 2, config.mapping.initial_opacity, generator)
    steps = MapSteps(static, [Keyframe(obs.index, obs, torch.eye(4, device=device))], config.mapping, generator)
    first = float(steps.step(0))
    torch.cuda.synchronize()
    torch.cuda.set_sync_debug_mode("error")
    try:
        for step in range(1, 10):
            loss = steps.step(step)
        with pytest.raises(RuntimeError):
            loss.item()
    finally:
        torch.cuda.set_sync_debug_mode("default")
    assert math.isfinite(first) and float(loss) < first


@pytest.mark.cuda
def test_steps_replayed_as_cuda_graphs_follow_the_eager_steps(static_synthetic):
    """On CUDA, 24 steps over two keyframes with ``mapping.cuda_graphs`` (two eager steps, then the
    capture and replays, each reading its keyframe from the fixed tensors) give the losses of 24
    eager steps on a copy of the same map within 1e-3 (relative; the compositing backward's atomic
    sums and capturable Adam's arithmetic differ in the last bits), and the graph is in use."""
    device = "cuda:0"
    sequence = open_tum_sequence(static_synthetic)
    T_wc0 = torch.tensor(sequence.gt_poses()[0], dtype=torch.float32, device=device)
    generator = torch.Generator().manual_seed(0)
    config = load_config(None, ["mapping.window=1"])
    maps, keyframes = [StaticMap(device), StaticMap(device)], []
    for index in (0, 10):
        obs = Observation.from_frame(sequence[index], sequence.intrinsics, device)
        T_wc = torch.linalg.inv(T_wc0) @ torch.tensor(sequence.gt_poses()[index], dtype=torch.float32, device=device)
        add_pixels(maps[0], obs, T_wc, obs.depth > 0, 2, config.mapping.initial_opacity, generator)
        keyframes.append(Keyframe(obs.index, obs, se3_inverse(T_wc)))
    maps[1].load_state_dict(maps[0].state_dict())
    losses = []
    for static, graphs in zip(maps, (False, True)):
        cfg = dataclasses.replace(config.mapping, cuda_graphs=graphs)
        steps = MapSteps(static, keyframes, cfg, torch.Generator().manual_seed(1))
        losses.append(torch.stack([steps.step(i).clone() for i in range(24)]).cpu())
    assert steps.replaying
    assert torch.isfinite(losses[1]).all()
    torch.testing.assert_close(losses[1], losses[0], rtol=1e-3, atol=0)
