"""Analytic ray casting of pixel-centre rays against a room box and rigid primitives, numpy float64.

Rays are ``o + t d`` with the camera-frame direction ``d_c = ((u - cx) / fx, (v - cy) / fy, 1)``
(not normalised) rotated into the world, so the ray parameter ``t`` of a hit is its depth (camera
z) in metres. Rigid transforms preserve ``t``, so primitives are intersected in their own frame.
Lens distortion is ignored: the image is an ideal pinhole image.
"""

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from d2gslam_warp.geometry.camera import Intrinsics

MIN_T = 1e-9
"""Hits closer than this ray parameter (metres of depth) are ignored."""
TINY_DIRECTION = 1e-300
"""Stands in for an exactly zero direction component, so slab divisions never give 0/0."""
FACE_COUNT = 6


class Primitive(NamedTuple):
    """A rigid primitive at one instant.

    Attributes:
        shape: ``"sphere"`` or ``"box"``.
        size: ``(radius,)`` or ``(hx, hy, hz)`` half extents, metres.
        T_wo: [4, 4] float64 object-to-world pose.
    """

    shape: str
    size: tuple[float, ...]
    T_wo: np.ndarray


@dataclass
class Hits:
    """Nearest surface along each ray.

    Attributes:
        depth: [N] float64 ray parameter = camera depth of the hit, metres; inf where nothing is hit.
        index: [N] int64 index of the surface hit, -1 where nothing is hit.
        points: [N, 3] float64 hit points in the hit surface's own frame, metres (0 where no hit).
        normals: [N, 3] float64 unit normals in that frame, facing the ray (0 where no hit).
        cos_incidence: [N] float64 |cos| of the angle between ray and normal (1 where no hit).
    """

    depth: np.ndarray
    index: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    cos_incidence: np.ndarray

    @classmethod
    def empty(cls, n: int) -> "Hits":
        """Hits of ``n`` rays that meet nothing."""
        return cls(np.full(n, np.inf), np.full(n, -1, np.int64), np.zeros((n, 3)), np.zeros((n, 3)), np.ones(n))

    @classmethod
    def scattered(cls, n: int, rows: np.ndarray, depth: np.ndarray, points: np.ndarray, normals: np.ndarray,
                  d: np.ndarray) -> "Hits":
        """Hits of ``n`` rays of which only ``rows`` meet the surface.

        Args:
            n: number of rays.
            rows: [R] int64 rays that hit.
            depth: [R] float64 ray parameters of the hits, metres.
            points: [R, 3] float64 hit points, metres.
            normals: [R, 3] float64 unit normals (same frame as ``points`` and ``d``).
            d: [R, 3] float64 directions of the hitting rays.
        """
        hits = cls.empty(n)
        hits.depth[rows] = depth
        hits.index[rows] = 0
        hits.points[rows] = points
        hits.normals[rows] = normals
        hits.cos_incidence[rows] = incidence(d, normals)
        return hits

    def take(self, other: "Hits", offset: int) -> None:
        """Replace, in place, rays where ``other`` is nearer; its indices are shifted by ``offset``.

        Args:
            other: hits of the same N rays.
            offset: added to ``other.index`` where it is taken.
        """
        nearer = other.depth < self.depth
        self.depth[nearer] = other.depth[nearer]
        self.index[nearer] = other.index[nearer] + offset
        self.points[nearer] = other.points[nearer]
        self.normals[nearer] = other.normals[nearer]
        self.cos_incidence[nearer] = other.cos_incidence[nearer]


def pixel_directions(intrinsics: Intrinsics) -> np.ndarray:
    """Camera-frame directions of every pixel-centre ray, row-major.

    Args:
        intrinsics: pinhole camera (distortion ignored).

    Returns:
        [H * W, 3] float64 ``((u - cx) / fx, (v - cy) / fy, 1)`` for pixel ``(u, v)``.
    """
    v, u = np.meshgrid(np.arange(intrinsics.height, dtype=np.float64),
                       np.arange(intrinsics.width, dtype=np.float64), indexing="ij")
    x = (u.ravel() - intrinsics.cx) / intrinsics.fx
    y = (v.ravel() - intrinsics.cy) / intrinsics.fy
    return np.stack([x, y, np.ones_like(x)], axis=1)


def safe_directions(d: np.ndarray) -> np.ndarray:
    """[N, 3] float64 copy of ``d`` [N, 3] with exact zeros replaced by TINY_DIRECTION."""
    return np.where(d == 0.0, TINY_DIRECTION, d)


def incidence(d: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """[N] float64 |cos| between directions [N, 3] and unit normals [N, 3] (same frame)."""
    return np.abs(np.sum(d * normals, axis=1)) / np.linalg.norm(d, axis=1)


def cast_room(origin: np.ndarray, d: np.ndarray, room_min: np.ndarray, room_max: np.ndarray) -> Hits:
    """Rays from inside an axis-aligned box to its walls.

    Args:
        origin: [3] float64 ray origin in the world, inside the box, metres.
        d: [N, 3] float64 world ray directions.
        room_min, room_max: [3] float64 box corners, metres.

    Returns:
        Hits in world coordinates; index = face ``2 * axis + (1 if the max side)``, normals point
        into the room. Every ray hits.
    """
    d = safe_directions(d)
    bound = np.where(d > 0, room_max, room_min)
    t_axis = (bound - origin) / d  # [N, 3] exit parameter per axis
    axis = np.argmin(t_axis, axis=1)
    rows = np.arange(len(d))
    t = t_axis[rows, axis]
    positive = d[rows, axis] > 0
    normals = np.zeros_like(d)
    normals[rows, axis] = np.where(positive, -1.0, 1.0)
    points = origin + t[:, None] * d
    # The exit coordinate is the wall's, exactly.
    points[rows, axis] = bound[rows, axis]
    return Hits(t, 2 * axis + positive, points, normals, incidence(d, normals))


def sphere_roots(o: np.ndarray, d: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ray parameters where rays cross a sphere centred at the origin.

    Args:
        o: [3] float64 ray origin, metres.
        d: [N, 3] float64 ray directions.
        radius: metres.

    Returns:
        ``(near, far, crosses)``: [N] float64 entry and exit parameters (meaningless where not
        ``crosses``) and [N] bool, True where the line meets the sphere with exit > MIN_T.
    """
    a = np.einsum("ij,ij->i", d, d)
    b = d @ o
    c = o @ o - radius * radius
    disc = b * b - a * c
    root = np.sqrt(np.maximum(disc, 0.0))
    near, far = (-b - root) / a, (-b + root) / a
    return near, far, (disc >= 0.0) & (far > MIN_T)


def cast_sphere(o: np.ndarray, d: np.ndarray, radius: float) -> Hits:
    """Rays against a sphere of ``radius`` centred at the origin of its frame.

    Args:
        o: [3] float64 ray origin in the sphere frame, metres.
        d: [N, 3] float64 ray directions in the sphere frame.
        radius: metres.

    Returns:
        Hits in the sphere frame (index 0 where hit), the first crossing with t > MIN_T.
    """
    near, far, crosses = sphere_roots(o, d, radius)
    rows = np.nonzero(crosses)[0]
    t = np.where(near[rows] > MIN_T, near[rows], far[rows])
    points = o + t[:, None] * d[rows]
    return Hits.scattered(len(d), rows, t, points, points / radius, d[rows])


def cast_box(o: np.ndarray, d: np.ndarray, half: np.ndarray) -> Hits:
    """Rays against a box ``|x| <= half`` in its own frame (slab method).

    Only rays that cross the box's bounding sphere are tested against the slabs.

    Args:
        o: [3] float64 ray origin in the box frame, outside the box, metres.
        d: [N, 3] float64 ray directions in the box frame.
        half: [3] float64 half extents, metres.

    Returns:
        Hits in the box frame (index 0 where hit), the entry point with t > MIN_T.
    """
    candidates = np.nonzero(sphere_roots(o, d, float(np.linalg.norm(half)))[2])[0]
    dc = safe_directions(d[candidates])
    t_lo, t_hi = (-half - o) / dc, (half - o) / dc
    t_in_axis = np.minimum(t_lo, t_hi)
    t_near = t_in_axis.max(axis=1)
    t_far = np.maximum(t_lo, t_hi).min(axis=1)
    hit = (t_near <= t_far) & (t_near > MIN_T)
    rows = candidates[hit]
    t = t_near[hit]
    axis = np.argmax(t_in_axis[hit], axis=1)
    sign = -np.sign(dc[hit, axis])
    points = o + t[:, None] * d[rows]
    points[np.arange(len(rows)), axis] = sign * half[axis]
    normals = np.zeros((len(rows), 3))
    normals[np.arange(len(rows)), axis] = sign
    return Hits.scattered(len(d), rows, t, points, normals, d[rows])


def cast_primitive(origin: np.ndarray, d: np.ndarray, primitive: Primitive) -> Hits:
    """Rays against one primitive, hits in its object frame.

    Args:
        origin: [3] float64 world ray origin, metres.
        d: [N, 3] float64 world ray directions.
        primitive: the shape and its pose.

    Returns:
        Hits in the object frame (index 0 where hit).
    """
    R, t = primitive.T_wo[:3, :3], primitive.T_wo[:3, 3]
    o_local = R.T @ (origin - t)
    d_local = d @ R  # rows are R^T d
    if primitive.shape == "sphere":
        return cast_sphere(o_local, d_local, primitive.size[0])
    if primitive.shape == "box":
        return cast_box(o_local, d_local, np.asarray(primitive.size, np.float64))
    raise ValueError(f"unknown primitive shape {primitive.shape!r}")


def cast_primitives(origin: np.ndarray, d: np.ndarray, primitives: list[Primitive]) -> Hits:
    """Nearest hit among primitives; index = position in ``primitives``, points in its frame.

    Args:
        origin: [3] float64 world ray origin, metres.
        d: [N, 3] float64 world ray directions.
        primitives: the shapes at this instant.
    """
    hits = Hits.empty(len(d))
    for i, primitive in enumerate(primitives):
        hits.take(cast_primitive(origin, d, primitive), offset=i)
    return hits


def world_rays(T_wc: np.ndarray, directions_c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World origin [3] and directions [N, 3] float64 of camera rays ``directions_c`` [N, 3]
    for the camera-to-world pose ``T_wc`` [4, 4]."""
    return T_wc[:3, 3].copy(), directions_c @ T_wc[:3, :3].T


def pixel_footprint(hits: Hits, directions_c: np.ndarray, focal: float) -> np.ndarray:
    """Approximate width of one pixel on the hit surface.

    Args:
        hits: nearest hits of the rays.
        directions_c: [N, 3] float64 camera ray directions (z = 1).
        focal: focal length in pixels.

    Returns:
        [N] float64 metres: ray length / focal, stretched by 1 / cos(incidence) (capped at 20x).
    """
    length = np.where(np.isfinite(hits.depth), hits.depth, 0.0) * np.linalg.norm(directions_c, axis=1)
    return length / (focal * np.maximum(hits.cos_incidence, 0.05))
