"""Rendering and writing the fully synthetic dynamic sequence."""

import dataclasses
import math
import os
from pathlib import Path

import numpy as np

from d2gslam_warp.data.synthetic.cases import CASES, case_scene
from d2gslam_warp.data.synthetic.raycast import FACE_COUNT, cast_primitives, cast_room, pixel_directions, world_rays
from d2gslam_warp.data.synthetic.scene import Scene, shade, synthetic_scene
from d2gslam_warp.data.synthetic.writer import (
    DEPTH_SCALE,
    TumFolderWriter,
    objects_document,
    quantise_depth,
)
from d2gslam_warp.errors import InputError
from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.io.claim import fresh_output
from d2gslam_warp.progress import track

START_TIME = 1000.0
"""Timestamp of frame 0, seconds."""
RATE_HZ = 30.0
FOCAL_PER_WIDTH = 0.8
"""fx = fy = FOCAL_PER_WIDTH * width (a 64 deg horizontal field of view, like a Kinect)."""
MIN_SIZE = (64, 48)
MAX_SIZE = (640, 480)


def synthetic_intrinsics(width: int, height: int) -> Intrinsics:
    """The synthetic camera: ``fx = fy = 0.8 * width``, ``cx = (width - 1) / 2``,
    ``cy = (height - 1) / 2``, no distortion."""
    focal = FOCAL_PER_WIDTH * width
    return Intrinsics(focal, focal, (width - 1) / 2.0, (height - 1) / 2.0, width, height)


def frame_timestamps(frames: int) -> np.ndarray:
    """[frames] float64 seconds ``START_TIME + k / RATE_HZ`` rounded to microseconds."""
    return np.round(START_TIME + np.arange(frames) / RATE_HZ, 6)


def render_frame(scene: Scene, k: int, intrinsics: Intrinsics,
                 directions_c: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ray-cast frame ``k`` of the scene.

    Args:
        scene: the synthetic scene.
        k: frame index.
        intrinsics: camera of the image.
        directions_c: [H * W, 3] float64 pixel-centre ray directions (see ``pixel_directions``).

    Returns:
        ``(rgb, depth, surface)``: [H, W, 3] uint8 RGB, [H, W] float64 exact depth in metres of the
        pixel-centre ray, [H, W] int64 nearest surface (0-5 room faces, 6 + i mover i).
    """
    h, w = intrinsics.height, intrinsics.width
    origin, d = world_rays(scene.T_wc[k], directions_c)
    hits = cast_room(origin, d, scene.room_min, scene.room_max)
    hits.take(cast_primitives(origin, d, [m.primitive(k) for m in scene.movers]), offset=FACE_COUNT)
    textures = scene.room_textures + tuple(m.texture for m in scene.movers)
    rgb = shade(hits, textures, directions_c, intrinsics.fx)
    return rgb.reshape(h, w, 3), hits.depth.reshape(h, w), hits.index.reshape(h, w)


def degrade_depth(depth: np.ndarray, rng: np.random.Generator, depth_noise: float,
                  hole_fraction: float) -> np.ndarray:
    """Kinect-like depth errors.

    Draws one normal and one uniform sample per pixel whatever the options, so the hole pattern
    does not depend on the noise level.

    Args:
        depth: [H, W] float64 exact depth, metres.
        rng: the noise stream.
        depth_noise: noise std at 1 m, metres; the std at depth z is ``depth_noise * z^2``.
        hole_fraction: probability that a pixel becomes invalid (0).

    Returns:
        [H, W] float64 metres, 0 at holes.
    """
    noise = rng.standard_normal(depth.shape)
    holes = rng.random(depth.shape) < hole_fraction
    return np.where(holes, 0.0, depth + depth_noise * depth * depth * noise)


def check_options(width: int, height: int, frames: int, seed: int, depth_noise: float,
                  hole_fraction: float, case: str = "default") -> None:
    """Raise InputError naming the command-line option of the first bad argument."""
    if case not in CASES:
        raise InputError(f"--case: {case!r} is not one of {', '.join(CASES)}")
    if not (MIN_SIZE[0] <= width <= MAX_SIZE[0] and MIN_SIZE[1] <= height <= MAX_SIZE[1]):
        raise InputError(f"--size: {width}x{height} is outside {MIN_SIZE[0]}x{MIN_SIZE[1]} .. "
                         f"{MAX_SIZE[0]}x{MAX_SIZE[1]}")
    if frames < 1:
        raise InputError(f"--frames: must be at least 1, got {frames}")
    if seed < 0:
        raise InputError(f"--seed: must be >= 0, got {seed}")
    if not (math.isfinite(depth_noise) and depth_noise >= 0.0):
        raise InputError(f"--depth-noise: must be >= 0, got {depth_noise}")
    if not (0.0 <= hole_fraction < 1.0):
        raise InputError(f"--holes: must be in [0, 1), got {hole_fraction}")


def generate_synthetic(out_dir: str | os.PathLike, width: int = 320, height: int = 240, frames: int = 60,
                       seed: int = 0, depth_noise: float = 0.0, hole_fraction: float = 0.0,
                       progress: bool = True, movers: bool = True, case: str = "default") -> Path:
    """Render the synthetic dynamic sequence into ``out_dir`` (layout in the package docstring).

    Args:
        out_dir: output folder; must not exist or be empty. Written atomically.
        width, height: image size, 64x48 to 640x480.
        frames: number of frames, 30 Hz.
        seed: selects textures, camera path and mover paths (stream 0) and depth noise (stream 1).
        depth_noise: depth noise std at 1 m in metres (std grows with depth squared); 0 = exact.
        hole_fraction: fraction of pixels whose depth is set invalid at random; 0 = none.
        progress: report progress on stderr.
        movers: False renders the same room and camera path without the moving objects (a static
            scene; ``objects.json`` then lists only the static ones and every mask is empty).
        case: the scene: ``"default"`` (``scene.synthetic_scene``) or one of the harder ones of
            ``cases.py`` (``contact``, ``occlusion``, ``clutter``).

    Returns:
        The output folder.

    Raises:
        InputError: a bad option, or ``out_dir`` is not empty.
    """
    check_options(width, height, frames, seed, depth_noise, hole_fraction, case)
    scene = synthetic_scene(seed, frames) if case == "default" else case_scene(case, seed, frames)
    if not movers:
        scene = dataclasses.replace(scene, movers=tuple(m for m in scene.movers if m.motion == "static"))
    intrinsics = synthetic_intrinsics(width, height)
    directions_c = pixel_directions(intrinsics)
    noise_rng = np.random.default_rng([seed, 1])
    timestamps = frame_timestamps(frames)
    moving = np.array([m.moving for m in scene.movers], dtype=bool).reshape(len(scene.movers), frames)  # [M, N]
    with fresh_output(out_dir, "generate synthetic") as tmp:
        writer = TumFolderWriter(tmp)
        for k in track(range(frames), frames, "rendering synthetic frames", progress):
            rgb, depth, surface = render_frame(scene, k, intrinsics, directions_c)
            moving_ids = FACE_COUNT + np.nonzero(moving[:, k])[0]
            mask = np.isin(surface, moving_ids)
            depth = degrade_depth(depth, noise_rng, depth_noise, hole_fraction)
            writer.add(float(timestamps[k]), rgb, quantise_depth(depth), mask)
        generator = {"mode": "synthetic", "case": case, "seed": seed, "width": width, "height": height,
                     "frames": frames, "depth_noise": depth_noise, "hole_fraction": hole_fraction, "movers": movers,
                     "rate_hz": RATE_HZ, "start_time": START_TIME, "depth_scale": DEPTH_SCALE,
                     "camera": "fx = fy = 0.8 * width, cx = (width - 1) / 2, cy = (height - 1) / 2"}
        writer.finish(scene.T_wc, intrinsics, objects_document(scene.movers, timestamps,
                                                               (scene.room_min, scene.room_max)), generator)
    return Path(out_dir)
