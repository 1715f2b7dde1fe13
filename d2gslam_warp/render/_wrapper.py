"""Private torch.autograd.Functions over the Warp raster kernels (inputs already validated).

Three differentiable stages: static Gaussian activation, 4D slicing, and rasterisation (projection,
binning, compositing). Per-Gaussian backward passes replay Warp's generated adjoint kernels; the
compositing backward is the hand-written kernel in ``kernels/raster/composite.py``.
"""

import torch
import warp as wp

from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.kernels.camera import PinholeCamera
from d2gslam_warp.kernels.raster import binning, composite, gaussians, project
from d2gslam_warp.kernels.raster.constants import TILE_SIZE
from d2gslam_warp.kernels.raster.tiles import TileGrid
from d2gslam_warp.render.pairs import PairBuffer
from d2gslam_warp.warp_interop import array, launch, launch_adjoint, pinhole_camera, torch_stream


def tile_grid(intrinsics: Intrinsics) -> TileGrid:
    """The tiles of ``TILE_SIZE`` pixels that cover the image of ``intrinsics``."""
    grid = TileGrid()
    grid.width = int(intrinsics.width)
    grid.height = int(intrinsics.height)
    grid.tile_size = TILE_SIZE
    grid.tiles_x = (grid.width + TILE_SIZE - 1) // TILE_SIZE
    grid.tiles_y = (grid.height + TILE_SIZE - 1) // TILE_SIZE
    return grid


class StaticActivation(torch.autograd.Function):
    """(log_scales [N,3], quats [N,4], opacity_logits [N]) -> (covs [N,3,3], opacities [N])."""

    @staticmethod
    def forward(ctx, log_scales, quats, opacity_logits):
        n = log_scales.shape[0]
        covs = log_scales.new_empty((n, 3, 3))
        opacities = log_scales.new_empty((n,))
        ctx.save_for_backward(log_scales, quats, opacity_logits)
        if n:
            launch(gaussians.static_gaussians_kernel, n, log_scales.device, log_scales=log_scales, quats=quats,
                   opacity_logits=opacity_logits, covs=covs, opacities=opacities)
        return covs, opacities

    @staticmethod
    def backward(ctx, grad_covs, grad_opacities):
        log_scales, quats, opacity_logits = ctx.saved_tensors
        inputs = {"log_scales": log_scales, "quats": quats, "opacity_logits": opacity_logits}
        grads = {name: torch.zeros_like(t) for name, t in inputs.items()}
        if log_scales.shape[0]:
            launch_adjoint(gaussians.static_gaussians_kernel, log_scales.shape[0], log_scales.device, inputs,
                           {**grads, "covs": grad_covs.contiguous(), "opacities": grad_opacities.contiguous()})
        return tuple(grads.values())


class DynamicSlice(torch.autograd.Function):
    """4D Gaussians at ``time`` ([1] float32 seconds, not differentiated) -> (means [M,3], covs [M,3,3],
    opacities [M])."""

    @staticmethod
    def forward(ctx, means4, log_scales4, left, right, opacity_logits, time):
        m = means4.shape[0]
        means3 = means4.new_empty((m, 3))
        covs = means4.new_empty((m, 3, 3))
        opacities = means4.new_empty((m,))
        ctx.save_for_backward(means4, log_scales4, left, right, opacity_logits, time)
        if m:
            launch(gaussians.slice_dynamic_kernel, m, means4.device,
                   **DynamicSlice._inputs(means4, log_scales4, left, right, opacity_logits, time),
                   means3=means3, covs=covs, opacities=opacities)
        return means3, covs, opacities

    @staticmethod
    def _inputs(means4, log_scales4, left, right, opacity_logits, time) -> dict:
        return {"means4": means4, "log_scales4": log_scales4, "rotors_left": left, "rotors_right": right,
                "opacity_logits": opacity_logits, "time": time}

    @staticmethod
    def backward(ctx, grad_means3, grad_covs, grad_opacities):
        saved = ctx.saved_tensors
        inputs = DynamicSlice._inputs(*saved)
        grads = {name: torch.zeros_like(t) for name, t in inputs.items() if name != "time"}
        if saved[0].shape[0]:
            launch_adjoint(gaussians.slice_dynamic_kernel, saved[0].shape[0], saved[0].device, inputs,
                           {**grads, "means3": grad_means3.contiguous(), "covs": grad_covs.contiguous(),
                            "opacities": grad_opacities.contiguous()})
        return (*grads.values(), None)


def project_inputs(means, covs, T_cw, camera: PinholeCamera) -> dict:
    """Inputs of ``project_kernel``; the pose is broadcast to every Gaussian (stride 0)."""
    return {"means": means, "covs": covs, "T_cw": T_cw.expand(len(means), 4, 4), "camera": camera}


def composite_inputs(ranges, sorted_ids, means2d, conics, opacities, colors, depths, background,
                     grid: TileGrid) -> dict:
    """Inputs both compositing kernels read; ``background`` [3] as the [1, 3] array they take (no host
    round trip)."""
    return {"ranges": ranges, "sorted_ids": sorted_ids, "means2d": means2d, "conics": conics,
            "opacities": opacities, "colors": colors, "depths": depths, "background": background.reshape(1, 3),
            "grid": grid}


class Rasterize(torch.autograd.Function):
    """(means [K,3], covs [K,3,3], opacities [K], colors [K,3], T_cw [4,4], background [3], intrinsics,
    pairs) -> (color [H,W,3], depth [H,W], alpha [H,W], fits [] bool: every pair fitted ``pairs``)."""

    @staticmethod
    def forward(ctx, means, covs, opacities, colors, T_cw, background, intrinsics: Intrinsics,
                pairs: PairBuffer | None):
        camera, grid = pinhole_camera(intrinsics), tile_grid(intrinsics)
        dev = means.device
        k = means.shape[0]
        h, w = grid.height, grid.width
        tiles = grid.tiles_x * grid.tiles_y
        f32 = dict(dtype=torch.float32, device=dev)
        i32 = dict(dtype=torch.int32, device=dev)
        means2d = torch.empty((k, 2), **f32)
        conics = torch.empty((k, 3), **f32)
        depths = torch.empty((k,), **f32)
        ranges = torch.zeros((tiles, 2), **i32)
        color = torch.empty((h, w, 3), **f32)
        depth = torch.empty((h, w), **f32)
        alpha = torch.empty((h, w), **f32)
        final_T = torch.empty((h, w), **f32)
        last_index = torch.empty((h, w), **i32)
        if k:
            launch(project.project_kernel, k, dev, **project_inputs(means, covs, T_cw, camera),
                   means2d=means2d, conics=conics, depths=depths)
            sorted_ids, fits = Rasterize._bin(means2d, conics, depths, opacities, ranges, grid, pairs)
        else:
            sorted_ids, fits = torch.zeros((0,), **i32), torch.ones((), dtype=torch.bool, device=dev)
        launch(composite.composite_forward_kernel, tiles * TILE_SIZE * TILE_SIZE, dev,
               **composite_inputs(ranges, sorted_ids, means2d, conics, opacities, colors, depths, background, grid),
               out_color=color.reshape(-1, 3), out_depth=depth.reshape(-1), out_alpha=alpha.reshape(-1),
               final_T=final_T.reshape(-1), last_index=last_index.reshape(-1))
        ctx.camera, ctx.grid = camera, grid
        ctx.save_for_backward(means, covs, opacities, colors, T_cw, background, means2d, conics, depths, ranges,
                              sorted_ids, final_T, last_index)
        ctx.mark_non_differentiable(fits)
        return color, depth, alpha, fits

    @staticmethod
    def _bin(means2d, conics, depths, opacities, ranges, grid: TileGrid,
             pairs: PairBuffer | None) -> tuple[torch.Tensor, torch.Tensor]:
        """Sorted Gaussian indices of every (tile, depth) key that fits, and [] bool whether all
        fitted; fills ``ranges``. Without ``pairs`` (or before its first render) the pair count is
        read back and every pair binned; with it, at most ``pairs.capacity`` (no readback)."""
        dev = means2d.device
        k = means2d.shape[0]
        i32 = dict(dtype=torch.int32, device=dev)
        rects = torch.empty((k, 4), **i32)
        counts = torch.empty((k,), **i32)
        launch(project.footprint_kernel, k, dev, means2d=means2d, conics=conics, depths=depths,
               opacities=opacities, grid=grid, tile_rects=rects, tile_counts=counts)
        offsets = torch.cumsum(counts, 0, dtype=torch.int32) - counts
        total = offsets[-1] + counts[-1]
        tiles = grid.tiles_x * grid.tiles_y
        padded = pairs is not None and pairs.capacity > 0
        if padded:
            capacity, fits = pairs.capacity, pairs.record(total)
        else:
            capacity, fits = int(total), torch.ones((), dtype=torch.bool, device=dev)
            if pairs is not None:
                pairs.sized(capacity)
        if capacity == 0:
            return torch.zeros((0,), **i32), fits
        keys = torch.empty((2 * capacity,), dtype=torch.int64, device=dev)  # the second half is the sort's scratch
        if padded:
            keys[:capacity].fill_(tiles << 32)  # the sentinel, where fewer pairs than capacity are emitted
        values = torch.empty((2 * capacity,), **i32)
        launch(binning.emit_keys_kernel, k, dev, tile_rects=rects, offsets=offsets,
               depth_bits=depths.view(torch.int32), tiles_x=grid.tiles_x, capacity=capacity, keys=keys,
               values=values)
        with torch_stream(dev):
            wp.utils.radix_sort_pairs(array(keys), array(values), capacity, end_bit=32 + tiles.bit_length())
        launch(binning.tile_ranges_kernel, capacity, dev, keys=keys, count=capacity, tiles=tiles, ranges=ranges)
        return values[:capacity], fits

    @staticmethod
    def backward(ctx, grad_color, grad_depth, grad_alpha, _grad_fits):
        (means, covs, opacities, colors, T_cw, background, means2d, conics, depths, ranges, sorted_ids, final_T,
         last_index) = ctx.saved_tensors
        grid = ctx.grid
        dev = means.device
        k = means.shape[0]
        grads = torch.zeros((k, 10), dtype=torch.float32, device=dev)
        grad_means = torch.zeros_like(means)
        grad_covs = torch.zeros_like(covs)
        grad_T_per_gaussian = torch.zeros((k, 4, 4), dtype=torch.float32, device=dev)
        grad_color = grad_color.contiguous()
        if k:
            launch(composite.composite_backward_kernel, grid.tiles_x * grid.tiles_y * TILE_SIZE * TILE_SIZE, dev,
                   **composite_inputs(ranges, sorted_ids, means2d, conics, opacities, colors, depths, background, grid),
                   final_T=final_T.reshape(-1), last_index=last_index.reshape(-1),
                   grad_color=grad_color.reshape(-1, 3), grad_depth=grad_depth.contiguous().reshape(-1),
                   grad_alpha=grad_alpha.contiguous().reshape(-1), grads=grads)
            launch_adjoint(project.project_kernel, k, dev, project_inputs(means, covs, T_cw, ctx.camera),
                           {"means": grad_means, "covs": grad_covs, "T_cw": grad_T_per_gaussian,
                            "means2d": grads[:, 0:2].contiguous(), "conics": grads[:, 2:5].contiguous(),
                            "depths": grads[:, 9].contiguous()})
        grad_T = grad_T_per_gaussian.sum(dim=0)
        grad_opacities = grads[:, 5]
        grad_colors = grads[:, 6:9]
        grad_background = (grad_color * final_T[..., None]).sum(dim=(0, 1))
        return grad_means, grad_covs, grad_opacities, grad_colors, grad_T, grad_background, None, None
