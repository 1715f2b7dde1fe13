"""The synthetic room, its textures, the movers and the camera path (geometry in numpy float64).

World frame: x right, y down, z forward (the camera's axes at rest), metres. The room is the
axis-aligned box ``ROOM_MIN .. ROOM_MAX`` (5 m wide, 2.6 m high with the floor at y = 1.4, 5.5 m
deep), seen from inside by a camera near the origin that looks along +z, pitched down ~12 deg.

Time along a sequence of N frames is ``s_k = k / (N - 1)`` in [0, 1], so every sequence length
shows the same motion, sampled more or less finely.

Textures are solid (3D) band-limited colour fields, a sum of sinusoids fixed to the surface's own
frame (world for the room, object frame for a mover): a static point keeps its colour in every
view (pure albedo, no shading). Each pixel samples the texture once, at the pixel-centre ray's hit
point, with every sinusoid attenuated by the Gaussian low-pass of the pixel's footprint on the
surface; this is exact prefiltering of a sinusoid, so small images are smooth instead of aliased.
"""

from dataclasses import dataclass

import numpy as np
import torch

from d2gslam_warp.data.synthetic.raycast import Hits, Primitive, pixel_footprint
from d2gslam_warp.geometry.rotation import quat_to_matrix

ROOM_MIN = (-2.5, -1.2, -1.5)
ROOM_MAX = (2.5, 1.4, 4.0)
CLEARANCE_M = 0.05
"""Smallest gap between a mover's bounding sphere and another mover or a wall, metres."""
CAMERA_CLEARANCE_M = 0.3
"""Smallest distance between the camera centre and a mover's bounding sphere, metres."""
VIEW_HALF_TAN = 0.625
"""tan of the horizontal half field of view of every synthetic size (fx = 0.8 W)."""
TEXTURE_COMPONENTS = 16
"""Sinusoids per texture."""
TEXTURE_CYCLES_PER_M = (0.4, 30.0)
"""Frequency range of the room and mover textures, cycles per metre."""
MAX_PLACEMENT_TRIES = 200
"""Draws of mover paths before giving up on a seed."""


@dataclass(frozen=True)
class Texture:
    """Solid colour field ``c(p) = base + sum_k amplitudes[k] * sin(2 pi f_k d_k . p + phase_k)``.

    Attributes:
        base: [3] float64 mean RGB, 0..255 units.
        directions: [K, 3] float64 unit wave directions in the surface's frame.
        frequencies: [K] float64 cycles per metre.
        phases: [K] float64 radians.
        amplitudes: [K, 3] float64 RGB amplitude of each component.
    """

    base: np.ndarray
    directions: np.ndarray
    frequencies: np.ndarray
    phases: np.ndarray
    amplitudes: np.ndarray


@dataclass(frozen=True)
class Mover:
    """A rigid textured primitive with a pose per frame.

    Attributes:
        name: label written to objects.json.
        shape: ``"sphere"`` or ``"box"``.
        size: ``(radius,)`` for a sphere, ``(hx, hy, hz)`` half extents for a box, metres.
        motion: ``"moving"``, ``"static_then_moving"`` or ``"entering"``.
        T_wo: [N, 4, 4] float64 object-to-world pose per frame.
        texture: colour field in the object frame.
    """

    name: str
    shape: str
    size: tuple[float, ...]
    motion: str
    T_wo: np.ndarray
    texture: Texture

    @property
    def moving(self) -> np.ndarray:
        """[N] bool: the pose at frame k differs from the pose at frame k-1 or k+1."""
        return moving_flags(self.T_wo)

    @property
    def bounding_radius(self) -> float:
        """Radius in metres of the sphere around the object origin that holds the primitive."""
        return float(np.linalg.norm(self.size))

    def primitive(self, k: int) -> Primitive:
        """The primitive at frame ``k`` for the ray caster."""
        return Primitive(self.shape, self.size, self.T_wo[k])


@dataclass(frozen=True)
class Scene:
    """Everything the synthetic renderer needs.

    Attributes:
        room_min, room_max: [3] float64 world corners of the room box, metres.
        room_textures: six textures in world coordinates, faces ordered -x, +x, -y, +y, -z, +z.
        movers: the moving objects.
        T_wc: [N, 4, 4] float64 camera-to-world pose per frame.
    """

    room_min: np.ndarray
    room_max: np.ndarray
    room_textures: tuple[Texture, ...]
    movers: tuple[Mover, ...]
    T_wc: np.ndarray


def sequence_time(frames: int) -> np.ndarray:
    """[frames] float64 normalised time ``k / (frames - 1)`` (all zeros for one frame)."""
    return np.arange(frames, dtype=np.float64) / max(frames - 1, 1)


def random_texture(rng: np.random.Generator, cycles: tuple[float, float] = TEXTURE_CYCLES_PER_M) -> Texture:
    """A texture of TEXTURE_COMPONENTS sinusoids with log-uniform frequencies.

    Args:
        rng: drawn from in a fixed order.
        cycles: lowest and highest frequency, cycles per metre.

    Returns:
        A texture whose colour has a standard deviation of about 45 per channel.
    """
    k = TEXTURE_COMPONENTS
    directions = rng.normal(size=(k, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    lo, hi = np.log(cycles)
    frequencies = np.exp(rng.uniform(lo, hi, k))
    phases = rng.uniform(0.0, 2.0 * np.pi, k)
    amplitudes = rng.normal(scale=45.0 * np.sqrt(2.0 / k), size=(k, 3))
    base = rng.uniform(60.0, 195.0, 3)
    return Texture(base, directions, frequencies, phases, amplitudes)


def texture_colour(texture: Texture, points: np.ndarray, normals: np.ndarray,
                   footprint: np.ndarray) -> np.ndarray:
    """Prefiltered colour of surface points.

    Each sinusoid is scaled by ``exp(-2 pi^2 f_t^2 sigma^2)``, the response of a Gaussian of
    std ``sigma = footprint / 2`` to its frequency ``f_t`` along the surface (the part of the
    wave vector tangent to the surface).

    Args:
        texture: the colour field.
        points: [N, 3] float64 surface points in the texture's frame, metres.
        normals: [N, 3] float64 unit surface normals in the same frame.
        footprint: [N] float64 pixel footprint on the surface, metres.

    Returns:
        [N, 3] float32 RGB, 0..255 units (not clipped). Evaluated in float32 (phase error
        below 1e-4 rad in the room), which is ten times faster than float64.
    """
    f32 = np.float32
    wave = (2.0 * np.pi * texture.frequencies[:, None] * texture.directions).astype(f32)  # [K, 3] rad/m
    phase = points.astype(f32) @ wave.T + texture.phases.astype(f32)
    along_normal = normals.astype(f32) @ texture.directions.T.astype(f32)  # [N, K]
    tangent_f2 = texture.frequencies.astype(f32) ** 2 * np.clip(1.0 - along_normal ** 2, 0.0, 1.0)
    sigma2 = (0.5 * footprint[:, None].astype(f32)) ** 2
    gain = np.exp(f32(-2.0 * np.pi ** 2) * tangent_f2 * sigma2)
    return texture.base.astype(f32) + (np.sin(phase) * gain) @ texture.amplitudes.astype(f32)


def shade(hits: Hits, textures: tuple[Texture, ...], directions_c: np.ndarray, focal: float) -> np.ndarray:
    """Colour of each ray's hit from the texture of the surface it hit.

    Args:
        hits: nearest hits; ``hits.index`` selects the texture, points and normals are in the
            texture's frame.
        textures: one per surface index.
        directions_c: [N, 3] float64 camera ray directions (z = 1).
        focal: focal length in pixels.

    Returns:
        [N, 3] uint8 RGB, 0 where nothing is hit.
    """
    footprint = pixel_footprint(hits, directions_c, focal)
    colour = np.zeros((len(hits.depth), 3))
    for i, texture in enumerate(textures):
        sel = np.nonzero(hits.index == i)[0]
        if len(sel):
            colour[sel] = texture_colour(texture, hits.points[sel], hits.normals[sel], footprint[sel])
    return np.clip(np.rint(colour), 0, 255).astype(np.uint8)


def axis_angle_matrices(axis: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Rotations about one axis.

    Args:
        axis: [3] rotation axis (normalised here).
        angles: [N] float64 radians, right-handed about ``axis``.

    Returns:
        [N, 3, 3] float64 rotation matrices.
    """
    axis = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    angles = np.asarray(angles, np.float64)
    q = np.concatenate([np.cos(0.5 * angles)[:, None], np.sin(0.5 * angles)[:, None] * axis], axis=1)
    return quat_to_matrix(torch.from_numpy(q)).numpy()


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """[3, 3] float64 rotation drawn uniformly (normalised Gaussian quaternion)."""
    q = rng.normal(size=(1, 4))
    return quat_to_matrix(torch.from_numpy(q)).numpy()[0]


def poses(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """[N, 4, 4] float64 rigid transforms from [N, 3, 3] rotations and [N, 3] translations."""
    T = np.tile(np.eye(4), (len(t), 1, 1))
    T[:, :3, :3] = R
    T[:, :3, 3] = t
    return T


def moving_flags(T: np.ndarray) -> np.ndarray:
    """[N] bool: pose k differs from pose k-1 or pose k+1.

    Args:
        T: [N, 4, 4] float64 poses of one object.
    """
    changed = np.any(T[1:] != T[:-1], axis=(1, 2))  # [N-1], between k and k+1
    flags = np.zeros(len(T), bool)
    flags[1:] |= changed
    flags[:-1] |= changed
    return flags


def wobble(rng: np.random.Generator, s: np.ndarray, amplitude: float) -> np.ndarray:
    """A smooth hand-held-like signal: a slow sinusoid plus a faster one of a fifth its size.

    Args:
        rng: draws the two frequencies (0.4-0.9 and 1.5-3 cycles per sequence) and phases.
        s: [N] float64 normalised time.
        amplitude: size of the slow part (any unit).

    Returns:
        [N] float64, in the unit of ``amplitude``.
    """
    slow, fast = rng.uniform(0.4, 0.9), rng.uniform(1.5, 3.0)
    p_slow, p_fast = rng.uniform(0.0, 2.0 * np.pi, 2)
    return amplitude * (np.sin(2 * np.pi * slow * s + p_slow) + 0.2 * np.sin(2 * np.pi * fast * s + p_fast))


def camera_path(rng: np.random.Generator, s: np.ndarray) -> np.ndarray:
    """Camera-to-world poses: +-15 cm sideways, +-5 cm vertical, +-12 cm forward; yaw +-7 deg,
    pitch 12 +- 3 deg down, roll +-2.5 deg (plus 20 % faster jitter on every term).

    Args:
        rng: drawn from in a fixed order.
        s: [N] float64 normalised time.

    Returns:
        [N, 4, 4] float64 ``T_wc``.
    """
    centre = np.stack([wobble(rng, s, 0.15), wobble(rng, s, 0.05), wobble(rng, s, 0.12)], axis=1)
    yaw = np.deg2rad(wobble(rng, s, 7.0))
    pitch = np.deg2rad(12.0 + wobble(rng, s, 3.0))
    roll = np.deg2rad(wobble(rng, s, 2.5))
    R = (axis_angle_matrices([0, 1, 0], yaw) @ axis_angle_matrices([1, 0, 0], -pitch)
         @ axis_angle_matrices([0, 0, 1], roll))
    return poses(R, centre)


def orbiter(rng: np.random.Generator, s: np.ndarray) -> Mover:
    """A box that translates and tumbles for the whole sequence, in the upper middle of the view.

    Args:
        rng: drawn from in a fixed order.
        s: [N] float64 normalised time.
    """
    half = tuple(float(h) for h in np.array([0.3, 0.24, 0.2]) * rng.uniform(0.9, 1.1))
    f, g = rng.uniform(0.6, 0.9), rng.uniform(0.8, 1.6)
    phi, psi = rng.uniform(0.0, 2.0 * np.pi, 2)
    centre = np.stack([0.85 * np.sin(2 * np.pi * f * s + phi),
                       -0.15 + 0.08 * np.sin(2 * np.pi * g * s + psi),
                       2.9 + 0.3 * np.cos(2 * np.pi * f * s + phi)], axis=1)
    spin = rng.choice([-1.0, 1.0]) * rng.uniform(1.5, 2.5)
    R = random_rotation(rng) @ axis_angle_matrices(rng.normal(size=3), spin * s)
    return Mover("orbiter", "box", half, "moving", poses(R, centre), random_texture(rng))


def sleeper(rng: np.random.Generator, s: np.ndarray) -> Mover:
    """A sphere near the floor, at rest for s <= 1/3, then rolling right and away at constant speed.

    Args:
        rng: drawn from in a fixed order.
        s: [N] float64 normalised time.
    """
    radius = 0.3 * rng.uniform(0.9, 1.1)
    start = np.array([-0.8 + rng.uniform(-0.1, 0.1), ROOM_MAX[1] - radius - 0.08, 2.2 + rng.uniform(-0.1, 0.1)])
    u = np.clip((s - 1.0 / 3.0) * 1.5, 0.0, 1.0)
    u[u < 1e-12] = 0.0  # a frame at s = 1/3 up to rounding is still at rest
    travel = np.stack([0.6 * u, np.zeros_like(u), 0.25 * np.sin(0.5 * np.pi * u)], axis=1)
    R = random_rotation(rng) @ axis_angle_matrices([0, 0, 1], 0.6 * u / radius)
    return Mover("sleeper", "sphere", (float(radius),), "static_then_moving", poses(R, start + travel),
                 random_texture(rng))


def entrant(rng: np.random.Generator, s: np.ndarray) -> Mover:
    """A box that starts right of the view, close to the camera, and slides in (easing out).

    Args:
        rng: drawn from in a fixed order.
        s: [N] float64 normalised time.
    """
    half = tuple(float(h) for h in np.array([0.2, 0.17, 0.18]) * rng.uniform(0.9, 1.1))
    start = np.array([2.0, 0.75, 1.0 + rng.uniform(-0.05, 0.05)])
    end = np.array([0.75 + rng.uniform(-0.1, 0.1), 0.75, 2.3 + rng.uniform(-0.1, 0.1)])
    ease = 1.0 - (1.0 - s) ** 2
    R = random_rotation(rng) @ axis_angle_matrices([0, 1, 0], 1.5 * ease)
    return Mover("entrant", "box", half, "entering", poses(R, start + ease[:, None] * (end - start)),
                 random_texture(rng))


def clearance(movers: tuple[Mover, ...], T_wc: np.ndarray, room: tuple[np.ndarray, np.ndarray] | None,
              margin: float = CLEARANCE_M, camera_margin: float = CAMERA_CLEARANCE_M) -> float:
    """Smallest gap over all frames between bounding spheres, walls and the camera.

    Args:
        movers: objects whose ``T_wo`` have N frames.
        T_wc: [N, 4, 4] float64 camera poses.
        room: ``(room_min, room_max)`` [3] float64 world corners, or None for no walls.
        margin: required gap between two movers and between a mover and a wall, metres.
        camera_margin: required gap between the camera centre and a mover, metres.

    Returns:
        Metres: the minimum of sphere-sphere gaps minus ``margin``, sphere-wall gaps minus
        ``margin`` and sphere-camera gaps minus ``camera_margin`` (negative = too close).
    """
    centres = [m.T_wo[:, :3, 3] for m in movers]
    radii = [m.bounding_radius for m in movers]
    gaps = [np.inf]
    for i in range(len(movers)):
        gaps.append(np.min(np.linalg.norm(centres[i] - T_wc[:, :3, 3], axis=1)) - radii[i] - camera_margin)
        if room is not None:
            to_wall = np.minimum(centres[i] - room[0], room[1] - centres[i])
            gaps.append(np.min(to_wall) - radii[i] - margin)
        for j in range(i + 1, len(movers)):
            gaps.append(np.min(np.linalg.norm(centres[i] - centres[j], axis=1)) - radii[i] - radii[j] - margin)
    return float(min(gaps))


def right_of_view(mover: Mover, T_wc: np.ndarray) -> bool:
    """Whether the bounding sphere at frame 0 lies wholly right of the horizontal field of view.

    Args:
        mover: the object.
        T_wc: [4, 4] float64 camera pose of frame 0.
    """
    p = np.linalg.inv(T_wc)[:3] @ np.append(mover.T_wo[0, :3, 3], 1.0)  # camera frame
    # Inward unit normal of the right side plane x = VIEW_HALF_TAN * z.
    n = np.array([-1.0, 0.0, VIEW_HALF_TAN]) / np.hypot(1.0, VIEW_HALF_TAN)
    return bool(n @ p < -mover.bounding_radius)


def synthetic_scene(seed: int, frames: int) -> Scene:
    """The seeded synthetic scene: room textures, camera path and three movers.

    Draws are repeated (in a seeded order) until the movers keep CLEARANCE_M from each other
    and the walls, CAMERA_CLEARANCE_M from the camera, and the entrant starts out of view.

    Args:
        seed: non-negative integer.
        frames: number of frames N >= 1.

    Returns:
        The scene; the same arguments always give the same scene.
    """
    rng = np.random.default_rng([seed, 0])
    s = sequence_time(frames)
    room = (np.array(ROOM_MIN), np.array(ROOM_MAX))
    room_textures = tuple(random_texture(rng) for _ in range(6))
    for _ in range(MAX_PLACEMENT_TRIES):
        T_wc = camera_path(rng, s)
        movers = (orbiter(rng, s), sleeper(rng, s), entrant(rng, s))
        if clearance(movers, T_wc, room) >= 0.0 and right_of_view(movers[2], T_wc[0]):
            return Scene(room[0], room[1], room_textures, movers, T_wc)
    raise RuntimeError(f"seed {seed}: no valid mover placement in {MAX_PLACEMENT_TRIES} draws")
