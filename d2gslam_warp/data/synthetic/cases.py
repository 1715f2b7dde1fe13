"""Harder synthetic scenes for motion separation: the same room and camera path as the default
scene (``scene.synthetic_scene``), other objects.

* ``contact``: movers that touch static surfaces and move from frame 0: a tall ``walker`` standing
  on the floor and walking across the view, a ``slider`` sliding along the top of a static
  ``table``, and a ``leaner`` (a cabinet 0.3 m deep) sliding along the back wall it touches (the
  walker passes in front of it, so it is partly occluded at times). The leaner stands out from the
  wall by more than ``separation.geometric_threshold`` (0.2 m): a thinner board, sliding along
  the wall parallel to it, moves no depth by that much and leaves the detector nothing to find.
* ``occlusion``: a floor-to-ceiling static ``pillar`` with a ``passer`` moving behind it (partly,
  then wholly hidden), and an ``entrant`` moving from frame 0 that enters from the left border.
* ``clutter``: no mover at all; a static ``table`` with a ``box`` on it, a ``crate`` on the floor
  and a ``shelf`` against the back wall: strong depth edges and nothing that moves.

Static objects are axis-aligned boxes with ``motion == "static"`` (never in a motion mask); the
ground-truth mesh (``mesh.ply``) holds them with the room. Contacts are exact: a box that stands
on a surface has its bottom face in that surface's plane at every frame. Positions vary a few
centimetres with the seed (stream 0, drawn after the room textures and the camera path).
"""

import numpy as np

from d2gslam_warp.data.synthetic.scene import (ROOM_MAX, ROOM_MIN, Mover, Scene, camera_path, poses, random_texture,
                                               sequence_time)

CASES = ("default", "contact", "occlusion", "clutter")
"""Scene names of ``d2gslam generate synthetic --case`` (``default``: ``scene.synthetic_scene``)."""

FLOOR_Y = ROOM_MAX[1]
"""World y of the floor (y points down), metres."""
BACK_WALL_Z = ROOM_MAX[2]
"""World z of the back wall, metres."""


def box(name: str, motion: str, half: tuple[float, float, float], centres: np.ndarray,
        rng: np.random.Generator) -> Mover:
    """An axis-aligned box with centre ``centres`` [N, 3] (world metres) at each frame."""
    return Mover(name, "box", tuple(float(h) for h in half), motion, poses(np.tile(np.eye(3), (len(centres), 1, 1)),
                                                                           centres), random_texture(rng))


def still(point: np.ndarray, frames: int) -> np.ndarray:
    """[frames, 3] the same centre at every frame."""
    return np.tile(np.asarray(point, np.float64), (frames, 1))


def along(start: np.ndarray, end: np.ndarray, s: np.ndarray) -> np.ndarray:
    """[N, 3] centres moving at constant speed from ``start`` (s = 0) to ``end`` (s = 1)."""
    return np.asarray(start, np.float64) + s[:, None] * (np.asarray(end, np.float64) - np.asarray(start, np.float64))


def table(rng: np.random.Generator, frames: int, jitter: np.ndarray) -> Mover:
    """The static table on the floor, right of the middle: top at y = 0.9 m."""
    half = (0.45, 0.25, 0.3)
    return box("table", "static", half, still([0.8 + jitter[0], FLOOR_Y - half[1], 2.6 + jitter[1]], frames), rng)


def top_of(support: Mover) -> float:
    """World y of the top face of a static box (y points down)."""
    return float(support.T_wo[0, 1, 3] - support.size[1])


def contact_objects(rng: np.random.Generator, s: np.ndarray) -> tuple[Mover, ...]:
    n = len(s)
    jitter = rng.uniform(-0.05, 0.05, 6)
    support = table(rng, n, jitter[:2])
    walker_half = (0.2, 0.55, 0.15)
    walker = box("walker", "moving", walker_half,
                 along([-1.2 + jitter[2], FLOOR_Y - walker_half[1], 2.8], [-0.2 + jitter[2], FLOOR_Y - walker_half[1],
                                                                            2.8], s), rng)
    slider_half = (0.12, 0.08, 0.1)
    x0, z0 = support.T_wo[0, 0, 3], support.T_wo[0, 2, 3]
    slider_y = top_of(support) - slider_half[1]
    slider = box("slider", "moving", slider_half,
                 along([x0 - 0.3, slider_y, z0 + jitter[3]], [x0 + 0.3, slider_y, z0 + jitter[3]], s), rng)
    leaner_half = (0.3, 0.2, 0.15)
    leaner = box("leaner", "moving", leaner_half,
                 along([-0.6 + jitter[4], -0.2 + jitter[5], BACK_WALL_Z - leaner_half[2]],
                       [0.3 + jitter[4], -0.2 + jitter[5], BACK_WALL_Z - leaner_half[2]], s), rng)
    return support, walker, slider, leaner


def occlusion_objects(rng: np.random.Generator, s: np.ndarray) -> tuple[Mover, ...]:
    n = len(s)
    jitter = rng.uniform(-0.05, 0.05, 4)
    pillar_half = (0.15, 0.5 * (FLOOR_Y - ROOM_MIN[1]), 0.15)
    pillar = box("pillar", "static", pillar_half, still([jitter[0], 0.5 * (FLOOR_Y + ROOM_MIN[1]), 2.0], n), rng)
    passer = box("passer", "moving", (0.25, 0.2, 0.2), along([-1.0, 0.2 + jitter[1], 3.2], [1.0, 0.2 + jitter[1], 3.2],
                                                             s), rng)
    entrant = box("entrant", "moving", (0.18, 0.15, 0.15),
                  along([-1.9, 0.4 + jitter[2], 1.6 + jitter[3]], [-0.55, 0.4 + jitter[2], 1.8 + jitter[3]], s), rng)
    return pillar, passer, entrant


def clutter_objects(rng: np.random.Generator, s: np.ndarray) -> tuple[Mover, ...]:
    n = len(s)
    jitter = rng.uniform(-0.05, 0.05, 4)
    support = table(rng, n, jitter[:2])
    on_table_half = (0.1, 0.15, 0.1)
    on_table = box("box", "static", on_table_half,
                   still([support.T_wo[0, 0, 3] - 0.15, top_of(support) - on_table_half[1], 2.5], n), rng)
    crate_half = (0.25, 0.3, 0.25)
    crate = box("crate", "static", crate_half, still([-0.9 + jitter[2], FLOOR_Y - crate_half[1], 2.4], n), rng)
    shelf_half = (0.4, 0.04, 0.15)
    shelf = box("shelf", "static", shelf_half, still([-0.5 + jitter[3], -0.3, BACK_WALL_Z - shelf_half[2]], n), rng)
    return support, on_table, crate, shelf


BUILDERS = {"contact": contact_objects, "occlusion": occlusion_objects, "clutter": clutter_objects}


def case_scene(case: str, seed: int, frames: int) -> Scene:
    """The scene of one of ``CASES`` other than ``default``: the default scene's room textures
    and camera path for ``seed``, and the case's objects (module docstring)."""
    rng = np.random.default_rng([seed, 0])
    s = sequence_time(frames)
    room_textures = tuple(random_texture(rng) for _ in range(6))
    T_wc = camera_path(rng, s)
    return Scene(np.array(ROOM_MIN), np.array(ROOM_MAX), room_textures, BUILDERS[case](rng, s), T_wc)
