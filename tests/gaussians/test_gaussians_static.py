"""The static map's anchors (Gaussians that follow their keyframe render as before from the moved camera) and splits."""

import math

import torch

from d2gslam_warp.gaussians.static import StaticMap
from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.geometry.rotation import quat_to_matrix
from d2gslam_warp.geometry.se3 import se3_exp, se3_inverse
from d2gslam_warp.render import Camera, render


def anchored_map() -> StaticMap:
    """Two groups of anisotropic, rotated Gaussians anchored to keyframes 0 and 1, and a few unanchored."""
    g = torch.Generator().manual_seed(4)
    static = StaticMap("cpu")
    for anchor, n in ((0, 40), (1, 40), (-1, 10)):
        means = torch.stack([torch.rand(n, generator=g) * 1.6 - 0.8, torch.rand(n, generator=g) * 1.2 - 0.6,
                             1.5 + 1.5 * torch.rand(n, generator=g)], dim=1)
        static.add(means, torch.full((n,), 0.05), torch.rand(n, 3, generator=g), 0.7, anchor)
    with torch.no_grad():
        static.log_scales.copy_(torch.rand(90, 3, generator=g) * 1.2 - 3.4)
        static.quats.copy_(torch.randn(90, 4, generator=g))
    return static


def test_anchors_survive_keep_and_take():
    static = anchored_map()
    static.keep(torch.arange(90) % 3 != 0)
    assert static.anchor.shape == (60,) and static.means.shape == (60, 3)
    taken = static.take(static.anchor == 1)
    assert (taken["anchor"] == 1).all() and not (static.anchor == 1).any()


def test_a_loaded_map_is_a_copy_of_the_state():
    """Changing a map loaded from another's state (same device) leaves the other map unchanged."""
    static = anchored_map()
    before = {name: value.clone() for name, value in static.state_dict().items()}
    loaded = StaticMap("cpu")
    loaded.load_state_dict(static.state_dict())
    with torch.no_grad():
        loaded.means.add_(1.0)
        loaded.colors.zero_()
    loaded.anchor.fill_(7)
    for name, value in static.state_dict().items():
        assert torch.equal(value, before[name]), name


def test_followers_render_from_the_moved_keyframe_as_before():
    """Move keyframe 1 by a rigid motion M: its Gaussians, seen from camera T_cw M^-1, render the
    image they rendered from T_cw (checked against the render of that group alone, before)."""
    static = anchored_map()
    group = static.anchor == 1
    T_cw = se3_exp(torch.tensor([0.05, -0.02, 0.1, 0.02, -0.03, 0.01]))
    camera = lambda T: Camera(T, Intrinsics(60.0, 60.0, 31.5, 23.5, 64, 48))  # noqa: E731
    only = StaticMap("cpu")
    only.append({f: getattr(static, f).detach()[group] for f in static.SHAPES})
    before = render(camera(T_cw), only.gaussians())
    M = se3_exp(torch.tensor([0.2, 0.1, -0.15, 0.3, -0.2, 0.25]))
    motion = torch.stack([torch.eye(4), M])
    unanchored = static.means.detach()[static.anchor == -1].clone()
    assert static.follow(motion) == 80
    moved = StaticMap("cpu")
    moved.append({f: getattr(static, f).detach()[group] for f in static.SHAPES})
    after = render(camera(T_cw @ se3_inverse(M)), moved.gaussians())
    assert (after.color - before.color).abs().max() < 1e-4
    assert (after.alpha - before.alpha).abs().max() < 1e-4
    assert torch.equal(static.means.detach()[static.anchor == -1], unanchored)


def test_split_children_are_drawn_from_the_parent_and_narrower():
    """4000 children of one rotated anisotropic Gaussian: their means' sample mean and covariance
    match the parent's mean and ``R S^2 R^T`` (sampling error: 4 standard errors, 10 %), their
    std-devs are the parent's / 1.6 with its rotation, opacity, colour and anchor; the other
    Gaussians are untouched."""
    static = anchored_map()
    before = {name: value.detach().clone() for name, value in static.state_dict().items()}
    chosen = torch.zeros(90, dtype=torch.bool)
    chosen[7] = True
    assert static.split(chosen, 4000, torch.Generator().manual_seed(0)) == 1
    assert len(static) == 89 + 4000
    for name, value in static.state_dict().items():
        assert torch.equal(value[:89], before[name][~chosen]), name
    children = {name: value[89:] for name, value in static.state_dict().items()}
    parent = {name: value[7] for name, value in before.items()}
    R = quat_to_matrix(parent["quats"].double())
    cov = R @ torch.diag(parent["log_scales"].double().exp() ** 2) @ R.T
    samples = children["means"].double()
    spread = cov.diagonal().sqrt()
    assert ((samples.mean(0) - parent["means"].double()).abs() < 4 * spread / 4000 ** 0.5).all()
    assert torch.allclose(torch.cov(samples.T), cov, atol=0.1 * float(cov.diagonal().max()))
    assert torch.allclose(children["log_scales"], (parent["log_scales"] - math.log(1.6)).expand(4000, 3))
    for name in ("quats", "opacity_logits", "colors", "anchor"):
        assert torch.equal(children[name], parent[name].expand_as(children[name])), name
