"""A small ray-cast scene of planes with exact depth and exact object masks, for the refiner tests.

Camera at the origin looking down +z (x right, y down), 80x60 pixels. A back wall at z = 3 m, a
floor at y = 1 m, a ``box`` whose front face (z = 1.8 m, x in [-0.6, -0.2], y in [0.2, 1.0])
stands on the floor, a ``board`` whose front face (z = 2.9 m, x in [0.3, 0.9], y in [-0.6, -0.2])
lies 0.1 m in front of the wall, parallel to it, and a ``crate`` in the air
(z = 2.2 m, x in [0.1, 0.5], y in [0.1, 0.35]). Only the faces towards the camera are modelled: the
object masks are the pixels where each face is the nearest surface.
"""

import numpy as np
import torch

from d2gslam_warp.geometry.camera import Intrinsics

K = Intrinsics(70.0, 70.0, 39.5, 29.5, 80, 60)
FLOOR_Y = 0.6
WALL_Z = 3.0
FACES = {
    "box": (1.8, (-0.6, -0.2), (0.0, 0.6)),
    "board": (2.9, (0.3, 0.9), (-0.6, -0.2)),
    "crate": (2.2, (0.1, 0.5), (0.1, 0.35)),
}
"""Front faces: name -> (z, (x_min, x_max), (y_min, y_max)), metres."""


def planar_scene(objects: tuple[str, ...] = tuple(FACES),
                 shifts: dict[str, float] | None = None) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """[60, 80] float32 depth (metres) of the room with ``objects``, each moved along x by its
    ``shifts`` entry (metres, default none), and each object's [60, 80] bool mask."""
    v, u = np.mgrid[0:K.height, 0:K.width].astype(np.float64)
    rx, ry = (u - K.cx) / K.fx, (v - K.cy) / K.fy
    depth = np.full(u.shape, WALL_Z)
    floor = np.where(ry > 0, FLOOR_Y / np.maximum(ry, 1e-9), np.inf)
    depth = np.minimum(depth, floor)
    owner = np.full(u.shape, "", dtype=object)
    for name in objects:
        z, (x0, x1), (y0, y1) = FACES[name]
        x0, x1 = x0 + (shifts or {}).get(name, 0.0), x1 + (shifts or {}).get(name, 0.0)
        hit = (rx * z >= x0) & (rx * z <= x1) & (ry * z >= y0) & (ry * z <= y1) & (z < depth)
        depth[hit] = z
        owner[hit] = name
    masks = {name: torch.from_numpy(owner == name) for name in objects}
    return torch.from_numpy(depth.astype(np.float32)), masks


def pitched_scene(pitch_deg: float = 15.0) -> tuple[torch.Tensor, torch.Tensor]:
    """[60, 80] float32 depth (metres) and [60, 80] bool mask of a ``walker`` face (z = 2.5 m,
    x in [-0.3, 0.3], from y = -0.5 m down to the floor at y = FLOOR_Y) standing on the floor in
    front of the wall, seen by the camera at the origin pitched down by ``pitch_deg`` (as a
    camera held above the floor looks at a person standing on it)."""
    v, u = np.mgrid[0:K.height, 0:K.width].astype(np.float64)
    c, s = np.cos(np.radians(pitch_deg)), np.sin(np.radians(pitch_deg))
    d_cam = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u)], axis=-1)
    R_wc = np.array([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]])  # camera y (down) tilts towards +z
    d = d_cam @ R_wc.T  # world ray directions; the camera z component of d_cam is 1
    t_wall = np.where(d[..., 2] > 0, WALL_Z / np.maximum(d[..., 2], 1e-9), np.inf)
    t_floor = np.where(d[..., 1] > 0, FLOOR_Y / np.maximum(d[..., 1], 1e-9), np.inf)
    t_face = np.where(d[..., 2] > 0, 2.5 / np.maximum(d[..., 2], 1e-9), np.inf)
    hit = np.where(np.isfinite(t_face)[..., None], t_face[..., None] * d[..., :2], np.inf)
    on_face = (np.abs(hit[..., 0]) <= 0.3) & (hit[..., 1] >= -0.5) & (hit[..., 1] <= FLOOR_Y)
    t_face = np.where(on_face, t_face, np.inf)
    t = np.minimum(np.minimum(t_wall, t_floor), t_face)
    return torch.from_numpy(t.astype(np.float32)), torch.from_numpy(on_face & (t_face <= np.minimum(t_wall, t_floor)))
