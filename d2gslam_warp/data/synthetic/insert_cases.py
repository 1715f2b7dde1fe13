"""Harder inserted movers for ``d2gslam generate insert --case``: movers that rest on the real
scene, enter from the image border, or move millimetres per frame.

* ``contact``: boxes resting on the real support plane (the desk of fr1/xyz) and sliding along it,
  about 0.3 m over the clip; the real objects on the desk hide them in part where they are nearer.
  The plane is fitted to the reference frame's depth (``support_plane``); each box's bottom face
  lies in it at every frame.
* ``slow``: the same boxes sliding ``SLOW_MM_PER_FRAME`` millimetres per frame.
* ``border``: floating movers (spheres and boxes, as the default case) that start outside the
  reference frame's view, beyond its left or right border, and move in to the default anchors
  by the last frame.

The default case is ``insert.inserted_movers``. Every draw comes from the generator passed in,
in a fixed order.
"""

import numpy as np

from d2gslam_warp.data.synthetic.raycast import pixel_directions
from d2gslam_warp.data.synthetic.scene import (
    Mover,
    axis_angle_matrices,
    poses,
    random_rotation,
    random_texture,
    sequence_time,
)
from d2gslam_warp.errors import InputError
from d2gslam_warp.geometry.camera import Intrinsics

INSERT_CASES = ("default", "contact", "slow", "border")
"""Mover sets of ``d2gslam generate insert --case``."""

PLANE_TOLERANCE_M = 0.015
"""A point of the reference frame lies on the support plane within this distance, metres."""
PLANE_MAX_TILT_DEG = 60.0
"""The support plane's upward normal is within this angle of the reference camera's up (-y)."""
PLANE_MIN_SHARE = 0.1
"""The support plane must hold at least this share of the reference frame's valid pixels."""
PLANE_TRIES = 300
"""RANSAC draws of three points for the support plane."""
SLIDE_M = 0.3
"""Travel of a ``contact`` box over the clip, metres."""
SLOW_MM_PER_FRAME = 3.0
"""Speed of a ``slow`` box, millimetres per frame."""
MOVER_CYCLES_PER_M = (3.0, 80.0)
"""Texture frequencies of the inserted movers, finer than the room's to suit their ~10 cm size."""
BOX_HALF_FRACTION = (0.06, 0.15, 0.05)
"""Half extents of a resting box along the slide, up and across, as fractions of the plane's
depth at its anchor: a tall box (about 0.27 m on fr1/xyz's desk), so that its outline stands out
from the desk behind it by more than ``separation.geometric_threshold`` (0.2 m); a flat one moves
no depth by that much and leaves the detector nothing to find."""


def camera_points(depth: np.ndarray, intrinsics: Intrinsics, step: int = 4) -> np.ndarray:
    """[M, 3] float64 camera-frame points of every ``step``-th pixel of ``depth`` [H, W] (metres)
    that has a reading."""
    directions = pixel_directions(intrinsics).reshape(intrinsics.height, intrinsics.width, 3)[::step, ::step]
    z = depth[::step, ::step].astype(np.float64)
    ok = z > 0
    return directions[ok] * z[ok][:, None]


def support_plane(rng: np.random.Generator, depth: np.ndarray,
                  intrinsics: Intrinsics) -> tuple[np.ndarray, float, np.ndarray]:
    """The dominant upward-facing plane the reference frame sees (a desk, a floor), by RANSAC
    over its points and a least-squares refit on the inliers.

    Args:
        rng: drawn from in a fixed order.
        depth: [H, W] float32 reference-frame depth, metres (0 = none).
        intrinsics: camera of the clip.

    Returns:
        ``(n, d, inliers)``: unit normal [3] pointing up (towards -y of the camera) and offset with
        ``n . p + d = 0`` for points ``p`` on the plane (reference camera frame, metres), and the
        [M, 3] inlier points.

    Raises:
        InputError: no plane within PLANE_MAX_TILT_DEG of up holds PLANE_MIN_SHARE of the points.
    """
    points = camera_points(depth, intrinsics)
    best, best_count = None, 0
    cos_tilt = np.cos(np.radians(PLANE_MAX_TILT_DEG))
    for _ in range(PLANE_TRIES):
        if len(points) < 3:
            break
        a, b, c = points[rng.choice(len(points), 3, replace=False)]
        n = np.cross(b - a, c - a)
        norm = np.linalg.norm(n)
        if norm < 1e-12:
            continue
        n = n / norm * (-1.0 if n[1] > 0 else 1.0)
        if -n[1] < cos_tilt:
            continue
        count = int(np.sum(np.abs(points @ n - n @ a) < PLANE_TOLERANCE_M))
        if count > best_count:
            best, best_count = (n, -float(n @ a)), count
    if best is None or best_count < PLANE_MIN_SHARE * len(points):
        raise InputError("generate insert --case: the middle frame shows no support plane facing up "
                         f"(a desk or a floor holding {PLANE_MIN_SHARE:.0%} of its pixels)")
    n, d = best
    inliers = points[np.abs(points @ n + d) < PLANE_TOLERANCE_M]
    centroid = inliers.mean(axis=0)
    n = np.linalg.svd(inliers - centroid)[2][2]
    n = n * (-1.0 if n[1] > 0 else 1.0)
    return n, -float(n @ centroid), inliers


def resting_boxes(rng: np.random.Generator, depth: np.ndarray, intrinsics: Intrinsics, T_wc_ref: np.ndarray,
                  frames: int, count: int, slow: bool) -> tuple[Mover, ...]:
    """``count`` boxes resting on the support plane and sliding along it (module docstring).

    The slide runs along the image's x axis projected into the plane, alternately left and right;
    the boxes stand side by side across it, 5 cm apart, around the inlier nearest the image
    centre, their faces parallel and perpendicular to the slide.

    Args:
        rng: drawn from in a fixed order.
        depth: [H, W] float32 reference-frame depth, metres.
        intrinsics: camera of the clip.
        T_wc_ref: [4, 4] float64 pose of the reference camera.
        frames: number of frames.
        count: number of boxes.
        slow: SLOW_MM_PER_FRAME per frame instead of SLIDE_M over the clip.
    """
    n, d, inliers = support_plane(rng, depth, intrinsics)
    along = np.array([1.0, 0.0, 0.0]) - n[0] * n
    along /= np.linalg.norm(along)
    across = np.cross(n, along)
    pixels = inliers[:, :2] / inliers[:, 2:]
    anchor = inliers[np.argmin(np.linalg.norm(pixels, axis=1))]
    half = np.array(BOX_HALF_FRACTION) * anchor[2] * rng.uniform(0.9, 1.1)
    travel = SLOW_MM_PER_FRAME * 1e-3 * (frames - 1) if slow else SLIDE_M
    s = sequence_time(frames)
    R = np.stack([along, -n, np.cross(along, -n)], axis=1)  # box x along the slide, y down into the plane
    movers = []
    for i in range(count):
        offset = (i - (count - 1) / 2.0) * (2.0 * half[2] + 0.05)
        direction = 1.0 if i % 2 == 0 else -1.0
        foot = anchor + offset * across + np.outer(direction * travel * (s - 0.5), along)  # [N, 3]
        centre = foot + half[1] * n
        T_wo = T_wc_ref @ poses(np.tile(R, (frames, 1, 1)), centre)
        movers.append(Mover(f"inserted_{i + 1}", "box", tuple(float(h) for h in half), "moving", T_wo,
                            random_texture(rng, MOVER_CYCLES_PER_M)))
    return tuple(movers)


def entering_movers(rng: np.random.Generator, anchors_c: np.ndarray, size: float, intrinsics: Intrinsics,
                    T_wc_ref: np.ndarray, frames: int) -> tuple[Mover, ...]:
    """Movers that start beyond the reference view's left (even ones) or right (odd ones)
    border, by twice their bounding radius, and move at constant speed to ``anchors_c`` [M, 3]
    (reference camera frame, metres) at the last frame, spinning; spheres and boxes alternate as
    in the default case, ``size`` metres."""
    s = sequence_time(frames)
    movers = []
    for i, anchor in enumerate(anchors_c):
        if i % 2 == 0:
            shape, extent = "sphere", (float(size),)
        else:
            shape, extent = "box", tuple(float(h) for h in size * np.array([0.85, 0.7, 0.75]))
        radius = float(np.linalg.norm(extent))
        edge = anchor[2] * (intrinsics.width / 2.0) / intrinsics.fx + 2.0 * radius
        start = np.array([-edge if i % 2 == 0 else edge, anchor[1], anchor[2]])
        centre = start + np.outer(s, anchor - start)
        spin = rng.choice([-1.0, 1.0]) * rng.uniform(2.0, 4.0)
        R = random_rotation(rng) @ axis_angle_matrices(rng.normal(size=3), spin * s)
        movers.append(Mover(f"inserted_{i + 1}", shape, extent, "entering", T_wc_ref @ poses(R, centre),
                            random_texture(rng, MOVER_CYCLES_PER_M)))
    return tuple(movers)
