"""The Warp tile rasteriser (``d2gslam_warp.render.render``) against independent references.

* the dense pure-torch renderer ``render_reference`` (forward values and autograd gradients) on
  random static, dynamic and mixed scenes that include every awkward placement (behind the camera,
  nearer than the near plane, off screen, spanning many tiles, on tile borders and image edges),
  empty scenes and an image size that is not a multiple of the 16-pixel tile;
* central finite differences of the rasteriser itself on a scene where the image is smooth in
  every parameter;
* recovery of a known scene and of a known pose by torch Adam;
* exact facts: culled Gaussians change nothing and get zero gradients, the Gaussian order does not
  matter, bad inputs raise ValueError.
"""

import dataclasses
import math

import numpy as np
import pytest
import torch
from conftest import DEVICES
from scenes import (
    DYNAMIC_FIELDS,
    SCENE_TIME,
    SCENES,
    STATIC_FIELDS,
    build_scene,
    cat_dynamic,
    cat_static,
    clone_scene,
    dynamic_set,
    make_camera,
    parameters,
    random_dynamic,
    random_static,
    rigid,
    static_set,
    unproject,
)

from d2gslam_warp.geometry.camera import pixel_grid
from d2gslam_warp.geometry.se3 import se3_exp, se3_inverse, se3_log
from d2gslam_warp.render import DynamicGaussians, StaticGaussians, render
from d2gslam_warp.render._torch_impl import project_gaussians, render_reference, slice_dynamic, static_covariances

BACKGROUNDS = [pytest.param((0.0, 0.0, 0.0), id="black"), pytest.param((0.3, 0.6, 0.9), id="coloured")]
GRADIENT_SCENES = [s for s in SCENES if not s.startswith("empty")]


def draw(scene: dict, renderer=render, background=(0.0, 0.0, 0.0)):
    """Render a scene dict (``camera``, ``static``, ``dynamic``, ``time``) with ``renderer``."""
    return renderer(scene["camera"], scene["static"], scene["dynamic"], scene["time"], background)


def loss_weights(camera, device, seed: int = 0, dtype=torch.float32) -> tuple[torch.Tensor, ...]:
    """Fixed random weights for colour [H, W, 3], depth [H, W] and alpha [H, W]."""
    gen = torch.Generator().manual_seed(seed)
    H, W = camera.intrinsics.height, camera.intrinsics.width
    shapes = ((H, W, 3), (H, W), (H, W))
    return tuple(torch.randn(s, generator=gen, dtype=torch.float64).to(device=device, dtype=dtype) for s in shapes)


def weighted_loss(out, weights) -> torch.Tensor:
    """sum(w_c colour) + sum(w_d depth) + sum(w_a alpha): every output pixel and channel matters."""
    wc, wd, wa = weights
    return ((out.color.to(wc.dtype) * wc).sum() + (out.depth.to(wd.dtype) * wd).sum()
            + (out.alpha.to(wa.dtype) * wa).sum())


def relative_error(g: torch.Tensor, ref: torch.Tensor) -> float:
    """||g - ref|| / ||ref||."""
    return float((g.double() - ref.double()).norm() / ref.double().norm())


# --------------------------------------------------------------------------------------------- forward


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("background", BACKGROUNDS)
@pytest.mark.parametrize("name", SCENES)
def test_forward_matches_dense_reference(device, name, background):
    """Colour, depth and alpha equal the dense reference within 1e-4 (absolute).

    Both compute the same float32 formulas; the tile binning must not drop any contribution of
    alpha >= 1/255 (which would show as an error >= 1/255 * colour). Observed errors are 1e-6 to
    1e-5 for colour and alpha and ~1e-5 for depth (values up to 5 m), so 1e-4 leaves a margin for
    rounding while catching any missed or extra Gaussian.
    """
    scene = build_scene(name, device)
    out = draw(scene, render, background)
    ref = draw(scene, render_reference, background)
    H, W = scene["camera"].intrinsics.height, scene["camera"].intrinsics.width
    assert out.color.shape == (H, W, 3) and out.depth.shape == (H, W) and out.alpha.shape == (H, W)
    for key in ("color", "depth", "alpha"):
        got, want = getattr(out, key), getattr(ref, key)
        assert got.dtype == torch.float32 and got.device == torch.device(device)
        err = float((got - want).abs().max())
        assert err < 1e-4, f"{name}: max |{key} - reference| = {err:.3g}"


@pytest.mark.parametrize("device", DEVICES)
def test_scenes_exercise_what_they_claim(device):
    """The random scenes really contain culled, off-screen, many-tile and saturated cases.

    Guards the forward and gradient tests against silently testing easy scenes: some Gaussians
    are culled by depth (one behind the camera), some project outside the image, some have a
    footprint half-size over 32 px (more than four tiles across), and some pixels reach
    alpha > 0.999 (clamping at 0.99, then the early stop at T < 1e-4).
    """
    for name in ("static", "dynamic", "mixed", "mixed_61x45"):
        scene = build_scene(name, device)
        parts = []
        if scene["static"] is not None:
            s = scene["static"]
            parts.append((s.means, static_covariances(s.log_scales, s.quats), torch.sigmoid(s.opacity_logits)))
        if scene["dynamic"] is not None:
            parts.append(slice_dynamic(scene["dynamic"], scene["time"]))
        means, covs, opacities = (torch.cat(c) for c in zip(*parts))
        cam = scene["camera"]
        k = cam.intrinsics
        proj = project_gaussians(means, covs, opacities, cam)
        u, v = proj["means2d"].unbind(-1)
        off_screen = proj["valid"] & ((u < -0.5) | (u > k.width - 0.5) | (v < -0.5) | (v > k.height - 0.5))
        assert int((proj["depths"] < k.near).sum()) >= 2, name
        assert int((proj["depths"] < 0).sum()) >= 1, name
        assert int(off_screen.sum()) >= 3, name
        assert int((proj["radii"] > 32).sum()) >= 1, name
        assert float(draw(scene).alpha.max()) > 0.999, name


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("empty", ["none", "zero_length"])
def test_empty_scene_is_background_with_exact_gradients(device, empty):
    """No Gaussians: colour = background, depth = alpha = 0, d loss / d background = sum of weights.

    Exact: with T = 1 everywhere the image is the background itself and its gradient is the
    sum of the colour weights; the pose gets a zero gradient.
    """
    scene = clone_scene(build_scene("empty" if empty == "none" else "empty_sets", device), requires_grad=True)
    background = torch.tensor([0.3, 0.6, 0.9], device=device, requires_grad=True)
    out = draw(scene, render, background)
    H, W = scene["camera"].intrinsics.height, scene["camera"].intrinsics.width
    assert torch.equal(out.color, background.detach().expand(H, W, 3))
    assert torch.equal(out.depth, torch.zeros(H, W, device=device))
    assert torch.equal(out.alpha, torch.zeros(H, W, device=device))
    weights = loss_weights(scene["camera"], device)
    weighted_loss(out, weights).backward()
    torch.testing.assert_close(background.grad, weights[0].sum(dim=(0, 1)), rtol=1e-5, atol=1e-4)
    assert torch.equal(scene["camera"].T_cw.grad, torch.zeros(4, 4, device=device))


# ------------------------------------------------------------------------------------------- gradients


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("name", GRADIENT_SCENES)
def test_gradients_match_dense_reference(device, name):
    """Gradients of a random-weighted colour + depth + alpha loss equal the reference's autograd.

    Checked per group: every static and dynamic parameter tensor, ``camera.T_cw`` and a background
    tensor that requires grad. Relative error ||g - g_ref|| / ||g_ref|| < 1e-3: both sum the same
    float32 per-pixel terms (in different orders, atomically on the Warp side), which gives ~1e-6;
    a wrong or missing term in any chain-rule step gives errors of order 1.
    """
    base = build_scene(name, device)
    weights = loss_weights(base["camera"], device, seed=1)
    grads = []
    for renderer in (render, render_reference):
        scene = clone_scene(base, requires_grad=True)
        background = torch.tensor([0.3, 0.6, 0.9], device=device, requires_grad=True)
        weighted_loss(draw(scene, renderer, background), weights).backward()
        leaves = dict(parameters(scene), background=background)
        grads.append({key: leaf.grad for key, leaf in leaves.items()})
    got, ref = grads
    for key in ref:
        assert got[key] is not None, f"{name}: no gradient for {key}"
        assert torch.isfinite(got[key]).all(), f"{name}: non-finite gradient for {key}"
        assert float(ref[key].norm()) > 0, f"{name}: reference gradient of {key} is zero (test scene too easy)"
        err = relative_error(got[key], ref[key])
        assert err < 1e-3, f"{name}: {key} relative gradient error {err:.3g}"


@pytest.mark.parametrize("device", DEVICES)
def test_gradients_match_dense_reference_where_alpha_is_clamped(device):
    """Gradients agree (relative error < 1e-3 per group, as above) for nearly opaque Gaussians.

    Three static and one dynamic Gaussian of opacity 0.9997, ~12 px wide, clamped at alpha 0.99
    within ~1.7 px of their centres, where the alpha no longer depends on their opacity, mean or
    shape. In the random scenes such pixels are too few to show in a group's norm; here they carry
    a large share of the opacity gradient. Centres are >= 10 px apart so no pixel has two clamped
    alphas (which would put T exactly on the 1e-4 stop threshold).
    """
    camera = make_camera(device, 48, 32, T_cw=rigid([0.02, 0.03, -0.01], [0.05, 0.0, 0.1]))
    rng = np.random.default_rng(31)
    z = np.array([2.0, 2.4, 2.8])
    fx = camera.intrinsics.fx
    static = static_set(device, unproject(camera, [(14.0, 12.0), (30.0, 14.0), (22.0, 24.0)], z),
                        np.log(12.0 * z / fx)[:, None] + rng.uniform(-0.2, 0.2, (3, 3)), rng.normal(size=(3, 4)),
                        [8.0, 8.0, 8.0], rng.uniform(0.1, 0.9, (3, 3)))
    xyz = unproject(camera, [(38.0, 26.0)], [2.2])
    dynamic = dynamic_set(device, np.concatenate([xyz, [[SCENE_TIME + 0.01]]], 1),
                          np.concatenate([np.log(12.0 * 2.2 / fx) + rng.uniform(-0.2, 0.2, (1, 3)), [[0.0]]], 1),
                          rng.normal(size=(1, 4)), rng.normal(size=(1, 4)), [8.0], [[0.2, 0.7, 0.4]])
    base = dict(camera=camera, static=static, dynamic=dynamic, time=SCENE_TIME)
    weights = loss_weights(camera, device, seed=7)
    grads = []
    for renderer in (render, render_reference):
        scene = clone_scene(base, requires_grad=True)
        out = draw(scene, renderer, (0.5, 0.5, 0.5))
        weighted_loss(out, weights).backward()
        grads.append({key: leaf.grad for key, leaf in parameters(scene).items()})
    assert int((out.alpha.detach() >= 0.99 - 1e-6).sum()) >= 20  # enough clamped pixels to matter
    for key in grads[1]:
        err = relative_error(grads[0][key], grads[1][key])
        assert err < 1e-3, f"{key} relative gradient error {err:.3g}"


# ---------------------------------------------------------------------------------- finite differences


def smooth_scene(device) -> dict:
    """Four static and two dynamic Gaussians on which the rendered image is smooth in every parameter.

    32 x 24 image; each Gaussian is about 10 px wide (sigma), centred within 3 px of the image
    centre, with opacity 0.27-0.55 and a distinct depth. ``check_smooth`` verifies the conditions.
    """
    W, H, f = 32, 24, 30.0
    camera = make_camera(device, W, H, f, T_cw=rigid([0.03, -0.02, 0.01], [0.02, 0.01, 0.05]))
    rng = np.random.default_rng(5)
    centre = np.array([(W - 1) / 2, (H - 1) / 2])
    z = np.array([1.8, 2.2, 2.6, 3.0])
    static = static_set(device, unproject(camera, centre + np.array([(-2, -1), (2, 1), (1, -2), (-1, 2)]), z),
                        np.log(rng.uniform(9.0, 12.0, (4, 3)) * z[:, None] / f), rng.normal(size=(4, 4)),
                        rng.uniform(-1.0, 0.3, 4), rng.uniform(0.1, 0.9, (4, 3)))
    zd = np.array([2.0, 2.4])
    xyz = unproject(camera, centre + np.array([(1.5, 0.5), (-1.5, -0.5)]), zd)
    dynamic = dynamic_set(device, np.concatenate([xyz, SCENE_TIME + np.array([[0.05], [-0.04]])], 1),
                          np.concatenate([np.log(rng.uniform(9.0, 12.0, (2, 3)) * zd[:, None] / f),
                                          np.log([[0.5], [0.6]])], 1),
                          [[1.0, 0.1, -0.2, 0.05], [0.9, -0.1, 0.1, 0.2]],
                          [[1.0, -0.05, 0.15, -0.1], [0.95, 0.2, -0.05, 0.1]],
                          [0.2, -0.4], rng.uniform(0.1, 0.9, (2, 3)))
    return dict(camera=camera, static=static, dynamic=dynamic, time=SCENE_TIME)


def check_smooth(scene: dict) -> None:
    """Assert the scene keeps every pixel away from the renderer's discontinuities (float64 maths).

    At every pixel each Gaussian has alpha >= 5/255 (the 1/255 cut is outside the image even after
    a perturbation), raw alpha <= 0.9 (never clamped at 0.99), final T >= 1e-2 (no early stop at
    1e-4); depths differ by >= 0.1 m (no reordering) and no mean is near the Jacobian clamp.
    """
    s, d, cam = scene["static"], scene["dynamic"], scene["camera"]
    dm, dc, do = slice_dynamic(DynamicGaussians(*(getattr(d, f).double() for f in DYNAMIC_FIELDS)), scene["time"])
    means = torch.cat([s.means.double(), dm])
    covs = torch.cat([static_covariances(s.log_scales.double(), s.quats.double()), dc])
    opac = torch.cat([torch.sigmoid(s.opacity_logits.double()), do])
    cam64 = dataclasses.replace(cam, T_cw=cam.T_cw.detach().double())
    proj = project_gaussians(means, covs, opac, cam64)
    grid = pixel_grid(cam.intrinsics.height, cam.intrinsics.width, torch.float64, means.device)
    delta = proj["means2d"][:, None, None, :] - grid[None]
    a, b, c = (proj["conics"][:, k, None, None] for k in range(3))
    power = -0.5 * (a * delta[..., 0] ** 2 + c * delta[..., 1] ** 2) - b * delta[..., 0] * delta[..., 1]
    alpha = opac[:, None, None] * torch.exp(power)
    assert proj["valid"].all()
    assert float(alpha.min()) >= 5.0 / 255.0 and float(alpha.max()) <= 0.9
    assert float(torch.prod(1.0 - alpha, dim=0).min()) >= 1e-2
    depths = torch.sort(proj["depths"]).values
    assert float((depths[1:] - depths[:-1]).min()) >= 0.1
    u, v = proj["means2d"].unbind(-1)
    assert bool(((u > 0) & (u < cam.intrinsics.width - 1) & (v > 0) & (v < cam.intrinsics.height - 1)).all())


# Central differences with eps = 1e-3 on parameters of unit scale (logits, log-scales, quaternion
# components, colours, and metres for means at 2-3 m with ~0.3 m wide Gaussians): the truncation
# error eps^2 |f'''| / 6 is ~1e-6 relative. The float32 render carries a rounding noise of ~1e-7
# per output value; summed with random weights over 24 x 32 x 5 values it makes the loss noisy by
# ~1e-5, i.e. ~5e-3 in a difference quotient with 2 eps = 2e-3 (observed max 4e-3). Hence
# |fd - ad| <= FD_RTOL |ad| + FD_ATOL; the checked gradients are O(0.1-10), so a wrong
# derivative (sign, factor, missing term) fails.
FD_EPS = 1e-3
FD_RTOL = 1e-2
FD_ATOL = 1e-2


def assert_matches_finite_differences(label: str, fd: np.ndarray, ad: np.ndarray) -> None:
    """Entry-wise |fd - ad| <= FD_RTOL |ad| + FD_ATOL, and the entries are large enough to mean something."""
    assert np.abs(ad).max() > 10 * FD_ATOL, f"{label}: gradients too small to test ({ad})"
    bad = np.abs(fd - ad) > FD_RTOL * np.abs(ad) + FD_ATOL
    assert not bad.any(), f"{label}: finite differences {fd} vs autograd {ad}"


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("kind", ["static", "dynamic"])
def test_parameter_gradients_match_finite_differences(device, kind):
    """Autograd of the Warp render equals central differences of the Warp render, per parameter group.

    Up to four distinct entries per group of the smooth scene (see ``check_smooth``); loss as in the reference
    comparison but accumulated in float64. Tolerance: see FD_RTOL / FD_ATOL.
    """
    scene = smooth_scene(device)
    check_smooth(scene)
    weights = loss_weights(scene["camera"], device, seed=2, dtype=torch.float64)
    leaves = clone_scene(scene, requires_grad=True)
    weighted_loss(draw(leaves), weights).backward()
    rng = np.random.default_rng(3)
    fields = STATIC_FIELDS if kind == "static" else DYNAMIC_FIELDS
    for field in fields:
        value = getattr(scene[kind], field)
        grad = getattr(leaves[kind], field).grad
        entries = {tuple(int(rng.integers(0, n)) for n in value.shape) for _ in range(6)}
        fd, ad = [], []
        for idx in sorted(entries)[:4]:
            original = float(value[idx])
            losses = []
            for step in (FD_EPS, -FD_EPS):
                value[idx] = original + step
                with torch.no_grad():
                    losses.append(float(weighted_loss(draw(scene), weights)))
            value[idx] = original
            fd.append((losses[0] - losses[1]) / (2 * FD_EPS))
            ad.append(float(grad[idx]))
        assert_matches_finite_differences(f"{kind}.{field}", np.array(fd), np.array(ad))


@pytest.mark.parametrize("device", DEVICES)
def test_pose_gradient_matches_finite_differences_on_se3(device):
    """The pose gradient projected on the 6 se(3) directions equals central differences.

    ``T(xi) = se3_exp(xi) @ T_cw``: autograd through ``se3_exp`` at xi = 0 gives the derivative along
    each twist direction; the differences perturb T_cw by exp(+-eps e_k) (computed in float64,
    eps = 1e-3 m or rad). Tolerance: see FD_RTOL / FD_ATOL (pose derivatives here are 1-90).
    """
    scene = smooth_scene(device)
    check_smooth(scene)
    weights = loss_weights(scene["camera"], device, seed=4, dtype=torch.float64)
    camera = scene["camera"]
    xi = torch.zeros(6, device=device, requires_grad=True)
    moved = dict(scene, camera=dataclasses.replace(camera, T_cw=se3_exp(xi) @ camera.T_cw))
    weighted_loss(draw(moved), weights).backward()
    fd = []
    for k in range(6):
        losses = []
        for sign in (1.0, -1.0):
            twist = torch.zeros(6, dtype=torch.float64, device=device)
            twist[k] = sign * FD_EPS
            T = (se3_exp(twist) @ camera.T_cw.double()).float()
            with torch.no_grad():
                losses.append(float(weighted_loss(draw(dict(scene, camera=dataclasses.replace(camera, T_cw=T))),
                                                  weights)))
        fd.append((losses[0] - losses[1]) / (2 * FD_EPS))
    assert_matches_finite_differences("pose twist", np.array(fd), xi.grad.cpu().numpy())


# ---------------------------------------------------------------------------------------- optimisation


def looking_at_centre(offset, target_depth: float = 2.5) -> np.ndarray:
    """World-to-camera pose of a camera at ``offset`` (world metres) turned towards (0, 0, target_depth)."""
    yaw = -math.atan2(offset[0], target_depth)
    pitch = math.atan2(offset[1], target_depth)
    T = rigid([pitch, yaw, 0.0], [0.0, 0.0, 0.0])
    T[:3, 3] = -T[:3, :3] @ np.asarray(offset, np.float64)
    return T


def grid_scene(device) -> tuple[StaticGaussians, DynamicGaussians]:
    """12 static and 4 dynamic Gaussians (~1.8 px wide) on a 4 x 4 grid of a 48 x 36 view, 2-3 m away."""
    camera = make_camera(device, 48, 36, f=45.0)
    rng = np.random.default_rng(3)
    u, v = np.meshgrid(np.linspace(6, 41, 4), np.linspace(5, 30, 4))
    grid = np.stack([u.ravel(), v.ravel()], 1)
    dyn_cells = [1, 6, 11, 12]
    z = rng.uniform(2.0, 3.0, 12)
    fx = camera.intrinsics.fx
    static = static_set(device, unproject(camera, np.delete(grid, dyn_cells, 0), z),
                        np.log(1.8 * z / fx)[:, None] + rng.uniform(-0.2, 0.2, (12, 3)),
                        rng.normal(size=(12, 4)), rng.uniform(0.0, 2.0, 12), rng.uniform(0.1, 0.9, (12, 3)))
    zd = rng.uniform(2.0, 3.0, 4)
    dynamic = dynamic_set(device,
                          np.concatenate([unproject(camera, grid[dyn_cells], zd),
                                          SCENE_TIME + rng.uniform(-0.1, 0.1, (4, 1))], 1),
                          np.concatenate([np.log(1.8 * zd / fx)[:, None] + rng.uniform(-0.2, 0.2, (4, 3)),
                                          np.full((4, 1), -1.0)], 1),
                          rng.normal(size=(4, 4)), rng.normal(size=(4, 4)), rng.uniform(0.5, 2.0, 4),
                          rng.uniform(0.1, 0.9, (4, 3)))
    return static, dynamic


@pytest.mark.parametrize("device", DEVICES)
def test_adam_recovers_known_scene(device):
    """Adam on perturbed means, opacities and colours fits 3 views x 2 times of a known scene.

    Targets are rendered from the true scene; the start perturbs means by ~2 cm, opacity logits by
    ~0.5 and colours by ~0.15. After 150 steps the image loss must drop > 20x (observed ~1500x)
    and each optimised group be at least 2x closer to the truth (observed ~4x for means, 70-250x
    for opacities and colours). Two times make the dynamic means' time coordinate identifiable,
    and alpha in the loss separates opacity from colour and depth.
    """
    truth_s, truth_d = grid_scene(device)
    cameras = [make_camera(device, 48, 36, f=45.0, T_cw=looking_at_centre(o))
               for o in ([0.0, 0.0, 0.0], [0.3, 0.0, 0.0], [-0.2, -0.2, 0.0])]
    times = (SCENE_TIME - 0.15, SCENE_TIME + 0.15)
    with torch.no_grad():
        targets = [(cam, t, render(cam, truth_s, truth_d, t)) for cam in cameras for t in times]
    gen = torch.Generator().manual_seed(1)

    def perturbed(x: torch.Tensor, sigma: float, columns: int | None = None) -> torch.Tensor:
        noise = sigma * torch.randn(x.shape, generator=gen, dtype=torch.float32).to(device)
        if columns is not None:
            noise[:, columns:] = 0.0  # keep the time coordinate of dynamic means
        return (x + noise).requires_grad_(True)

    static = StaticGaussians(perturbed(truth_s.means, 0.02), truth_s.log_scales, truth_s.quats,
                             perturbed(truth_s.opacity_logits, 0.5), perturbed(truth_s.colors, 0.15))
    dynamic = DynamicGaussians(perturbed(truth_d.means, 0.02, 3), truth_d.log_scales, truth_d.rotors_left,
                               truth_d.rotors_right, perturbed(truth_d.opacity_logits, 0.5),
                               perturbed(truth_d.colors, 0.15))
    groups = {"static.means": (static.means, truth_s.means), "dynamic.means": (dynamic.means, truth_d.means),
              "static.opacity_logits": (static.opacity_logits, truth_s.opacity_logits),
              "dynamic.opacity_logits": (dynamic.opacity_logits, truth_d.opacity_logits),
              "static.colors": (static.colors, truth_s.colors), "dynamic.colors": (dynamic.colors, truth_d.colors)}

    def image_loss() -> torch.Tensor:
        total = 0.0
        for cam, t, target in targets:
            out = render(cam, static, dynamic, t)
            total = total + sum(((getattr(out, k) - getattr(target, k)) ** 2).mean()
                                for k in ("color", "depth", "alpha"))
        return total / len(targets)

    def distances() -> dict[str, float]:
        return {k: float((p.detach() - truth).norm()) for k, (p, truth) in groups.items()}

    start_distance = distances()
    with torch.no_grad():
        start_loss = float(image_loss())
    optimiser = torch.optim.Adam([
        {"params": [static.means, dynamic.means], "lr": 1e-3},
        {"params": [static.opacity_logits, dynamic.opacity_logits, static.colors, dynamic.colors], "lr": 2e-2},
    ])
    for _ in range(150):
        optimiser.zero_grad()
        image_loss().backward()
        optimiser.step()
    with torch.no_grad():
        end_loss = float(image_loss())
    assert end_loss < start_loss / 20, f"loss {start_loss:.3g} -> {end_loss:.3g}"
    end_distance = distances()
    for key in groups:
        assert end_distance[key] < 0.5 * start_distance[key], (
            f"{key}: distance to truth {start_distance[key]:.3g} -> {end_distance[key]:.3g}")


@pytest.mark.parametrize("device", DEVICES)
def test_adam_recovers_known_pose(device):
    """Adam on a twist xi, T = se3_exp(xi) @ T_start, recovers a 2 cm / 1.8 degree pose offset.

    80 fixed random Gaussians, target rendered at T_true, loss = mean L1 colour + mean L1 depth,
    200 steps with the learning rate decayed from 3e-3 to 3e-5. The final error must be < 2 mm
    and < 0.2 degree (observed ~0.02 mm, ~0.001 degree); a zero or wrong pose gradient leaves the
    2 cm / 1.8 degree start error or diverges.
    """
    T_true = rigid([0.05, -0.08, 0.03], [0.05, -0.02, 0.1])
    camera = make_camera(device, 40, 30, f=40.0, T_cw=T_true)
    scene = random_static(np.random.default_rng(7), camera, 80, device, depth=(1.5, 4.0), log_scale=(-3.2, -2.2),
                          logit=(0.0, 3.0), margin=0.1)
    with torch.no_grad():
        target = render(camera, scene)
    offset = torch.tensor([0.012, -0.010, 0.012, 0.02, -0.015, 0.018], dtype=torch.float64)
    T_true64 = torch.tensor(T_true, device=device)
    T_start = (se3_exp(offset.to(device)) @ T_true64).float()

    def errors(T: torch.Tensor) -> tuple[float, float]:
        E = T.double() @ se3_inverse(T_true64)
        return float(E[:3, 3].norm()), math.degrees(float(se3_log(E)[3:].norm()))

    start_t, start_r = errors(T_start)
    assert start_t > 0.019 and start_r > 1.7
    xi = torch.zeros(6, device=device, requires_grad=True)
    steps = 200
    optimiser = torch.optim.Adam([xi], lr=3e-3)
    schedule = torch.optim.lr_scheduler.ExponentialLR(optimiser, gamma=0.01 ** (1 / steps))
    for _ in range(steps):
        optimiser.zero_grad()
        out = render(dataclasses.replace(camera, T_cw=se3_exp(xi) @ T_start), scene)
        loss = (out.color - target.color).abs().mean() + (out.depth - target.depth).abs().mean()
        loss.backward()
        optimiser.step()
        schedule.step()
    with torch.no_grad():
        trans_err, rot_err = errors(se3_exp(xi) @ T_start)
    assert trans_err < 2e-3, f"translation error {trans_err * 1e3:.3f} mm (start {start_t * 1e3:.1f} mm)"
    assert rot_err < 0.2, f"rotation error {rot_err:.4f} deg (start {start_r:.2f} deg)"


# ------------------------------------------------------------------------------------------------ edges


def culled_static(camera, device) -> StaticGaussians:
    """Static Gaussians that must not be drawn: behind the camera (one 1 m wide), between the camera
    and the near plane, at the camera centre, and one with opacity below 1/255."""
    W, H, near = camera.intrinsics.width, camera.intrinsics.height, camera.intrinsics.near
    uv = [(W / 2, H / 2), (W / 3, H / 2), (W / 2, H / 2), (W / 2, H / 2), (10.0, 10.0), (W / 2, H / 2)]
    z = [-1.0, -0.02, 0.0, 0.5 * near, 0.99 * near, 2.5]
    return static_set(device, unproject(camera, uv, z), [[0.0] * 3, [-2.0] * 3, [-2.0] * 3, [-3.0] * 3, [-4.0] * 3,
                                                         [-1.5] * 3],
                      np.tile([0.7, 0.2, -0.4, 0.5], (6, 1)), [3.0, 3.0, 3.0, 3.0, 3.0, -6.0], np.full((6, 3), 0.5))


def culled_dynamic(camera, device) -> DynamicGaussians:
    """Dynamic Gaussians that must not be drawn: behind the camera, nearer than near, and one whose
    time is so far from the slice that its opacity is below 1/255."""
    W, H, near = camera.intrinsics.width, camera.intrinsics.height, camera.intrinsics.near
    xyz = unproject(camera, [(W / 2, H / 2), (W / 4, H / 4), (W / 2, H / 3)], [-0.6, 0.4 * near, 2.5])
    means = np.concatenate([xyz, [[SCENE_TIME], [SCENE_TIME + 0.05], [SCENE_TIME + 3.0]]], 1)
    return dynamic_set(device, means, [[-0.5, -0.5, -0.5, -1.0], [-3.0, -3.0, -3.0, -1.0], [-1.5, -1.5, -1.5, -1.0]],
                       [[0.9, 0.1, 0.3, -0.2]] * 3, [[0.8, -0.3, 0.2, 0.1]] * 3, [3.0, 3.0, 3.0], np.full((3, 3), 0.5))


@pytest.mark.parametrize("device", DEVICES)
def test_culled_gaussians_change_nothing_and_get_zero_gradients(device):
    """Gaussians behind the camera, nearer than near or fainter than 1/255 leave the image unchanged
    (bit for bit: they never enter a tile list) and get exactly zero, finite gradients, while the
    visible Gaussians do get gradients."""
    camera = make_camera(device, 48, 32, T_cw=rigid([0.05, 0.1, -0.02], [0.1, 0.0, 0.1]))
    rng = np.random.default_rng(21)
    visible_s = random_static(rng, camera, 30, device, margin=0.0)
    visible_d = random_dynamic(rng, camera, 10, device, margin=0.0)
    hidden_s, hidden_d = culled_static(camera, device), culled_dynamic(camera, device)
    without = render(camera, visible_s, visible_d, SCENE_TIME)
    scene = clone_scene(dict(camera=camera, static=cat_static(visible_s, hidden_s),
                             dynamic=cat_dynamic(hidden_d, visible_d), time=SCENE_TIME), requires_grad=True)
    with_hidden = draw(scene)
    for key in ("color", "depth", "alpha"):
        assert torch.equal(getattr(with_hidden, key), getattr(without, key)), key
    weighted_loss(with_hidden, loss_weights(camera, device, seed=5)).backward()
    n_visible, n_hidden_d = len(visible_s), len(hidden_d)
    for field in STATIC_FIELDS:
        grad = getattr(scene["static"], field).grad
        assert torch.isfinite(grad).all(), field
        assert torch.count_nonzero(grad[n_visible:]) == 0, f"static.{field}: {grad[n_visible:]}"
        assert torch.count_nonzero(grad[:n_visible]) > 0, f"static.{field}"
    for field in DYNAMIC_FIELDS:
        grad = getattr(scene["dynamic"], field).grad
        assert torch.isfinite(grad).all(), field
        assert torch.count_nonzero(grad[:n_hidden_d]) == 0, f"dynamic.{field}: {grad[:n_hidden_d]}"
        assert torch.count_nonzero(grad[n_hidden_d:]) > 0, f"dynamic.{field}"


@pytest.mark.parametrize("device", DEVICES)
def test_gaussians_before_their_birth_are_not_drawn(device):
    """A dynamic Gaussian sliced at a time before its birth time is drawn as if it were absent
    (bit for bit, and so is the dense reference with births) and gets exactly zero gradients;
    one born at the slicing time or earlier (or at -inf) is drawn as without births."""
    camera = make_camera(device, 48, 32, T_cw=rigid([0.05, 0.1, -0.02], [0.1, 0.0, 0.1]))
    rng = np.random.default_rng(23)
    seen = random_dynamic(rng, camera, 10, device, margin=0.0)
    unborn = random_dynamic(rng, camera, 6, device, margin=0.0)
    births = torch.tensor([(-math.inf, SCENE_TIME - 0.2, SCENE_TIME)[i % 3] for i in range(len(seen))]
                          + [SCENE_TIME + 1e-3] * len(unborn), device=device)
    static = random_static(rng, camera, 20, device, margin=0.0)
    without = render(camera, static, seen, SCENE_TIME)
    scene = clone_scene(dict(camera=camera, static=static, dynamic=cat_dynamic(seen, unborn), time=SCENE_TIME),
                        requires_grad=True)
    scene["dynamic"] = dataclasses.replace(scene["dynamic"], births=births)
    out = draw(scene)
    reference = draw(scene, render_reference)
    for key in ("color", "depth", "alpha"):
        assert torch.equal(getattr(out, key), getattr(without, key)), key
        assert float((getattr(reference, key) - getattr(without, key)).detach().abs().max()) < 1e-4, key
    weighted_loss(out, loss_weights(camera, device, seed=7)).backward()
    for field in DYNAMIC_FIELDS:
        grad = getattr(scene["dynamic"], field).grad
        assert torch.isfinite(grad).all(), field
        assert torch.count_nonzero(grad[len(seen):]) == 0, f"dynamic.{field}"
        assert torch.count_nonzero(grad[:len(seen)]) > 0, f"dynamic.{field}"
    later = render(camera, static, dataclasses.replace(scene["dynamic"], births=births.detach()), SCENE_TIME + 1e-3)
    assert not torch.equal(later.color, render(camera, static, seen, SCENE_TIME + 1e-3).color)


@pytest.mark.parametrize("device", DEVICES)
def test_extreme_parameters_give_finite_outputs_and_gradients(device):
    """No NaN or inf anywhere for extreme but legal inputs.

    Tiny (1e-5 m) and huge (20 m) scales, quaternions of norm 1e-3 and 1e3, logits of +-30, a
    Gaussian just beyond the near plane with a footprint far larger than the image, one 1 km away,
    dynamic Gaussians with a tiny time scale and far from the slice time.
    """
    camera = make_camera(device, 40, 30, T_cw=rigid([0.02, -0.03, 0.01], [0.0, 0.05, 0.0]))
    near = camera.intrinsics.near
    uv = [(20, 15), (5, 5), (30, 20), (12, 25), (20, 15), (20, 15), (25, 10), (8, 12)]
    z = [2.0, 2.5, 3.0, 2.2, near * 1.0001, 1000.0, 2.7, 1.9]
    log_scales = [[-11.5] * 3, [3.0] * 3, [-2.5, -9.0, 1.0], [-2.0] * 3, [-3.0] * 3, [0.0] * 3, [-2.0] * 3,
                  [-2.2] * 3]
    quats = [[1e-3, 2e-3, 0.0, 1e-3], [1e3, -2e3, 5e2, 0.0], [0.3, 0.1, 0.9, -0.2], [1.0, 0.0, 0.0, 0.0],
             [0.5, 0.5, 0.5, 0.5], [0.2, 0.9, 0.1, 0.3], [0.6, -0.3, 0.2, 0.7], [0.1, 0.1, 0.9, 0.4]]
    logits = [30.0, 2.0, 30.0, -30.0, 3.0, 3.0, 1.0, 30.0]
    static = static_set(device, unproject(camera, uv, z), log_scales, quats, logits,
                        np.random.default_rng(0).uniform(0, 1, (8, 3)))
    xyz = unproject(camera, [(20, 15), (10, 20), (30, 5)], [2.1, 2.4, 2.9])
    dynamic = dynamic_set(device, np.concatenate([xyz, [[SCENE_TIME + 1e-3], [SCENE_TIME + 50.0], [SCENE_TIME]]], 1),
                          [[-2.0, -2.0, -2.0, -12.0], [-2.0, -2.0, -2.0, 0.0], [-2.0, -2.0, -2.0, 3.0]],
                          [[1e-3, 0.0, 2e-3, 0.0], [0.5, 0.5, -0.5, 0.5], [0.1, 0.9, 0.3, 0.2]],
                          [[0.3, 0.2, 0.1, 0.9], [1e3, 0.0, 1.0, 0.0], [0.7, -0.1, 0.2, 0.1]],
                          [30.0, 2.0, -30.0], np.full((3, 3), 0.6))
    scene = clone_scene(dict(camera=camera, static=static, dynamic=dynamic, time=SCENE_TIME), requires_grad=True)
    out = draw(scene, render, (0.2, 0.4, 0.6))
    for key in ("color", "depth", "alpha"):
        assert torch.isfinite(getattr(out, key)).all(), key
    assert float(out.alpha.detach().min()) >= 0.0 and float(out.alpha.detach().max()) <= 1.0
    weighted_loss(out, loss_weights(camera, device, seed=6)).backward()
    for key, leaf in parameters(scene).items():
        assert torch.isfinite(leaf.grad).all(), f"{key}: {leaf.grad}"


@pytest.mark.parametrize("device", DEVICES)
def test_gaussian_order_does_not_change_the_image(device):
    """Permuting the static and the dynamic Gaussians gives the same image (1e-5).

    Compositing is defined by depth order, not input order; the mixed scene has no two overlapping
    Gaussians at equal depth, so the result is unique. 1e-5 allows for nothing but float rounding.
    """
    scene = build_scene("mixed", device)
    gen = torch.Generator().manual_seed(8)
    p_s = torch.randperm(len(scene["static"]), generator=gen).to(device)
    p_d = torch.randperm(len(scene["dynamic"]), generator=gen).to(device)
    shuffled = dict(scene,
                    static=StaticGaussians(*(getattr(scene["static"], f)[p_s] for f in STATIC_FIELDS)),
                    dynamic=DynamicGaussians(*(getattr(scene["dynamic"], f)[p_d] for f in DYNAMIC_FIELDS)))
    a, b = draw(scene), draw(shuffled)
    for key in ("color", "depth", "alpha"):
        err = float((getattr(a, key) - getattr(b, key)).abs().max())
        assert err < 1e-5, f"{key}: {err:.3g}"


def _other_device(device: str) -> str:
    """A device different from ``device``: CPU for a CUDA run, the meta device for a CPU run."""
    return "meta" if torch.device(device).type == "cpu" else "cpu"


INVALID_INPUTS = {  # case: (entry of the scene, field, how to break it given (tensor, device))
    "float64 static means": ("static", "means", lambda t, d: t.double()),
    "float64 pose": ("camera", "T_cw", lambda t, d: t.double()),
    "float64 dynamic rotors": ("dynamic", "rotors_left", lambda t, d: t.double()),
    "static colours [N, 4]": ("static", "colors", lambda t, d: torch.zeros(t.shape[0], 4, device=d)),
    "static quats of another length": ("static", "quats", lambda t, d: t[:-1]),
    "dynamic means [M, 3]": ("dynamic", "means", lambda t, d: t[:, :3].contiguous()),
    "pose [3, 4]": ("camera", "T_cw", lambda t, d: t[:3]),
    "static scales on another device": ("static", "log_scales", lambda t, d: t.to(_other_device(d))),
    "dynamic colours on another device": ("dynamic", "colors", lambda t, d: t.to(_other_device(d))),
}
"""Ways to break one tensor of the ``mixed`` scene, each of which ``render`` must reject."""


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("case", list(INVALID_INPUTS))
def test_invalid_inputs_raise_value_error(device, case):
    """A float64 tensor, a wrong shape or length, or a tensor on another device raises a ValueError
    that names the offending tensor."""
    key, field, breaker = INVALID_INPUTS[case]
    scene = build_scene("mixed", device)
    broken = breaker(getattr(scene[key], field), device)
    scene[key] = dataclasses.replace(scene[key], **{field: broken})
    with pytest.raises(ValueError, match=rf"{key}\.{field}"):
        draw(scene)
