"""Connected components of a binary image, with per-component area, centroid and bounding box.

The labelling runs in Warp (``d2gslam_warp.kernels.ccl``) on the tensor's device, CPU or CUDA;
labels and statistics come back as torch tensors on that device.
"""

from dataclasses import dataclass

import torch
import warp as wp
from torch import Tensor

from d2gslam_warp.kernels import ccl
from d2gslam_warp.warp_interop import array, launch


@dataclass
class Components:
    """The components of one binary image of size H x W.

    Attributes:
        labels: [H, W] int32, 0 on the background, 1..K on the components, numbered in raster
            order of each component's first pixel.
        area: [K] int32 pixels per component (component k has label k + 1).
        centroid: [K, 2] float64 mean pixel (x, y), pixel centres at integers (None unless measured).
        box: [K, 4] int32 inclusive bounding box (x_min, y_min, x_max, y_max) (None unless measured).
    """

    labels: Tensor
    area: Tensor
    centroid: Tensor | None
    box: Tensor | None

    @property
    def count(self) -> int:
        """Number of components K."""
        return int(self.area.shape[0])


@dataclass
class Surfaces:
    """The smooth-surface test of ``connected_components``: neighbours join only where their
    normals are within an angle and each point is near the other's tangent plane.

    Attributes:
        points: [H, W, 3] float32 camera-frame points, metres.
        normals: [H, W, 3] float32 unit normals, zero where a pixel has none (it joins nothing).
        min_cos: smallest cosine between neighbouring normals.
        max_offset: largest distance of a point from its neighbour's tangent plane, as a share of
            its depth.
    """

    points: Tensor
    normals: Tensor
    min_cos: float
    max_offset: float


def continuity(shape: tuple[int, int], device: torch.device, depth: Tensor | None, max_depth_step: float,
               surfaces: Surfaces | None) -> tuple[ccl.Continuity, list[Tensor]]:
    """The kernel's join test, and the tensors its arrays view (to be kept alive over the launch)."""
    joins = ccl.Continuity()
    none = torch.zeros((1, 3), dtype=torch.float32, device=device)
    depth_flat = torch.zeros(1, dtype=torch.float32, device=device) if depth is None else depth.contiguous().reshape(-1)
    points = none if surfaces is None else surfaces.points.contiguous().reshape(-1, 3)
    normals = none if surfaces is None else surfaces.normals.contiguous().reshape(-1, 3)
    joins.depth = array(depth_flat)
    joins.max_step = 0.0 if depth is None else float(max_depth_step)
    joins.points = array(points, dtype=wp.vec3)
    joins.normals = array(normals, dtype=wp.vec3)
    joins.min_cos = -2.0 if surfaces is None else float(surfaces.min_cos)
    joins.max_offset = 0.0 if surfaces is None else float(surfaces.max_offset)
    return joins, [depth_flat, points, normals]


def check_mask(mask: Tensor, connectivity: int) -> None:
    if mask.dim() != 2 or mask.dtype not in (torch.bool, torch.uint8):
        raise ValueError(f"mask: expected a [H, W] bool or uint8 tensor, got {tuple(mask.shape)} {mask.dtype}")
    if connectivity not in (4, 8):
        raise ValueError(f"connectivity: must be 4 or 8, got {connectivity}")


def connected_components(mask: Tensor, connectivity: int = 8, depth: Tensor | None = None,
                         max_depth_step: float = 0.0, measure: bool = True,
                         surfaces: Surfaces | None = None) -> Components:
    """Label the connected foreground regions of ``mask``.

    Args:
        mask: [H, W] bool (or uint8, nonzero = foreground) on any device.
        connectivity: 4 (edge neighbours) or 8 (edge and corner neighbours).
        depth: optional [H, W] float32 depth, metres, on the mask's device; with it, neighbours
            are connected only where their depths differ by at most ``max_depth_step`` times the
            nearer one.
        max_depth_step: relative depth step, used with ``depth`` (> 0).
        measure: also compute centroids and boxes. Without them the labelling skips the
            per-pixel atomics on each component's sums, which serialise on a large component
            (a whole-image depth segment) on the GPU; the areas come from a histogram of labels.
        surfaces: optional smooth-surface test (``Surfaces``), on top of the depth test.
    """
    check_mask(mask, connectivity)
    if depth is not None and (depth.shape != mask.shape or depth.dtype != torch.float32 or not max_depth_step > 0):
        raise ValueError(f"depth: expected [H, W] float32 like the mask with max_depth_step > 0, got "
                         f"{tuple(depth.shape)} {depth.dtype} and {max_depth_step}")
    device = mask.device
    m = (mask != 0).to(torch.uint8).contiguous()
    height, width = m.shape
    n = height * width
    i32 = dict(dtype=torch.int32, device=device)
    parent = torch.empty(n, **i32)
    is_root = torch.empty(n, **i32)
    labels = torch.empty(n, **i32)
    if surfaces is not None and (surfaces.points.shape != (height, width, 3) or surfaces.normals.shape !=
                                 (height, width, 3)):
        raise ValueError(f"surfaces: expected [H, W, 3] points and normals like the mask, got "
                         f"{tuple(surfaces.points.shape)} and {tuple(surfaces.normals.shape)}")
    joins, _views = continuity((height, width), device, depth, max_depth_step, surfaces)
    launch(ccl.init_parents_kernel, (height, width), device, mask=m, parent=parent)
    launch(ccl.union_kernel, (height, width), device, mask=m, eight=int(connectivity == 8), joins=joins,
           parent=parent)
    launch(ccl.compress_kernel, n, device, parent=parent, is_root=is_root)
    roots_upto = torch.cumsum(is_root, 0, dtype=torch.int32)
    rank = (roots_upto - is_root).contiguous()
    count = int(roots_upto[-1]) if n > 0 else 0
    if not measure:
        launch(ccl.label_kernel, n, device, parent=parent, root_rank=rank, labels=labels)
        area = torch.bincount(labels, minlength=count + 1)[1:].to(torch.int32)
        return Components(labels.reshape(height, width), area, None, None)
    area = torch.zeros(count, **i32)
    sum_xy = torch.zeros((count, 2), dtype=torch.float64, device=device)
    box = torch.empty((count, 4), **i32)
    box[:, 0], box[:, 1], box[:, 2:] = width, height, -1
    launch(ccl.label_and_measure_kernel, n, device, parent=parent, root_rank=rank, width=width, labels=labels,
           area=area, sum_xy=sum_xy, box=box)
    centroid = sum_xy / area[:, None].to(torch.float64)
    return Components(labels.reshape(height, width), area, centroid, box)


def label_counts(components: Components, where: Tensor) -> Tensor:
    """[K + 1] int64: each label's pixels (0 included) where ``where`` [H, W] bool is true. One
    weighted pass over every pixel: boolean indexing first would read its count back from the
    device."""
    labels = components.labels.reshape(-1).long()
    weights = where.reshape(-1).to(torch.float64)
    return torch.bincount(labels, weights=weights, minlength=components.count + 1).long()


def covered_components(components: Components, region: Tensor, min_share: float) -> Tensor:
    """[K + 1] bool: label 1..K has at least ``min_share`` of its pixels in ``region`` [H, W] bool;
    label 0 False."""
    hits = label_counts(components, region).double()
    area = torch.cat([hits.new_ones(1), components.area.double().clamp(min=1)])
    covered = hits / area >= min_share
    covered[0] = False
    return covered
