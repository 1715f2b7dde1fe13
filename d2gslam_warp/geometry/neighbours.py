"""The k nearest points within a radius (Warp hash grid, ``d2gslam_warp.kernels.knn``), CPU or CUDA.

Used by the map expansion (which static Gaussians lie near a moving object's points) and by the
spatial loss (each dynamic Gaussian's nearest dynamic neighbours).
"""

from dataclasses import dataclass

import torch
import warp as wp
from torch import Tensor

from d2gslam_warp.kernels import knn
from d2gslam_warp.warp_interop import array, launch, torch_stream, warp_device

MAX_K = 32
GRID_DIM = 128


@dataclass
class Neighbours:
    """For Q queries, up to k neighbours each, nearest first.

    Attributes:
        index: [Q, k] int64 indices into the points, -1 in unused slots.
        dist2: [Q, k] float32 squared distances, m^2, +inf in unused slots.
        count: [Q] int64 neighbours found (at most k).
    """

    index: Tensor
    dist2: Tensor
    count: Tensor

    @property
    def found(self) -> Tensor:
        """[Q] bool: the query has at least one neighbour."""
        return self.count > 0


def check_points(name: str, x: Tensor) -> None:
    if x.dim() != 2 or x.shape[1] != 3 or x.dtype != torch.float32:
        raise ValueError(f"{name}: expected a [N, 3] float32 tensor, got {tuple(x.shape)} {x.dtype}")


def radius_neighbours(queries: Tensor, points: Tensor, radius: float, k: int,
                      exclude_self: bool = False) -> Neighbours:
    """The ``k`` nearest ``points`` within ``radius`` of each query (true Euclidean distance).

    Args:
        queries: [Q, 3] float32 positions, metres.
        points: [N, 3] float32 positions, metres, on the queries' device.
        radius: largest distance of a neighbour, metres (> 0).
        k: most neighbours per query, 1 to 32.
        exclude_self: the queries are the points (same tensor); a point is not its own neighbour.
    """
    check_points("queries", queries)
    check_points("points", points)
    if points.device != queries.device:
        raise ValueError(f"points: on {points.device}, queries on {queries.device}")
    if not radius > 0:
        raise ValueError(f"radius: must be > 0, got {radius}")
    if not 1 <= k <= MAX_K:
        raise ValueError(f"k: must be 1 to {MAX_K}, got {k}")
    if exclude_self and queries.shape[0] != points.shape[0]:
        raise ValueError("exclude_self: the queries must be the points themselves")
    device = queries.device
    n_q = queries.shape[0]
    index = torch.full((n_q, k), -1, dtype=torch.int32, device=device)
    dist2 = torch.full((n_q, k), float("inf"), dtype=torch.float32, device=device)
    count = torch.zeros(n_q, dtype=torch.int32, device=device)
    if n_q and points.shape[0]:
        pts = points.contiguous()
        with torch_stream(device):
            wd = warp_device(pts)
            grid = wp.HashGrid(GRID_DIM, GRID_DIM, GRID_DIM, device=wd)
            grid.build(array(pts, wp.vec3), float(radius))
            launch(knn.radius_knn_kernel, n_q, device, grid=grid.id, points=pts, queries=queries.contiguous(),
                   radius=float(radius), k=int(k), exclude_self=int(exclude_self), index=index, dist2=dist2,
                   count=count)
            del grid  # freed in stream order, after the launch that reads it
    return Neighbours(index=index.long(), dist2=dist2, count=count.long())
