"""Connected components of a binary image, with per-component area, centroid and bounding box.

The labelling runs in Warp (``d2gslam_warp.kernels.ccl``) on the tensor's device, CPU or CUDA;
labels and statistics come back as torch tensors on that device.
"""

from dataclasses import dataclass

import torch
from torch import Tensor

from d2gslam_warp.kernels import ccl
from d2gslam_warp.warp_interop import launch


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


def check_mask(mask: Tensor, connectivity: int) -> None:
    if mask.dim() != 2 or mask.dtype not in (torch.bool, torch.uint8):
        raise ValueError(f"mask: expected a [H, W] bool or uint8 tensor, got {tuple(mask.shape)} {mask.dtype}")
    if connectivity not in (4, 8):
        raise ValueError(f"connectivity: must be 4 or 8, got {connectivity}")


def connected_components(mask: Tensor, connectivity: int = 8, depth: Tensor | None = None,
                         max_depth_step: float = 0.0, measure: bool = True) -> Components:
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
    if depth is None:
        depth_flat, step = torch.zeros(1, dtype=torch.float32, device=device), 0.0
    else:
        depth_flat, step = depth.contiguous().reshape(-1), float(max_depth_step)
    launch(ccl.init_parents_kernel, (height, width), device, mask=m, parent=parent)
    launch(ccl.union_kernel, (height, width), device, mask=m, eight=int(connectivity == 8), depth=depth_flat,
           max_step=step, parent=parent)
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
