"""Renders through a ``PairBuffer`` (no readback of the pair count) against the dense reference.

With room for every pair the render and its gradients equal the dense pure-torch renderer; with
too little room the render says so on the device (``fits``), and after ``grow`` the next render
is complete again.
"""

import pytest
import torch
from conftest import DEVICES
from scenes import build_scene, clone_scene, parameters

from d2gslam_warp.render import PairBuffer, render
from d2gslam_warp.render._torch_impl import render_reference

NAME = "mixed"
"""About 190 static and dynamic Gaussians over many tiles, every awkward placement included."""


def draw(scene: dict, renderer=render, **kwargs):
    return renderer(scene["camera"], scene["static"], scene["dynamic"], scene["time"], **kwargs)


def max_error(out, ref) -> float:
    return max(float((getattr(out, k) - getattr(ref, k)).abs().max()) for k in ("color", "depth", "alpha"))


def gradients(scene: dict, **kwargs) -> dict[str, torch.Tensor]:
    scene = clone_scene(scene, requires_grad=True)
    renderer = kwargs.pop("renderer", render)
    out = draw(scene, renderer, **kwargs)
    (out.color.sum() + out.depth.sum() + out.alpha.sum()).backward()
    return {name: t.grad for name, t in parameters(scene).items()}


@pytest.mark.parametrize("device", DEVICES)
def test_renders_through_a_buffer_match_the_dense_reference(device):
    """The first render sizes the buffer (capacity = headroom x pairs); later ones bin into padded
    buffers without a count and still match the reference within the raster tests' 1e-4, with
    gradients within 1e-3 relative."""
    scene = build_scene(NAME, device)
    ref = draw(scene, render_reference)
    pairs = PairBuffer(headroom=3.0)
    first = draw(scene, pairs=pairs)
    assert pairs.capacity > 0 and bool(first.fits)
    for _ in range(2):
        out = draw(scene, pairs=pairs)
        assert bool(out.fits)
        assert max_error(out, ref) < 1e-4
    want = gradients(scene, renderer=render_reference)
    got = gradients(scene, pairs=pairs)
    for name, g in got.items():
        err = float((g - want[name]).norm() / want[name].norm().clamp(min=1e-12))
        assert err < 1e-3, f"{name}: relative gradient error {err:.3g}"
    assert not pairs.grow()


@pytest.mark.parametrize("device", DEVICES)
def test_a_buffer_too_small_says_so_and_grows(device):
    """With room for half the pairs the render reports that they did not fit (and misses part of
    the image); ``grow`` reads the count once and the next render is complete."""
    scene = build_scene(NAME, device)
    ref = draw(scene, render_reference)
    pairs = PairBuffer(headroom=1.0)
    draw(scene, pairs=pairs)
    needed = pairs.capacity
    pairs.capacity = needed // 2
    short = draw(scene, pairs=pairs)
    assert not bool(short.fits)
    assert max_error(short, ref) > 1e-2
    assert pairs.grow() and pairs.capacity == needed
    out = draw(scene, pairs=pairs)
    assert bool(out.fits) and max_error(out, ref) < 1e-4
    assert not pairs.grow()


def test_headroom_below_one_is_refused():
    with pytest.raises(ValueError, match="headroom"):
        PairBuffer(headroom=0.5)
