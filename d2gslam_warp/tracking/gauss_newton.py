"""Coarse-to-fine Gauss-Newton alignment of an RGB-D frame to a reference image.

The residuals, Jacobians and the Levenberg-Marquardt step are in ``kernels/odometry.py``. Here
the levels are visited coarsest first, a fixed number of iterations each, every iteration two
kernel launches and one sum over the partial sums, all on the device: nothing is read back until
the alignment is done, so the loop can be captured and replayed as it is.
"""

from dataclasses import dataclass

import torch
from torch import Tensor

from d2gslam_warp.kernels.odometry import normal_equations_kernel, pose_step_kernel
from d2gslam_warp.tracking.pyramid import Moving, Reference, Surface
from d2gslam_warp.warp_interop import launch, pinhole_camera

PIXELS_PER_CHUNK = 64
"""Pixels summed by one thread of the normal-equation kernel (at most ``MAX_CHUNKS`` threads)."""
MAX_CHUNKS = 4096


@dataclass(frozen=True)
class Noise:
    """How the residuals are weighted.

    Attributes:
        sigma_color: photometric noise, intensity units ([0, 1]); the Huber threshold.
        sigma_depth: point-to-plane noise, metres; the Huber threshold.
        max_depth_gap: largest depth difference of a geometric pair at the finest level, metres
            (twice that at the next coarser level, and so on).
        damping: smallest Levenberg-Marquardt factor.
        min_pixels: a pose that compares fewer pixels is never taken.
    """

    sigma_color: float
    sigma_depth: float
    max_depth_gap: float
    damping: float
    min_pixels: int


@dataclass
class Alignment:
    """Outcome of one alignment.

    Attributes:
        M: [4, 4] float32 reference camera -> moving camera, the best pose of the finest level.
        pixels: pixels compared at that pose (0: the alignment found none, ``M`` is the start).
        color_error: mean |intensity difference| there.
        depth_error: mean |depth difference| there, metres (pixels without a geometric pair count
            ``max_depth_gap``).
        iterations: iterations over all levels.
    """

    M: Tensor
    pixels: int
    color_error: float
    depth_error: float
    iterations: int


class _Buffers:
    """Device scratch of one alignment (fixed shapes: one set per level size)."""

    def __init__(self, chunks: int, device: torch.device):
        f = dict(dtype=torch.float32, device=device)
        self.hessian_parts = torch.zeros(chunks, 6, 6, **f)
        self.gradient_parts = torch.zeros(chunks, 6, **f)
        self.stats_parts = torch.zeros(chunks, 4, **f)
        self.hessian = torch.zeros(1, 6, 6, **f)
        self.gradient = torch.zeros(1, 6, **f)
        self.stats = torch.zeros(1, 4, **f)


class GaussNewtonAligner:
    """Launches the alignment kernels; ``noise`` weights the residuals (see :class:`Noise`)."""

    def __init__(self, noise: Noise):
        self.noise = noise

    def align(self, reference: list[Reference], moving: list[Moving], surface: list[Surface], B: Tensor,
              M_init: Tensor, iterations: list[int]) -> Alignment:
        """Align ``reference`` to ``moving`` and ``surface`` (levels finest first, the same sizes)
        from ``M_init`` [4, 4] (reference camera -> moving camera); ``B`` [4, 4] takes the moving
        camera to the surface's. ``iterations`` per level, coarsest first (a level the pyramids
        lack is skipped: ``iterations[-len(reference):]`` are used). The one readback is here, after
        :meth:`iterate`."""
        best, best_stats, total = self.iterate(reference, moving, surface, B, M_init, iterations)
        stats = best_stats[0].tolist()
        pixels = int(stats[1])
        if pixels == 0:
            return Alignment(M_init.detach().clone(), 0, float("nan"), float("nan"), total)
        return Alignment(best[0].clone(), pixels, stats[2] / pixels, stats[3] / pixels, total)

    def iterate(self, reference: list[Reference], moving: list[Moving], surface: list[Surface], B: Tensor,
                M_init: Tensor, iterations: list[int]) -> tuple[Tensor, Tensor, int]:
        """The iterations of :meth:`align` (same arguments), on the device with nothing read back:
        the best pose [1, 4, 4] of the finest level, its statistics [1, 4] (``kernels/odometry.py``)
        and the number of iterations."""
        device = M_init.device
        f = dict(dtype=torch.float32, device=device)
        M = M_init.detach().reshape(1, 4, 4).contiguous().clone()
        best = M.clone()
        best_hessian, best_gradient = torch.zeros(1, 6, 6, **f), torch.zeros(1, 6, **f)
        best_stats, damping = torch.zeros(1, 4, **f), torch.zeros(1, **f)
        steps = list(iterations)[-len(reference):]
        B = B.detach().reshape(1, 4, 4).contiguous()
        pairs = list(zip(reversed(reference), reversed(moving), reversed(surface)))[-len(steps):]
        total = 0
        for level, ((ref, image, geometry), n) in enumerate(zip(pairs, steps)):
            gap = self.noise.max_depth_gap * 2.0 ** (len(pairs) - 1 - level)
            best_stats.zero_()
            damping.fill_(self.noise.damping)
            buffers = self._buffers(ref, device)
            for _ in range(n + 1):
                self._evaluate(ref, image, geometry, M, B, buffers, gap)
                launch(pose_step_kernel, 1, device, hessian=buffers.hessian, gradient=buffers.gradient,
                       stats=buffers.stats, min_damping=self.noise.damping, min_pixels=float(self.noise.min_pixels),
                       M=M, best=best, best_hessian=best_hessian, best_gradient=best_gradient,
                       best_stats=best_stats, damping=damping)
            M.copy_(best)
            total += n
        return best, best_stats, total

    def normal_equations(self, reference: Reference, moving: Moving, surface: Surface, M: Tensor,
                         B: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """The summed ``J^T W J`` [6, 6], ``J^T W r`` [6] and statistics [4] (robust cost, pixels,
        sums of the absolute intensity and depth errors; ``kernels/odometry.py``) of one level at
        ``M`` [4, 4] (reference camera -> moving camera), ``B`` [4, 4] taking the moving camera to
        the surface's."""
        buffers = self._buffers(reference, M.device)
        self._evaluate(reference, moving, surface, M.detach().reshape(1, 4, 4).contiguous(),
                       B.detach().reshape(1, 4, 4).contiguous(), buffers, self.noise.max_depth_gap)
        return buffers.hessian[0], buffers.gradient[0], buffers.stats[0]

    def _buffers(self, ref: Reference, device: torch.device) -> _Buffers:
        pixels = ref.depth.shape[0] * ref.depth.shape[1]
        return _Buffers(max(1, min(MAX_CHUNKS, pixels // PIXELS_PER_CHUNK)), device)

    def _evaluate(self, ref: Reference, image: Moving, geometry: Surface, M: Tensor, B: Tensor, buffers: _Buffers,
                  gap: float) -> None:
        """The summed normal equations and statistics at ``M`` [1, 4, 4] into ``buffers``, geometric
        pairs within ``gap`` metres."""
        chunks = buffers.stats_parts.shape[0]
        launch(normal_equations_kernel, chunks, M.device, ref_intensity=ref.intensity, ref_depth=ref.depth,
               intensity=image.intensity, usable=image.usable, points=geometry.points, normals=geometry.normals,
               camera=pinhole_camera(image.intrinsics), M=M, B=B, sigma_c=self.noise.sigma_color,
               sigma_g=self.noise.sigma_depth, max_depth_gap=gap,
               chunks=chunks, hessian=buffers.hessian_parts, gradient=buffers.gradient_parts,
               stats=buffers.stats_parts)
        torch.sum(buffers.hessian_parts, dim=0, keepdim=True, out=buffers.hessian)
        torch.sum(buffers.gradient_parts, dim=0, keepdim=True, out=buffers.gradient)
        torch.sum(buffers.stats_parts, dim=0, keepdim=True, out=buffers.stats)
