"""Nearest neighbours within a radius, on a Warp hash grid.

The points are bucketed into a ``wp.HashGrid`` whose cells are ``radius`` wide. A query visits
the cells that overlap the cube of half-size ``radius`` around it; the grid hashes cells into a
fixed table, so the candidates can include points of far cells that share a bucket. Every
candidate is therefore tested against the true squared distance, and only those at most
``radius`` away are kept, the ``k`` nearest in increasing order of distance (insertion into a
sorted row of length ``k``). Each query is one thread; nothing is differentiable (indices only).
"""

import warp as wp


@wp.func
def insert_nearest(index: wp.array2d(dtype=wp.int32), dist2: wp.array2d(dtype=wp.float32), row: int,
                   count: int, k: int, j: int, d2: float) -> int:
    """Insert candidate ``j`` at squared distance ``d2`` into ``row``'s first ``count`` entries,
    kept sorted by increasing distance and at most ``k`` long; returns the new count."""
    if count == k and d2 >= dist2[row, k - 1]:
        return count
    slot = wp.min(count, k - 1)
    while slot > 0:
        if dist2[row, slot - 1] <= d2:
            break
        index[row, slot] = index[row, slot - 1]
        dist2[row, slot] = dist2[row, slot - 1]
        slot -= 1
    index[row, slot] = j
    dist2[row, slot] = d2
    return wp.min(count + 1, k)


@wp.kernel(enable_backward=False)
def radius_knn_kernel(grid: wp.uint64, points: wp.array(dtype=wp.vec3), queries: wp.array(dtype=wp.vec3),
                      radius: float, k: int, exclude_self: int,
                      index: wp.array2d(dtype=wp.int32), dist2: wp.array2d(dtype=wp.float32),
                      count: wp.array(dtype=wp.int32)):
    """Per query ``i``: the ``k`` nearest points within ``radius`` (indices into ``points``,
    squared distances, and how many were found); unused slots hold -1 and +inf. With
    ``exclude_self`` the queries are the points themselves and point ``i`` is not its own
    neighbour."""
    i = wp.tid()
    q = queries[i]
    r2 = radius * radius
    n = int(0)
    j = int(0)
    candidates = wp.hash_grid_query(grid, q, radius)
    while wp.hash_grid_query_next(candidates, j):
        if exclude_self != 0 and j == i:
            continue
        d = points[j] - q
        d2 = wp.dot(d, d)
        if d2 <= r2:
            n = insert_nearest(index, dist2, i, n, k, j, d2)
    count[i] = n
    for s in range(n, k):
        index[i, s] = -1
        dist2[i, s] = wp.inf
