"""Connected-component labelling of a binary image by parallel union-find with atomic hooking.

Optionally two neighbouring foreground pixels are connected only where a depth image is
continuous between them (relative step at most ``max_step``), which splits touching objects at
depth edges: the mask refiner grows prompts into objects this way. Optionally, too, they are
connected only where they lie on one smooth surface: their normals within an angle and each point
near the other's tangent plane (``plane_continuous``), which splits an object from the floor it
stands on or the wall it leans on, where depth alone runs on.

Every foreground pixel ``p`` (linear index ``y W + x``) holds a parent index with
``parent[p] <= p``; following parents ends at a root. One pass joins every adjacent pair of
foreground pixels: a thread finds the roots of the pair and hooks the larger under the smaller
with an atomic min. The min returns the larger root's old parent; when that is not the root
itself, another thread hooked it first, and the thread retries from there (a lock-free union,
after Playne and Hawick, 2018). Parents only decrease, so every union ends, and when the pass
is over each component is one tree whose root is its first pixel in raster order. A second pass
points every pixel straight at its root. Both passes are single launches: the labelling never
waits on the host. Background pixels hold -1.
"""

import warp as wp


@wp.func
def find_root(parent: wp.array(dtype=wp.int32), p: wp.int32) -> wp.int32:
    """Follow parents from ``p`` to a pixel that is its own parent."""
    r = p
    while parent[r] != r:
        r = parent[r]
    return r


@wp.func
def depth_continuous(depth: wp.array(dtype=wp.float32), max_step: float, p: wp.int32, q: wp.int32) -> bool:
    """Whether the depths of pixels ``p`` and ``q`` differ by at most ``max_step`` times the nearer
    one (always true for ``max_step <= 0``, which switches the test off)."""
    if max_step <= 0.0:
        return True
    a = depth[p]
    b = depth[q]
    return wp.abs(a - b) <= max_step * wp.min(a, b)


@wp.func
def plane_continuous(points: wp.array(dtype=wp.vec3), normals: wp.array(dtype=wp.vec3), min_cos: float,
                     max_offset: float, p: wp.int32, q: wp.int32) -> bool:
    """Whether pixels ``p`` and ``q`` lie on one smooth surface: both have a normal (non-zero), the
    normals' cosine is at least ``min_cos`` and each point lies within ``max_offset`` times its
    depth of the other's tangent plane (always true for ``min_cos < -1``, which switches the test
    off)."""
    if min_cos < -1.0:
        return True
    n_p = normals[p]
    n_q = normals[q]
    if wp.dot(n_p, n_p) == 0.0 or wp.dot(n_q, n_q) == 0.0 or wp.dot(n_p, n_q) < min_cos:
        return False
    gap = points[q] - points[p]
    return (wp.abs(wp.dot(n_p, gap)) <= max_offset * points[q][2]
            and wp.abs(wp.dot(n_q, gap)) <= max_offset * points[p][2])


@wp.struct
class Continuity:
    """When two neighbouring foreground pixels join (``depth_continuous``, ``plane_continuous``)."""

    depth: wp.array(dtype=wp.float32)  # [H W] depth, metres, read only when max_step > 0
    max_step: float  # largest relative depth step; <= 0: no depth test
    points: wp.array(dtype=wp.vec3)  # [H W] camera-frame points, metres, read only when min_cos >= -1
    normals: wp.array(dtype=wp.vec3)  # [H W] unit normals, zero where there is none
    min_cos: float  # smallest cosine between the normals; < -1: no surface test
    max_offset: float  # largest distance to the other's tangent plane, as a share of depth


@wp.func
def union(parent: wp.array(dtype=wp.int32), joins: Continuity, p: wp.int32, q: wp.int32):
    """Join the trees of pixels ``p`` and ``q`` when they are continuous (``joins``): the larger
    root points to the smaller one, retried until no other thread got in between."""
    if not depth_continuous(joins.depth, joins.max_step, p, q):
        return
    if not plane_continuous(joins.points, joins.normals, joins.min_cos, joins.max_offset, p, q):
        return
    a = find_root(parent, p)
    b = find_root(parent, q)
    while a != b:
        hi = wp.max(a, b)
        lo = wp.min(a, b)
        old = wp.atomic_min(parent, hi, lo)
        if old == hi:
            return
        a = find_root(parent, old)
        b = find_root(parent, lo)


@wp.kernel(enable_backward=False)
def init_parents_kernel(
    mask: wp.array2d(dtype=wp.uint8),  # [H, W] 1 = foreground
    parent: wp.array(dtype=wp.int32),  # out [H W] own index on foreground, -1 on background
):
    y, x = wp.tid()
    p = y * mask.shape[1] + x
    if mask[y, x] != wp.uint8(0):
        parent[p] = p
    else:
        parent[p] = -1


@wp.kernel(enable_backward=False)
def union_kernel(
    mask: wp.array2d(dtype=wp.uint8),  # [H, W]
    eight: int,  # 1: 8-connectivity, 0: 4-connectivity
    joins: Continuity,  # which neighbours join
    parent: wp.array(dtype=wp.int32),  # [H W] in/out
):
    """Join each pixel with its neighbours to the left and above (and, with 8-connectivity, the two
    upper diagonals): every adjacent pair is visited once, from its later pixel."""
    y, x = wp.tid()
    w = mask.shape[1]
    if mask[y, x] == wp.uint8(0):
        return
    p = y * w + x
    if x > 0 and mask[y, x - 1] != wp.uint8(0):
        union(parent, joins, p, p - 1)
    if y > 0 and mask[y - 1, x] != wp.uint8(0):
        union(parent, joins, p, p - w)
    if eight != 0 and y > 0:
        if x > 0 and mask[y - 1, x - 1] != wp.uint8(0):
            union(parent, joins, p, p - w - 1)
        if x + 1 < w and mask[y - 1, x + 1] != wp.uint8(0):
            union(parent, joins, p, p - w + 1)


@wp.kernel(enable_backward=False)
def compress_kernel(
    parent: wp.array(dtype=wp.int32),  # [H W] in/out, after the union pass
    is_root: wp.array(dtype=wp.int32),  # out [H W] 1 where a pixel is its component's root
):
    """Point every foreground pixel straight at its root and mark the roots."""
    p = wp.tid()
    is_root[p] = 0
    if parent[p] >= 0:
        r = find_root(parent, p)
        parent[p] = r
        if r == p:
            is_root[p] = 1


@wp.kernel(enable_backward=False)
def label_kernel(
    parent: wp.array(dtype=wp.int32),  # [H W] compressed
    root_rank: wp.array(dtype=wp.int32),  # [H W] exclusive prefix sum of is_root
    labels: wp.array(dtype=wp.int32),  # out [H W] 0 background, 1..K components in order of their first pixel
):
    p = wp.tid()
    r = parent[p]
    labels[p] = wp.where(r < 0, 0, root_rank[r] + 1)


@wp.kernel(enable_backward=False)
def label_and_measure_kernel(
    parent: wp.array(dtype=wp.int32),  # [H W] compressed
    root_rank: wp.array(dtype=wp.int32),  # [H W] exclusive prefix sum of is_root
    width: int,
    labels: wp.array(dtype=wp.int32),  # out [H W] 0 background, 1..K components in order of their first pixel
    area: wp.array(dtype=wp.int32),  # [K] zeroed before; pixels per component
    sum_xy: wp.array2d(dtype=wp.float64),  # [K, 2] zeroed before; sums of pixel x and y
    box: wp.array2d(dtype=wp.int32),  # [K, 4] (x_min, y_min, x_max, y_max), set to (W, H, -1, -1) before
):
    p = wp.tid()
    r = parent[p]
    if r < 0:
        labels[p] = 0
        return
    k = root_rank[r]
    labels[p] = k + 1
    x = p % width
    y = p // width
    wp.atomic_add(area, k, 1)
    wp.atomic_add(sum_xy, k, 0, wp.float64(x))
    wp.atomic_add(sum_xy, k, 1, wp.float64(y))
    wp.atomic_min(box, k, 0, x)
    wp.atomic_min(box, k, 1, y)
    wp.atomic_max(box, k, 2, x)
    wp.atomic_max(box, k, 3, y)
