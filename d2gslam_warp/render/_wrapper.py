"""Private torch.autograd.Functions over the Warp raster kernels (inputs already validated).

Three differentiable stages: static Gaussian activation, 4D slicing, and rasterisation (projection,
binning, compositing). Per-Gaussian backward passes replay Warp's generated adjoint kernels; the
compositing backward is the hand-written kernel in ``kernels/raster/composite.py``.
"""

from dataclasses import dataclass

import torch
import warp as wp

from d2gslam_warp.kernels.raster import binning, composite, gaussians, project
from d2gslam_warp.warp_interop import array, torch_stream, view, warp_device

TILE_SIZE = 16


@dataclass(frozen=True)
class RasterSettings:
    """Camera intrinsics and image layout of one rasterisation (plain numbers)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    near: float

    @property
    def tiles_x(self) -> int:
        return (self.width + TILE_SIZE - 1) // TILE_SIZE

    @property
    def tiles_y(self) -> int:
        return (self.height + TILE_SIZE - 1) // TILE_SIZE


class StaticActivation(torch.autograd.Function):
    """(log_scales [N,3], quats [N,4], opacity_logits [N]) -> (covs [N,3,3], opacities [N])."""

    @staticmethod
    def forward(ctx, log_scales, quats, opacity_logits):
        n = log_scales.shape[0]
        covs = log_scales.new_empty((n, 3, 3))
        opacities = log_scales.new_empty((n,))
        ctx.save_for_backward(log_scales, quats, opacity_logits)
        if n:
            with torch_stream(log_scales.device):
                wp.launch(gaussians.static_gaussians_kernel, dim=n, device=warp_device(log_scales),
                          inputs=StaticActivation._inputs(log_scales, quats, opacity_logits),
                          outputs=[view(covs, wp.mat33), view(opacities)])
        return covs, opacities

    @staticmethod
    def _inputs(log_scales, quats, opacity_logits):
        return [view(log_scales, wp.vec3), view(quats, wp.vec4), view(opacity_logits)]

    @staticmethod
    def backward(ctx, grad_covs, grad_opacities):
        log_scales, quats, opacity_logits = ctx.saved_tensors
        grads = [torch.zeros_like(t) for t in (log_scales, quats, opacity_logits)]
        n = log_scales.shape[0]
        if n:
            outs = [torch.empty_like(grad_covs), torch.empty_like(grad_opacities)]
            with torch_stream(log_scales.device):
                wp.launch(gaussians.static_gaussians_kernel, dim=n, device=warp_device(log_scales),
                          inputs=StaticActivation._inputs(log_scales, quats, opacity_logits),
                          outputs=[view(outs[0], wp.mat33), view(outs[1])],
                          adj_inputs=[view(grads[0], wp.vec3), view(grads[1], wp.vec4), view(grads[2])],
                          adj_outputs=[view(grad_covs.contiguous(), wp.mat33), view(grad_opacities.contiguous())],
                          adjoint=True)
        return tuple(grads)


class DynamicSlice(torch.autograd.Function):
    """4D Gaussians at ``time`` -> (means [M,3], covs [M,3,3], opacities [M])."""

    @staticmethod
    def forward(ctx, means4, log_scales4, left, right, opacity_logits, time: float):
        m = means4.shape[0]
        means3 = means4.new_empty((m, 3))
        covs = means4.new_empty((m, 3, 3))
        opacities = means4.new_empty((m,))
        ctx.save_for_backward(means4, log_scales4, left, right, opacity_logits)
        ctx.time = time
        if m:
            with torch_stream(means4.device):
                wp.launch(gaussians.slice_dynamic_kernel, dim=m, device=warp_device(means4),
                          inputs=DynamicSlice._inputs(means4, log_scales4, left, right, opacity_logits, time),
                          outputs=[view(means3, wp.vec3), view(covs, wp.mat33), view(opacities)])
        return means3, covs, opacities

    @staticmethod
    def _inputs(means4, log_scales4, left, right, opacity_logits, time):
        return [view(means4, wp.vec4), view(log_scales4, wp.vec4), view(left, wp.vec4), view(right, wp.vec4),
                view(opacity_logits), float(time)]

    @staticmethod
    def backward(ctx, grad_means3, grad_covs, grad_opacities):
        saved = ctx.saved_tensors
        grads = [torch.zeros_like(t) for t in saved]
        m = saved[0].shape[0]
        if m:
            outs = [torch.empty_like(grad_means3), torch.empty_like(grad_covs), torch.empty_like(grad_opacities)]
            with torch_stream(saved[0].device):
                wp.launch(gaussians.slice_dynamic_kernel, dim=m, device=warp_device(saved[0]),
                          inputs=DynamicSlice._inputs(*saved, ctx.time),
                          outputs=[view(outs[0], wp.vec3), view(outs[1], wp.mat33), view(outs[2])],
                          adj_inputs=[view(grads[0], wp.vec4), view(grads[1], wp.vec4), view(grads[2], wp.vec4),
                                      view(grads[3], wp.vec4), view(grads[4]), 0.0],
                          adj_outputs=[view(grad_means3.contiguous(), wp.vec3),
                                       view(grad_covs.contiguous(), wp.mat33), view(grad_opacities.contiguous())],
                          adjoint=True)
        return (*grads, None)


def project_inputs(means, covs, T_cw, s: RasterSettings) -> list:
    """Inputs of ``project_kernel`` in order; the pose is broadcast to every Gaussian (stride 0)."""
    return [view(means, wp.vec3), view(covs, wp.mat33), view(T_cw.expand(len(means), 4, 4), wp.mat44),
            s.fx, s.fy, s.cx, s.cy, float(s.width), float(s.height), s.near]


def background_view(background: torch.Tensor):
    """[3] background as the [1] vec3 array the compositing kernels read (no host round trip)."""
    return view(background.reshape(1, 3), wp.vec3)


class Rasterize(torch.autograd.Function):
    """(means [K,3], covs [K,3,3], opacities [K], colors [K,3], T_cw [4,4], background [3])
    -> (color [H,W,3], depth [H,W], alpha [H,W])."""

    @staticmethod
    def forward(ctx, means, covs, opacities, colors, T_cw, background, settings: RasterSettings):
        s = settings
        dev = means.device
        wdev = warp_device(means)
        k = means.shape[0]
        h, w = s.height, s.width
        tiles = s.tiles_x * s.tiles_y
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
        sorted_ids = torch.zeros((0,), **i32)
        with torch_stream(dev):
            if k:
                wp.launch(project.project_kernel, dim=k, device=wdev, inputs=project_inputs(means, covs, T_cw, s),
                          outputs=[view(means2d, wp.vec2), view(conics, wp.vec3), view(depths)])
                sorted_ids = Rasterize._bin(means2d, conics, depths, opacities, ranges, s)
            wp.launch(composite.composite_forward_kernel, dim=tiles * TILE_SIZE * TILE_SIZE, device=wdev,
                      inputs=[view(ranges), view(sorted_ids), view(means2d, wp.vec2), view(conics, wp.vec3),
                              view(opacities), view(colors, wp.vec3), view(depths), background_view(background), w, h,
                              TILE_SIZE, s.tiles_x],
                      outputs=[view(color.reshape(-1, 3), wp.vec3), view(depth.reshape(-1)), view(alpha.reshape(-1)),
                               view(final_T.reshape(-1)), view(last_index.reshape(-1))])
        ctx.settings = s
        ctx.save_for_backward(means, covs, opacities, colors, T_cw, background, means2d, conics, depths, ranges,
                              sorted_ids, final_T, last_index)
        return color, depth, alpha

    @staticmethod
    def _bin(means2d, conics, depths, opacities, ranges, s: RasterSettings) -> torch.Tensor:
        """Sorted Gaussian indices of every (tile, depth) key; fills ``ranges``."""
        dev = means2d.device
        wdev = warp_device(means2d)
        k = means2d.shape[0]
        i32 = dict(dtype=torch.int32, device=dev)
        rects = torch.empty((k, 4), **i32)
        counts = torch.empty((k,), **i32)
        wp.launch(project.footprint_kernel, dim=k, device=wdev,
                  inputs=[view(means2d, wp.vec2), view(conics, wp.vec3), view(depths), view(opacities),
                          s.width, s.height, TILE_SIZE],
                  outputs=[view(rects, wp.vec4i), view(counts)])
        offsets = torch.cumsum(counts, 0, dtype=torch.int32) - counts
        total = int(offsets[-1] + counts[-1])
        if total == 0:
            return torch.zeros((0,), **i32)
        keys = torch.empty((2 * total,), dtype=torch.int64, device=dev)
        values = torch.empty((2 * total,), **i32)
        wp.launch(binning.emit_keys_kernel, dim=k, device=wdev,
                  inputs=[view(rects, wp.vec4i), view(offsets), view(depths.view(torch.int32)), s.tiles_x],
                  outputs=[view(keys), view(values)])
        tile_bits = max(1, int(s.tiles_x * s.tiles_y - 1).bit_length())
        wp.utils.radix_sort_pairs(array(keys), array(values), total, end_bit=32 + tile_bits)
        wp.launch(binning.tile_ranges_kernel, dim=total, device=wdev, inputs=[view(keys), total],
                  outputs=[view(ranges)])
        return values[:total]

    @staticmethod
    def backward(ctx, grad_color, grad_depth, grad_alpha):
        (means, covs, opacities, colors, T_cw, background, means2d, conics, depths, ranges, sorted_ids, final_T,
         last_index) = ctx.saved_tensors
        s = ctx.settings
        dev = means.device
        wdev = warp_device(means)
        k = means.shape[0]
        grads = torch.zeros((k, 10), dtype=torch.float32, device=dev)
        grad_means = torch.zeros_like(means)
        grad_covs = torch.zeros_like(covs)
        grad_T_per_gaussian = torch.zeros((k, 4, 4), dtype=torch.float32, device=dev)
        grad_color = grad_color.contiguous()
        with torch_stream(dev):
            if k:
                wp.launch(composite.composite_backward_kernel, dim=s.tiles_x * s.tiles_y * TILE_SIZE * TILE_SIZE,
                          device=wdev,
                          inputs=[view(ranges), view(sorted_ids), view(means2d, wp.vec2), view(conics, wp.vec3),
                                  view(opacities), view(colors, wp.vec3), view(depths), background_view(background),
                                  s.width, s.height, TILE_SIZE, s.tiles_x, view(final_T.reshape(-1)),
                                  view(last_index.reshape(-1)), view(grad_color.reshape(-1, 3), wp.vec3),
                                  view(grad_depth.contiguous().reshape(-1)), view(grad_alpha.contiguous().reshape(-1))],
                          outputs=[view(grads, composite.GradVec)])
                grad_means2d, grad_conics = grads[:, 0:2].contiguous(), grads[:, 2:5].contiguous()
                scratch = [torch.empty_like(means2d), torch.empty_like(conics), torch.empty_like(depths)]
                wp.launch(project.project_kernel, dim=k, device=wdev, inputs=project_inputs(means, covs, T_cw, s),
                          outputs=[view(scratch[0], wp.vec2), view(scratch[1], wp.vec3), view(scratch[2])],
                          adj_inputs=[view(grad_means, wp.vec3), view(grad_covs, wp.mat33),
                                      view(grad_T_per_gaussian, wp.mat44), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                          adj_outputs=[view(grad_means2d, wp.vec2), view(grad_conics, wp.vec3),
                                       view(grads[:, 9].contiguous())],
                          adjoint=True)
        grad_T = grad_T_per_gaussian.sum(dim=0)
        grad_opacities = grads[:, 5]
        grad_colors = grads[:, 6:9]
        grad_background = (grad_color * final_T[..., None]).sum(dim=(0, 1))
        return grad_means, grad_covs, grad_opacities, grad_colors, grad_T, grad_background, None
