"""Scene builders for the renderer tests: cameras, random and hand-placed Gaussians (float32).

Gaussians are placed by image position: a pixel (u, v) and a camera depth z are unprojected with
the camera's intrinsics and pose, so a scene's content is known in image terms (on screen, off
screen, on a tile border, behind the camera) whatever the pose.
"""

import math

import numpy as np
import torch

from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.geometry.se3 import so3_exp
from d2gslam_warp.render.types import Camera, DynamicGaussians, StaticGaussians

STATIC_FIELDS = ("means", "log_scales", "quats", "opacity_logits", "colors")
DYNAMIC_FIELDS = ("means", "log_scales", "rotors_left", "rotors_right", "opacity_logits", "colors")
TILE = 16
SCENE_TIME = 0.4
"""Time (seconds) at which the dynamic Gaussians of the built scenes are sliced."""


def rigid(rotvec, translation) -> np.ndarray:
    """[4, 4] float64 transform ``[[so3_exp(rotvec), translation], [0, 1]]``."""
    T = np.eye(4)
    T[:3, :3] = so3_exp(torch.tensor(rotvec, dtype=torch.float64)).numpy()
    T[:3, 3] = translation
    return T


GENERIC_POSE = rigid([0.08, -0.12, 0.05], [0.1, -0.05, 0.2])
"""A world-to-camera pose with every rotation and translation entry non-trivial."""


def make_camera(device, width: int = 64, height: int = 48, f: float = 60.0, T_cw: np.ndarray | None = None,
                near: float = 0.1, requires_grad: bool = False) -> Camera:
    """Pinhole camera with principal point at the image centre and pose ``T_cw`` (identity if None)."""
    T = torch.tensor(np.eye(4) if T_cw is None else T_cw, dtype=torch.float32, device=device)
    T.requires_grad_(requires_grad)
    return Camera(T, Intrinsics(f, f, (width - 1) / 2.0, (height - 1) / 2.0, width, height, near))


def unproject(camera: Camera, uv, z) -> np.ndarray:
    """[K, 3] float64 world points seen at pixels ``uv`` [K, 2] with camera depths ``z`` [K]."""
    uv = np.asarray(uv, np.float64).reshape(-1, 2)
    z = np.broadcast_to(np.asarray(z, np.float64), (uv.shape[0],))
    k = camera.intrinsics
    p_c = np.stack([(uv[:, 0] - k.cx) / k.fx * z, (uv[:, 1] - k.cy) / k.fy * z, z], axis=1)
    T = camera.T_cw.detach().cpu().double().numpy()
    R, t = T[:3, :3], T[:3, 3]
    return (p_c - t) @ R  # R^T (p_c - t), row-wise


def _tensors(arrays, device) -> list[torch.Tensor]:
    return [torch.tensor(np.asarray(a, np.float64), dtype=torch.float32, device=device) for a in arrays]


def static_set(device, means, log_scales, quats, opacity_logits, colors) -> StaticGaussians:
    """Static Gaussians from array-likes (float32 on ``device``)."""
    return StaticGaussians(*_tensors((means, log_scales, quats, opacity_logits, colors), device))


def dynamic_set(device, means, log_scales, rotors_left, rotors_right, opacity_logits, colors) -> DynamicGaussians:
    """Dynamic Gaussians from array-likes (float32 on ``device``)."""
    return DynamicGaussians(*_tensors((means, log_scales, rotors_left, rotors_right, opacity_logits, colors), device))


def empty_static(device) -> StaticGaussians:
    """A static set with no Gaussian."""
    return static_set(device, np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 4)), np.zeros(0), np.zeros((0, 3)))


def empty_dynamic(device) -> DynamicGaussians:
    """A dynamic set with no Gaussian."""
    return dynamic_set(device, np.zeros((0, 4)), np.zeros((0, 4)), np.zeros((0, 4)), np.zeros((0, 4)), np.zeros(0),
                       np.zeros((0, 3)))


def random_static(rng: np.random.Generator, camera: Camera, n: int, device, depth=(1.5, 5.0),
                  log_scale=(-3.5, -1.8), logit=(-1.5, 3.0), margin: float = 0.2) -> StaticGaussians:
    """N static Gaussians seen within the image enlarged by ``margin`` of its size on every side."""
    W, H = camera.intrinsics.width, camera.intrinsics.height
    uv = np.stack([rng.uniform(-margin * W, (1 + margin) * W, n), rng.uniform(-margin * H, (1 + margin) * H, n)], 1)
    means = unproject(camera, uv, rng.uniform(*depth, n))
    return static_set(device, means, rng.uniform(*log_scale, (n, 3)), rng.normal(size=(n, 4)),
                      rng.uniform(*logit, n), rng.uniform(0, 1, (n, 3)))


def random_dynamic(rng: np.random.Generator, camera: Camera, m: int, device, time: float = SCENE_TIME,
                   depth=(1.5, 5.0), log_scale=(-3.5, -1.8), log_scale_t=(-1.5, -0.5), logit=(-1.0, 3.0),
                   margin: float = 0.2) -> DynamicGaussians:
    """M dynamic Gaussians with random 4D rotations, mean times within 0.3 s of ``time``."""
    W, H = camera.intrinsics.width, camera.intrinsics.height
    uv = np.stack([rng.uniform(-margin * W, (1 + margin) * W, m), rng.uniform(-margin * H, (1 + margin) * H, m)], 1)
    xyz = unproject(camera, uv, rng.uniform(*depth, m))
    means = np.concatenate([xyz, time + rng.uniform(-0.3, 0.3, (m, 1))], axis=1)
    log_scales = np.concatenate([rng.uniform(*log_scale, (m, 3)), rng.uniform(*log_scale_t, (m, 1))], axis=1)
    return dynamic_set(device, means, log_scales, rng.normal(size=(m, 4)), rng.normal(size=(m, 4)),
                       rng.uniform(*logit, m), rng.uniform(0, 1, (m, 3)))


def _tile_border_uv(width: int, height: int) -> list[tuple[float, float]]:
    """Pixel positions on tile borders (between pixels 15 and 16, on pixel 16) and on image edges."""
    return [(15.5, 15.5), (16.0, 16.0), (15.5, 16.0), (31.5, 15.5), (32.0, 32.0), (16.0, 31.5),
            (0.0, 0.0), (width - 1.0, height - 1.0), (width - 1.0, 0.0), (0.0, height - 1.0),
            (-0.5, 20.0), (width - 0.5, 8.0), (40.0, -0.5), (24.0, height - 0.5)]


def edge_static(rng: np.random.Generator, camera: Camera, device) -> StaticGaussians:
    """Static Gaussians in every awkward place, at pairwise distinct depths (no sorting ties).

    Behind the camera (one large enough to cover the image were it not culled), between the camera
    and the near plane, far off screen, off screen with a footprint reaching into the image, beyond
    the Jacobian clamp, large ones spanning many tiles, and small ones centred on tile borders and
    image edges.
    """
    W, H, near = camera.intrinsics.width, camera.intrinsics.height, camera.intrinsics.near
    rows = [  # u, v, z, log_scale, logit
        (W / 2, H / 2, -1.0, 0.0, 2.0),  # behind, 1 m wide
        (W / 3, H / 3, -0.05, -2.0, 2.0),  # just behind
        (W / 2, H / 2, 0.5 * near, -3.0, 2.0),  # in front of the camera, nearer than near
        (10.0, 30.0, 0.9 * near, -4.0, 1.0),
        (-4.0 * W, H / 2, 3.0, -2.5, 2.0),  # far off screen: footprint misses the image
        (-6.0, 10.0, 2.1, -2.3, 1.5),  # off screen left, footprint reaches in
        (W + 5.0, -7.0, 2.5, -2.2, 1.5),  # off the top-right corner, reaches in
        (-0.6 * W, H / 2, 1.9, -0.6, 0.5),  # beyond the Jacobian clamp, large enough to reach in
        (W / 2, H / 2, 3.15, -0.7, -0.5),  # large: spans every tile
        (W / 4, 3 * H / 4, 2.2, -1.2, 0.0),  # large: spans many tiles
    ]
    rows += [(u, v, z, -3.3, 1.5) for (u, v), z in zip(_tile_border_uv(W, H), np.linspace(1.23, 4.03, 14))]
    u, v, z, ls, logit = (np.array(c, np.float64) for c in zip(*rows))
    k = len(rows)
    means = unproject(camera, np.stack([u, v], 1), z)
    log_scales = ls[:, None] + rng.uniform(-0.3, 0.3, (k, 3))
    return static_set(device, means, log_scales, rng.normal(size=(k, 4)), logit, rng.uniform(0, 1, (k, 3)))


def edge_dynamic(rng: np.random.Generator, camera: Camera, device, time: float = SCENE_TIME) -> DynamicGaussians:
    """Dynamic Gaussians in awkward places; mean time = ``time`` so the sliced mean is the 3D mean.

    Behind the camera, nearer than near, off screen (missing and reaching in), large, and on tile
    borders and image edges.
    """
    W, H, near = camera.intrinsics.width, camera.intrinsics.height, camera.intrinsics.near
    rows = [  # u, v, z, log_scale, logit
        (W / 2, H / 2, -0.5, -0.5, 2.0),
        (W / 2, H / 3, 0.3 * near, -3.0, 2.0),
        (3.0 * W, -2.0 * H, 2.05, -2.5, 2.0),
        (W + 4.0, H / 2, 2.25, -2.3, 1.5),
        (W / 2, H / 2, 2.8, -0.8, -0.5),
    ]
    rows += [(u, v, z, -3.2, 1.5) for (u, v), z in zip(_tile_border_uv(W, H)[::2], np.linspace(1.37, 3.97, 7))]
    u, v, z, ls, logit = (np.array(c, np.float64) for c in zip(*rows))
    k = len(rows)
    xyz = unproject(camera, np.stack([u, v], 1), z)
    means = np.concatenate([xyz, np.full((k, 1), time)], axis=1)
    log_scales = np.concatenate([ls[:, None] + rng.uniform(-0.3, 0.3, (k, 3)), np.full((k, 1), -1.0)], axis=1)
    return dynamic_set(device, means, log_scales, rng.normal(size=(k, 4)), rng.normal(size=(k, 4)), logit,
                       rng.uniform(0, 1, (k, 3)))


def opaque_stack(camera: Camera, device, uv=(40.0, 20.0)) -> StaticGaussians:
    """Four nearly opaque static Gaussians on one line of sight: the first is clamped at alpha 0.99
    near its centre, the others (opacity 0.97) are not; compositing stops early behind them.

    Only one is clamped so that the transmittance never sits exactly at the 1e-4 stop threshold
    (two clamped alphas would give T = 0.01 * 0.01, where the stop hinges on float rounding).
    """
    z = np.array([2.0, 2.3, 2.6, 2.9])
    means = unproject(camera, np.tile(np.asarray(uv, np.float64), (4, 1)), z)
    return static_set(device, means, np.full((4, 3), -2.0), np.tile([1.0, 0.0, 0.0, 0.0], (4, 1)),
                      [6.0, 3.5, 3.5, 3.5], np.eye(4)[:, :3] * 0.8 + 0.1)


def opaque_stack_dynamic(camera: Camera, device, uv=(20.0, 30.0), time: float = SCENE_TIME) -> DynamicGaussians:
    """Four nearly opaque dynamic Gaussians on one line of sight, like ``opaque_stack``."""
    z = np.array([2.05, 2.35, 2.65, 2.95])
    xyz = unproject(camera, np.tile(np.asarray(uv, np.float64), (4, 1)), z)
    identity = np.tile([1.0, 0.0, 0.0, 0.0], (4, 1))
    return dynamic_set(device, np.concatenate([xyz, np.full((4, 1), time)], 1),
                       np.concatenate([np.full((4, 3), -2.0), np.full((4, 1), -1.0)], 1), identity, identity,
                       [6.0, 3.5, 3.5, 3.5], np.eye(4)[:, :3] * 0.7 + 0.2)


def cat_static(*sets: StaticGaussians) -> StaticGaussians:
    """One static set holding the Gaussians of ``sets`` in order."""
    return StaticGaussians(*(torch.cat([getattr(s, f) for s in sets]) for f in STATIC_FIELDS))


def cat_dynamic(*sets: DynamicGaussians) -> DynamicGaussians:
    """One dynamic set holding the Gaussians of ``sets`` in order."""
    return DynamicGaussians(*(torch.cat([getattr(s, f) for s in sets]) for f in DYNAMIC_FIELDS))


def tile_border_scene(device) -> dict:
    """Gaussians centred exactly (in float32) on tile borders and image edges, and one at the near plane.

    Identity pose, f = 64 and power-of-two depths make ``fx x / z + cx`` exact, so the projected
    means are exactly 15.5, 16, 31.5, ... and integer footprint radii put the ends of their squares
    exactly on pixel centres and tile borders. Overlapping Gaussians get different depths (no ties).
    """
    camera = make_camera(device, 64, 48, f=64.0)  # principal point (31.5, 23.5)
    uv = _tile_border_uv(64, 48) + [(47.5, 31.5), (48.0, 32.0), (47.5, 47.5), (63.5, 16.0)]
    k = len(uv)
    z = np.array([0.5, 1.0, 2.0, 4.0, 8.0])[np.arange(k) % 5]
    means = unproject(camera, uv, z)
    rng = np.random.default_rng(11)
    log_scales = np.log(0.02 * z)[:, None] + np.array([-0.3, 0.0, 0.3])  # about 1.3 px at every depth
    colors = rng.uniform(0, 1, (k, 3))
    s, d = slice(0, None, 2), slice(1, None, 2)
    n, m = len(means[s]), len(means[d])
    static = static_set(device, means[s], log_scales[s], rng.normal(size=(n, 4)), np.full(n, 1.0), colors[s])
    at_near = static_set(device, [[0.0, 0.0, camera.intrinsics.near]], [[math.log(0.002)] * 3], [[1.0, 0, 0, 0]], [0.5],
                         [[0.9, 0.1, 0.4]])
    # Mean time = slice time: the sliced mean is the 3D mean exactly, whatever the 4D rotation.
    dynamic = dynamic_set(device, np.concatenate([means[d], np.full((m, 1), SCENE_TIME)], 1),
                          np.concatenate([log_scales[d], np.full((m, 1), -1.0)], 1), rng.normal(size=(m, 4)),
                          rng.normal(size=(m, 4)), np.full(m, 1.0), colors[d])
    return dict(camera=camera, static=cat_static(static, at_near), dynamic=dynamic, time=SCENE_TIME)


SCENES = ("static", "dynamic", "mixed", "mixed_61x45", "tile_borders", "empty", "empty_sets")
"""Names accepted by ``build_scene``."""


def build_scene(name: str, device) -> dict:
    """A named test scene: dict with ``camera``, ``static``, ``dynamic`` (either may be None) and ``time``.

    * ``static`` / ``dynamic``: only that kind, random plus every edge case, 64 x 48.
    * ``mixed``: both kinds (about 190 Gaussians), 64 x 48; ``mixed_61x45`` the same at 61 x 45
      (partial tiles on the right and bottom).
    * ``tile_borders``: see ``tile_border_scene``.
    * ``empty``: no Gaussian sets at all; ``empty_sets``: sets of length zero.
    """
    if name == "tile_borders":
        return tile_border_scene(device)
    rng = np.random.default_rng(sum(map(ord, name)))
    size = (61, 45) if name == "mixed_61x45" else (64, 48)
    camera = make_camera(device, *size, T_cw=GENERIC_POSE)
    static = dynamic = None
    if name == "empty_sets":
        static, dynamic = empty_static(device), empty_dynamic(device)
    if name in ("static", "mixed", "mixed_61x45"):
        n = 150 if name == "static" else 90
        static = cat_static(random_static(rng, camera, n, device), edge_static(rng, camera, device),
                            opaque_stack(camera, device))
    if name in ("dynamic", "mixed", "mixed_61x45"):
        m = 150 if name == "dynamic" else 45
        dynamic = cat_dynamic(random_dynamic(rng, camera, m, device), edge_dynamic(rng, camera, device),
                              opaque_stack_dynamic(camera, device))
    if name not in SCENES:
        raise KeyError(name)
    return dict(camera=camera, static=static, dynamic=dynamic, time=SCENE_TIME)


def parameters(scene: dict) -> dict[str, torch.Tensor]:
    """Every differentiable leaf of a scene by name (``static.means``, ..., ``camera.T_cw``)."""
    out = {}
    for prefix, fields in (("static", STATIC_FIELDS), ("dynamic", DYNAMIC_FIELDS)):
        if scene[prefix] is not None:
            out.update({f"{prefix}.{f}": getattr(scene[prefix], f) for f in fields})
    out["camera.T_cw"] = scene["camera"].T_cw
    return out


def clone_scene(scene: dict, requires_grad: bool = False) -> dict:
    """A copy of ``scene`` with fresh leaf tensors (optionally requiring grad)."""
    cam = scene["camera"]
    T = cam.T_cw.detach().clone().requires_grad_(requires_grad)
    out = dict(scene, camera=Camera(T, cam.intrinsics))
    for key, cls, fields in (("static", StaticGaussians, STATIC_FIELDS), ("dynamic", DynamicGaussians,
                                                                          DYNAMIC_FIELDS)):
        if scene[key] is not None:
            out[key] = cls(*(getattr(scene[key], f).detach().clone().requires_grad_(requires_grad) for f in fields))
    return out
