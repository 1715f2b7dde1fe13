"""Dynamic map expansion and retrospective optimisation on tiny rendered scenes with exact truth."""

import math
from dataclasses import replace

import pytest
import torch
from dynamic_scene import T_CW, observe, patch, wall

from d2gslam_warp.config import DynamicConfig, MappingConfig, TrackingConfig
from d2gslam_warp.gaussians.dynamic import DynamicMap
from d2gslam_warp.gaussians.static import StaticMap
from d2gslam_warp.mapping.dynamic_expansion import expand_dynamic
from d2gslam_warp.mapping.dynamic_optimise import DynamicFrame, DynamicSteps, frame_view, optimise_dynamic
from d2gslam_warp.mapping.dynamic_stage import DynamicMappingStage
from d2gslam_warp.render import render
from d2gslam_warp.separation.morphology import dilate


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
    Gaussians alive at the last frame is within 10 % of the truth across the image (x, y; length
    of the error vector). Along the viewing direction (z: 4 cm over the 8 frames, at 1.6 m) it is
    not recovered with the temporal scale held at 0.3 s (``dynamic.max_time_sigma``; it was with
    the scale free), so z is not asserted. The temporal scale here is 0.3 s, twice the default:
    with the default 0.15 s the Gaussians fade within about four of these frames and new, still
    ones take their place, and the mean is 17 % off (configs/README.md)."""
    velocity = torch.tensor([-0.25, 0.18, 0.08])
    background, start = wall(), torch.tensor([0.15, -0.05, 1.6])
    cfg = DynamicConfig(iterations=60, time_sigma=0.3, max_time_sigma=0.3)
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
    assert float((mean - velocity)[:2].norm()) < 0.1 * float(velocity[:2].norm()), mean


@pytest.mark.parametrize("bound", [True, False])
def test_new_gaussians_are_not_drawn_before_the_buffer_they_are_fitted_over(bound):
    """A replay buffer of two frames; the patch at three places 0.4 m apart at t = 0, 1/15 and
    2/15 s. The third frame's new Gaussians are optimised over the buffer of frames 1 and 2, so
    they are born at frame 1's time (``dynamic.birth_bound``): sliced at t = 0 or just before
    1/15 s the dynamic map renders nothing where the patch is at 2/15 s; without the bound they
    fade in over their 0.15 s temporal scale and cover it at t = 0 too. The earlier frames' new
    Gaussians, whose buffers held every frame so far, are born at the first frame's time."""
    background = wall()
    cfg = DynamicConfig(iterations=0, birth_bound=bound, replay_frames=2)
    stage = DynamicMappingStage(cfg, MappingConfig(), torch.device("cpu"), seed=0)
    masks, births = [], []
    for i, x in enumerate((-0.4, 0.0, 0.4)):
        obs, mask = observe(i, i / 15, background, patch(torch.tensor([x, 0.0, 1.5])))
        added = stage.update(background, obs, T_CW, mask, i / 15).added
        assert added > 0.9 * int((mask & ~sum(masks, torch.zeros_like(mask))).sum())
        masks.append(mask)
        births.append(stage.map.births[-added:])
    expected = (0.0, 0.0, 1 / 15) if bound else (-math.inf,) * 3
    for got, want in zip(births, expected):
        assert torch.equal(got, torch.full_like(got, want)), (got.unique(), want)
    only_third = masks[2] & ~masks[1] & ~masks[0]
    for t, drawn in ((0.0, not bound), (1 / 15 - 1e-4, not bound), (1 / 15, True), (2 / 15, True)):
        with torch.no_grad():
            alpha = render(obs.camera(T_CW), None, stage.map.gaussians(), t).alpha[only_third]
        assert (float(alpha.mean()) > 0.3) if drawn else (float(alpha.max()) < 1e-3), (t, float(alpha.max()))


def test_maturity_needs_frames_and_a_prediction_of_the_moving_content():
    """The patch, mapped as static, is marked as moving (30 frames per second): converted at the first frame, the map
    predicts it at the next ones (small errors, as its Gaussians fade with time) and is mature
    after the third frame with moving content. When the patch then jumps 30 cm, the map predicted
    it where it was (the wall behind shows in the depth): no longer mature."""
    background, obj = wall(), patch(torch.tensor([0.0, 0.0, 1.5]))
    static = StaticMap("cpu")
    static.append({f: torch.cat([a.detach(), b.detach()]) for f, a, b in
                   zip(static.SHAPES, background.parameters().values(), obj.parameters().values())})
    mapping = DynamicMappingStage(DynamicConfig(iterations=0), MappingConfig(), torch.device("cpu"), seed=0)
    tracking = TrackingConfig()
    for i in range(3):
        obs, mask = observe(i, i / 30, background, obj)
        update = mapping.update(static, obs, T_CW, mask, i / 30)
        if i == 0:
            assert update.converted > 60 and update.prediction.color_error == float("inf")
        else:
            assert update.prediction.pixels == int((mask & (obs.depth > 0)).sum()) > 0
            assert update.prediction.color_error < 0.5 * tracking.joint_max_color_error, update.prediction
            assert update.prediction.depth_error < tracking.joint_max_depth_error, update.prediction
        assert mapping.mature(tracking) == (i == 2)
    obs, mask = observe(3, 0.1, background, patch(torch.tensor([0.3, 0.0, 1.5])))
    update = mapping.update(static, obs, T_CW, mask, 0.1)
    assert update.prediction.depth_error > 10 * tracking.joint_max_depth_error
    assert not mapping.mature(tracking)


def test_optimisation_holds_far_gaussians_fixed_and_caps_the_temporal_scale():
    """4D Gaussians 0.9-1.05 s from the buffer frames (temporal weight 0.005-0.009, still drawn) keep their
    parameters exactly (Adam would move them on their vanishing gradients); the temporal
    scale of every Gaussian ends at or below ``max_time_sigma`` (new ones start above it here)."""
    background = wall()
    cfg = DynamicConfig(iterations=20, time_sigma=0.5, max_time_sigma=0.3)
    dynamic, buffer, generator = DynamicMap("cpu"), [], torch.Generator().manual_seed(0)
    far = patch(torch.tensor([-0.3, 0.1, 1.4]))
    dynamic.add(far.means.detach(), 1.05, torch.full((81,), 0.02), 0.3, far.colors.detach(), 0.95)
    before = {k: v.detach().clone() for k, v in dynamic.parameters().items()}
    for i in range(3):
        t = i / 15.0
        obs, mask = observe(i, t, background, patch(torch.tensor([0.1 + 0.02 * i, 0.0, 1.5])))
        expand_dynamic(background, dynamic, obs, T_CW, mask, t, cfg, MappingConfig(), generator)
        buffer.append(DynamicFrame(obs, T_CW, mask, t))
        near = dynamic.positions.detach()[81:].clone()
        optimise_dynamic(background, dynamic, buffer, cfg, 0.2, generator)
        assert (dynamic.positions.detach()[81:] - near).abs().max() > 1e-4  # the ones in the buffer's time move
    for name, value in dynamic.parameters().items():
        assert torch.equal(value.detach()[:81], before[name]), name
    assert float(dynamic.log_scales.detach()[:, 3].exp().max()) <= 0.3 + 1e-6


def test_new_downsample_keeps_a_random_share_as_wide_as_their_spacing():
    """With ``new_downsample`` 4 about a quarter of the masked pixels get a Gaussian (binomial,
    within 4 standard deviations), each twice as wide as the one-pixel Gaussians."""
    background = wall()
    obs, mask = observe(0, 0.0, background, patch(torch.tensor([0.1, 0.0, 1.5])))
    full, sparse = DynamicMap("cpu"), DynamicMap("cpu")
    for target, downsample in ((full, 1), (sparse, 4)):
        expand_dynamic(background, target, obs, T_CW, mask, 0.0, DynamicConfig(new_downsample=downsample),
                       MappingConfig(), torch.Generator().manual_seed(0))
    n = len(full)
    assert abs(len(sparse) - n / 4) < 4 * (n * 0.25 * 0.75) ** 0.5
    width = lambda m: m.log_scales.detach()[:, :3].exp().median()  # noqa: E731
    assert torch.isclose(width(sparse), 2 * width(full), rtol=0.05)


def test_a_cropped_view_renders_the_window_of_the_whole_image():
    """The view over the moving pixels' box (grown by 3 px, at least 16 a side) renders, with the
    static and the dynamic map, the same pixels as that window of the whole image's render, and
    holds the frame's images of the window. (Within 1e-3: the projection clamps the direction at
    which it linearises a Gaussian to a band around the image, so the tails of Gaussians well
    outside a small window are shaped slightly differently at its edges.)"""
    background, obj = wall(), patch(torch.tensor([0.1, 0.0, 1.5]))
    obs, mask = observe(0, 0.0, background, obj)
    dynamic = DynamicMap("cpu")
    expand_dynamic(background, dynamic, obs, T_CW, mask, 0.0, DynamicConfig(), MappingConfig(),
                   torch.Generator().manual_seed(0))
    frame = DynamicFrame(obs, T_CW, mask, 0.0)
    view = frame_view(frame, 3)
    rows, cols = torch.nonzero(mask, as_tuple=True)
    y0, x0 = max(0, int(rows.min()) - 3), max(0, int(cols.min()) - 3)
    h, w = view.rgb.shape[:2]
    assert (h, w) == (view.camera.intrinsics.height, view.camera.intrinsics.width)
    assert h >= 16 and w >= 16 and h < mask.shape[0] and w < mask.shape[1]
    assert bool(view.moving.sum() == mask.sum())
    whole = render(obs.camera(T_CW), background.gaussians(), dynamic.gaussians(), 0.0)
    part = render(view.camera, background.gaussians(), dynamic.gaussians(), 0.0)
    torch.testing.assert_close(part.color, whole.color[y0:y0 + h, x0:x0 + w], atol=1e-3, rtol=0)
    torch.testing.assert_close(part.depth, whole.depth[y0:y0 + h, x0:x0 + w], atol=1e-3, rtol=0)
    assert torch.equal(view.rgb, obs.rgb[y0:y0 + h, x0:x0 + w])
    assert frame_view(frame, -1).rgb is obs.rgb


def three_frame_buffer(device: torch.device) -> tuple:
    """A patch moving in front of the wall over three frames: the wall's static map, the dynamic
    map expanded at each frame (on the CPU), those frames as a buffer on ``device``, the config
    and the generator the expansion used."""
    background = wall()
    cfg = DynamicConfig(iterations=0)
    dynamic, buffer, generator = DynamicMap("cpu"), [], torch.Generator().manual_seed(0)
    for i in range(3):
        t = i / 15.0
        obs, mask = observe(i, t, background, patch(torch.tensor([0.1 + 0.02 * i, 0.0, 1.5])))
        expand_dynamic(background, dynamic, obs, T_CW, mask, t, cfg, MappingConfig(), generator)
        buffer.append(DynamicFrame(replace(obs, rgb=obs.rgb.to(device), depth=obs.depth.to(device)),
                                   T_CW.to(device), mask.to(device), t))
    return background, dynamic, buffer, cfg, generator


@pytest.mark.cuda
def test_optimisation_steps_run_without_a_host_sync():
    """On CUDA, after the first two steps (which size the pair buffers of the hybrid render and of
    the motion term), eight steps of the retrospective optimisation over a three-frame buffer run
    with torch's sync debug mode set to raise on any host synchronisation, and every one of them
    runs (finite terms); ``.item()`` under the same mode raises, so the mode is on."""
    device = torch.device("cuda:0")
    background, dynamic, buffer, cfg, generator = three_frame_buffer(device)
    static, moving = StaticMap(device), DynamicMap(device)
    static.load_state_dict({k: v.to(device) for k, v in background.state_dict().items()})
    moving.load_state_dict({k: v.to(device) for k, v in dynamic.state_dict().items()})
    steps = DynamicSteps(static, moving, buffer, replace(cfg, iterations=10), 0.2, generator)
    try:
        steps.step(0)
        steps.step(1)
        torch.cuda.synchronize()
        torch.cuda.set_sync_debug_mode("error")
        try:
            for step in range(2, 10):
                steps.step(step)
            with pytest.raises(RuntimeError):
                steps.last.total().item()
        finally:
            torch.cuda.set_sync_debug_mode("default")
    finally:
        steps.close()
    assert math.isfinite(float(steps.last.total()))


@pytest.mark.cuda
def test_steps_replayed_as_cuda_graphs_follow_the_eager_steps():
    """On CUDA, 16 steps over a three-frame buffer with ``dynamic.cuda_graphs`` (both kinds of step
    captured after two eager ones, then replayed) end with the loss terms and dynamic parameters
    of 16 eager steps on a copy of the same maps within 1e-3 (relative; atomic sums and capturable
    Adam's arithmetic differ in the last bits), and the graphs are in use."""
    device = torch.device("cuda:0")
    background, dynamic, buffer, cfg, _ = three_frame_buffer(device)
    static = StaticMap(device)
    static.load_state_dict({k: v.to(device) for k, v in background.state_dict().items()})
    results = []
    for graphs in (False, True):
        moving = DynamicMap(device)
        moving.load_state_dict({k: v.to(device) for k, v in dynamic.state_dict().items()})
        steps = DynamicSteps(static, moving, buffer, replace(cfg, iterations=16, cuda_graphs=graphs), 0.2,
                             torch.Generator().manual_seed(1))
        try:
            for step in range(16):
                steps.step(step)
        finally:
            steps.close()
        results.append((float(steps.last.total()), {k: v.detach().clone() for k, v in moving.parameters().items()}))
    assert steps.replaying
    (eager_loss, eager), (graph_loss, graph) = results
    assert math.isfinite(graph_loss) and abs(graph_loss - eager_loss) <= 1e-3 * abs(eager_loss)
    for name, value in graph.items():
        torch.testing.assert_close(value, eager[name], rtol=1e-3, atol=1e-5, msg=name)


@pytest.mark.parametrize("preserve", [True, False])
def test_preserved_background_keeps_dynamic_gaussians_on_the_mover(preserve):
    """The static map gets the wall's colour wrong (+0.4) within 0.3 m of a patch moving across it,
    4 frames: with ``preserve_background`` the dynamic Gaussians render nothing outside the motion
    mask grown by 2 pixels (alpha below 1e-3 everywhere there), and the render of both maps equals
    the static map's there; without it they spread over the badly mapped wall around the patch
    (the case the restriction is for: the test can tell the two apart)."""
    truth, mapped = wall(), wall()
    with torch.no_grad():
        near = (mapped.means[:, :2] / 2.0 - torch.tensor([0.15, 0.0])).norm(dim=1) < 0.3
        mapped.colors[near] = (mapped.colors[near] + 0.4).clamp(0, 1)
    cfg = DynamicConfig(iterations=60, preserve_background=preserve)
    dynamic, buffer, generator = DynamicMap("cpu"), [], torch.Generator().manual_seed(0)
    for i in range(4):
        t = i / 15.0
        obs, mask = observe(i, t, truth, patch(torch.tensor([0.1 + 0.03 * i, 0.0, 1.5])))
        expand_dynamic(mapped, dynamic, obs, T_CW, mask, t, cfg, MappingConfig(), generator)
        buffer.append(DynamicFrame(obs, T_CW, mask, t))
        optimise_dynamic(mapped, dynamic, buffer, cfg, 0.2, generator)
    outside = ~dilate(mask, 2)
    with torch.no_grad():
        alone = render(obs.camera(T_CW), None, dynamic.gaussians(), t).alpha[outside]
        both = render(obs.camera(T_CW), mapped.gaussians(), dynamic.gaussians(), t).color[outside]
        static = render(obs.camera(T_CW), mapped.gaussians()).color[outside]
    if preserve:
        assert float(alone.max()) < 1e-3
        assert float((both - static).abs().max()) < 1e-3
    else:
        assert float(alone.max()) > 0.3 and float((both - static).abs().mean()) > 0.01
