"""Dense bundle adjustment of keyframe poses (paper Sec. 3.D, third stage), over Warp kernels.

The graph's edges carry per-pixel correspondences (:class:`Correspondences`); ``kernels/dba.py``
gives each pixel's reprojection residual and, from Warp's adjoint of the same kernel, its
Jacobian rows with respect to left perturbations ``T_wc <- exp(xi) T_wc`` of both keyframes, and
reduces them into one 12x12 block per edge. Edges are processed in chunks of at most
``chunk_pixels`` pixels, so the per-pixel Jacobians of the whole graph are never held at once.
The blocks are summed into the normal equations of all poses (float64) and a
Levenberg-Marquardt step is solved by Cholesky with the fixed keyframes' twists removed.
"""

import math
from dataclasses import dataclass

import torch
from torch import Tensor

import d2gslam_warp.kernels.dba as kernels
from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.geometry.se3 import se3_exp, se3_inverse
from d2gslam_warp.warp_interop import launch, launch_adjoint, pinhole_camera

TRIU_ROWS, TRIU_COLS = torch.triu_indices(kernels.BLOCK, kernels.BLOCK)
"""Row and column of each stored entry of an edge's upper triangle (the kernel's order)."""


@dataclass
class Correspondences:
    """Pixels of the graph's edges, grouped by edge (edge ``e`` owns ``offsets[e]:offsets[e + 1]``).

    Attributes:
        src, dst: [E] int64 node (keyframe) index of each edge's source ``i`` and target ``j``.
        offsets: [E + 1] int32 start of each edge's pixels; ``offsets[-1] == P``.
        pixels: [P, 2] float32 source pixel (u, v) in keyframe ``i``, pixels.
        depth: [P] float32 its depth in keyframe ``i``, metres (> 0).
        target: [P, 2] float32 its correspondence in keyframe ``j``, pixels.
        confidence: [P] float32 weight (0: ignore, e.g. a moving pixel or a failed flow check).
    """

    src: Tensor
    dst: Tensor
    offsets: Tensor
    pixels: Tensor
    depth: Tensor
    target: Tensor
    confidence: Tensor

    @property
    def edges(self) -> int:
        return int(self.src.shape[0])

    def edge_of_pixel(self) -> Tensor:
        """[P] int32 edge index of every pixel."""
        counts = (self.offsets[1:] - self.offsets[:-1]).long()
        return torch.repeat_interleave(torch.arange(self.edges, device=counts.device), counts).int()


@dataclass
class PixelJacobians:
    """Residuals and Jacobian rows of a run of pixels (one chunk of edges).

    Attributes:
        residual: [P, 2] float32 ``p~ - projection``, pixels (zero where invalid).
        valid: [P] int32 1 where the point lies in front of the target camera.
        u_src, u_dst, v_src, v_dst: [P, 6] float32 d r_u / d xi_i, d r_u / d xi_j, d r_v / d xi_i,
            d r_v / d xi_j, twists (rho, phi).
    """

    residual: Tensor
    valid: Tensor
    u_src: Tensor
    u_dst: Tensor
    v_src: Tensor
    v_dst: Tensor


@dataclass
class NormalEquations:
    """Gauss-Newton system of all poses: ``H dx = -g`` minimises ``cost`` to second order.

    Attributes:
        H: [6N, 6N] float64 ``J^T W J``.
        g: [6N] float64 ``J^T W r``.
        cost: ``sum conf c^2 log(1 + |r|^2 / c^2)``, the Cauchy cost, pixels^2 (a pixel behind the
            target camera counts as ``|r| = kernels.LOST_RESIDUAL * c``).
        pixels: pixels with a nonzero weight.
    """

    H: Tensor
    g: Tensor
    cost: float
    pixels: int


def pixel_jacobians(T_wc: Tensor, corr: Correspondences, intr: Intrinsics, first: int, last: int) -> PixelJacobians:
    """Residuals and Jacobians of the pixels of edges ``first .. last - 1``.

    Args:
        T_wc: [N, 4, 4] float32 camera-to-world pose of every node.
        corr: the graph's correspondences.
        intr: intrinsics of the correspondences' pixel grid.
    """
    lo, hi = int(corr.offsets[first]), int(corr.offsets[last])
    n = hi - lo
    dev = T_wc.device
    edge = (corr.edge_of_pixel()[lo:hi] - first).int().contiguous()
    T_src = T_wc[corr.src[first:last]].float().contiguous()
    T_dst = se3_inverse(T_wc[corr.dst[first:last]].float()).contiguous()
    zeros = torch.zeros(n, 6, device=dev)
    args = {"pixels": corr.pixels[lo:hi].contiguous(), "depth": corr.depth[lo:hi].contiguous(),
            "target": corr.target[lo:hi].contiguous(), "edge": edge, "T_wc_src": T_src, "T_cw_dst": T_dst,
            "camera": pinhole_camera(intr), "xi_src": zeros, "xi_dst": zeros,
            "residual": torch.zeros(n, 2, device=dev), "valid": torch.zeros(n, dtype=torch.int32, device=dev)}
    launch(kernels.residual_kernel, n, dev, **args)
    rows = []
    for component in range(2):
        seed = torch.zeros(n, 2, device=dev)
        seed[:, component] = 1.0
        d_src, d_dst = torch.zeros(n, 6, device=dev), torch.zeros(n, 6, device=dev)
        launch_adjoint(kernels.residual_kernel, n, dev, args, {"residual": seed, "xi_src": d_src, "xi_dst": d_dst})
        rows += [d_src, d_dst]
    return PixelJacobians(args["residual"], args["valid"], *rows)


def edge_blocks(jac: PixelJacobians, confidence: Tensor, offsets: Tensor, scale: float) -> Tensor:
    """[E, ENTRIES] float64 per-edge upper triangle of ``J^T W J``, ``J^T W r`` and cost.

    Args:
        confidence: [P] float32 pixel weights of the chunk.
        offsets: [E + 1] int32 pixel offsets within the chunk.
    """
    e = offsets.shape[0] - 1
    out = torch.zeros(e, kernels.ENTRIES, dtype=torch.float64, device=confidence.device)
    launch(kernels.normal_equations_kernel, (e, kernels.ENTRIES), confidence.device, residual=jac.residual,
           valid=jac.valid, confidence=confidence.contiguous(), jac_u_src=jac.u_src, jac_u_dst=jac.u_dst,
           jac_v_src=jac.v_src, jac_v_dst=jac.v_dst, offsets=offsets.int().contiguous(), scale=float(scale), out=out)
    return out


def chunks(offsets: Tensor, chunk_pixels: int) -> list[tuple[int, int]]:
    """Consecutive edge ranges ``(first, last)`` of at most ``chunk_pixels`` pixels each (an edge
    larger than that is a chunk of its own)."""
    bounds = offsets.tolist()
    out, first = [], 0
    for last in range(1, len(bounds)):
        if bounds[last] - bounds[first] > chunk_pixels and last - 1 > first:
            out.append((first, last - 1))
            first = last - 1
    if len(bounds) > 1:
        out.append((first, len(bounds) - 1))
    return out


def add_blocks(H: Tensor, rows: Tensor, cols: Tensor, blocks: Tensor) -> None:
    """``H[rows[k], :, cols[k], :] += blocks[k]`` for every k (repeated indices accumulate)."""
    n = H.shape[0]
    flat = H.view(n * 6, n * 6)
    r = (rows[:, None, None] * 6 + torch.arange(6, device=H.device)[None, :, None]).expand(-1, 6, 6)
    c = (cols[:, None, None] * 6 + torch.arange(6, device=H.device)[None, None, :]).expand(-1, 6, 6)
    flat.index_put_((r.reshape(-1), c.reshape(-1)), blocks.reshape(-1), accumulate=True)


def normal_equations(T_wc: Tensor, corr: Correspondences, intr: Intrinsics, scale: float,
                     chunk_pixels: int = 1 << 18) -> NormalEquations:
    """The Gauss-Newton system of every pose at ``T_wc`` [N, 4, 4] (camera-to-world)."""
    n = T_wc.shape[0]
    H = torch.zeros(n, 6, n, 6, dtype=torch.float64, device=T_wc.device)
    g = torch.zeros(n, 6, dtype=torch.float64, device=T_wc.device)
    cost, pixels = 0.0, 0
    for first, last in chunks(corr.offsets, chunk_pixels):
        lo, hi = int(corr.offsets[first]), int(corr.offsets[last])
        jac = pixel_jacobians(T_wc, corr, intr, first, last)
        conf = corr.confidence[lo:hi]
        blocks = edge_blocks(jac, conf, corr.offsets[first:last + 1] - lo, scale)
        pixels += int(((jac.valid > 0) & (conf > 0)).sum())
        tri = torch.zeros(blocks.shape[0], kernels.BLOCK, kernels.BLOCK, dtype=torch.float64, device=T_wc.device)
        tri[:, TRIU_ROWS, TRIU_COLS] = blocks[:, :kernels.HESSIAN_ENTRIES]
        full = tri + tri.transpose(1, 2) - torch.diag_embed(torch.diagonal(tri, dim1=1, dim2=2))
        nodes = torch.stack([corr.src[first:last], corr.dst[first:last]], dim=1)
        for a in range(2):
            g.index_add_(0, nodes[:, a], blocks[:, kernels.HESSIAN_ENTRIES + 6 * a:kernels.HESSIAN_ENTRIES + 6 * a + 6])
            for b in range(2):
                add_blocks(H, nodes[:, a], nodes[:, b], full[:, 6 * a:6 * a + 6, 6 * b:6 * b + 6])
        cost += float(blocks[:, -1].sum())
    return NormalEquations(H.reshape(6 * n, 6 * n), g.reshape(6 * n), cost, pixels)


@dataclass
class SolveReport:
    """What :func:`bundle_adjust` did.

    Attributes:
        iterations: Levenberg-Marquardt iterations run.
        accepted: steps that lowered the cost.
        initial_cost, final_cost: the robust cost (:class:`NormalEquations`) before and after.
        pixels: weighted pixels at the final poses.
    """

    iterations: int
    accepted: int
    initial_cost: float
    final_cost: float
    pixels: int


def damped_step(eq: NormalEquations, free: Tensor, damping: float) -> Tensor:
    """[N, 6] float64 twist of every node from ``(H + damping diag(H)) dx = -g`` over the ``free``
    [N] bool nodes (the others get zero)."""
    n = free.shape[0]
    idx = (torch.nonzero(free).flatten()[:, None] * 6 + torch.arange(6, device=free.device)).flatten()
    H = eq.H[idx][:, idx]
    diag = torch.diagonal(H)
    A = H + torch.diag(damping * diag + 1e-9 * (diag.max() if diag.numel() else 1.0))
    step = torch.zeros(n * 6, dtype=torch.float64, device=eq.H.device)
    L, info = torch.linalg.cholesky_ex(A)
    if int(info) == 0:
        step[idx] = torch.cholesky_solve(-eq.g[idx, None], L).flatten()
    return step.reshape(n, 6)


def apply_step(T_wc: Tensor, step: Tensor) -> Tensor:
    """[N, 4, 4] ``exp(step_k) T_wc_k`` (left, world frame), in ``T_wc``'s dtype."""
    return (se3_exp(step) @ T_wc.double()).to(T_wc.dtype)


def bundle_adjust(T_wc: Tensor, fixed: Tensor, corr: Correspondences, intr: Intrinsics, iterations: int,
                  scale: float, damping: float = 1e-4, chunk_pixels: int = 1 << 18) -> tuple[Tensor, SolveReport]:
    """Levenberg-Marquardt on the keyframe poses.

    Args:
        T_wc: [N, 4, 4] float32 camera-to-world pose of every node (the initial guess).
        fixed: [N] bool nodes held in place (at least one, e.g. the first keyframe).
        corr: the edges' correspondences.
        intr: intrinsics of their pixel grid.
        iterations: most Gauss-Newton systems built.
        scale: Cauchy scale of the residual norm, pixels (``kernels/dba.py``).
        damping: initial Levenberg-Marquardt factor on diag(H); x10 after a rejected step, /10 after an
            accepted one.

    Returns:
        The refined poses [N, 4, 4] (fixed ones unchanged) and a :class:`SolveReport`.
    """
    free = ~fixed
    eq = normal_equations(T_wc, corr, intr, scale, chunk_pixels)
    initial, accepted, done = eq.cost, 0, 0
    for done in range(1, iterations + 1):
        if not bool(free.any()) or eq.pixels == 0:
            done -= 1
            break
        candidate = apply_step(T_wc, damped_step(eq, free, damping))
        trial = normal_equations(candidate, corr, intr, scale, chunk_pixels)
        if trial.cost < eq.cost and math.isfinite(trial.cost):
            T_wc, eq, accepted, damping = candidate, trial, accepted + 1, damping / 10.0
        else:
            damping *= 10.0
    return T_wc, SolveReport(done, accepted, initial, eq.cost, eq.pixels)
