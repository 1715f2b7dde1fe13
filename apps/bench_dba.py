"""Benchmark of dense bundle adjustment: the time of one Levenberg-Marquardt iteration over a window.

Graph: ``--keyframes`` keyframes (10 by default), each joined both ways to the ``--neighbours``
keyframes after it, every edge carrying one correspondence per ``--stride`` x ``--stride`` block of
a ``--size`` image (1/8 of 640x480 by default: 4,800 per edge), all valid. The correspondences are
exact projections of random depths (1-3 m) through random poses, so the numbers time real kernel
launches on data of the real size, without flow. One iteration is what ``bundle_adjust`` does per
iteration: the normal equations at the trial poses (residual kernel, its two adjoint launches, the
per-edge reduction, the scatter into the pose system) and the damped Cholesky solve. The first
``--warmup`` iterations (kernel loading) are not timed; the device is synchronised around each.

Prints a table (median and mean ms, edges, correspondences) and writes JSON with every timing.

Usage: ``python apps/bench_dba.py --device cuda:0 --out bench_dba.json [--keyframes 10]``
"""

import argparse
import platform
import statistics
import sys
import time

import torch

from d2gslam_warp.cli import parse_size, report
from d2gslam_warp.device import check_device
from d2gslam_warp.errors import InputError
from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.geometry.se3 import se3_exp, se3_inverse
from d2gslam_warp.timing import synchronize
from d2gslam_warp.tracking.dba import Correspondences, damped_step, normal_equations
from d2gslam_warp.tracking.flow import grid


def window_graph(keyframes: int, neighbours: int, intr: Intrinsics, stride: int, device: str,
                 seed: int = 0) -> tuple[torch.Tensor, Correspondences]:
    """Poses [K, 4, 4] near the identity and the exact correspondences of the window's edges."""
    g = torch.Generator().manual_seed(seed)
    T_wc = se3_exp(torch.randn(keyframes, 6, generator=g) * 0.05)
    v, u = grid(intr.height, intr.width, stride)
    pixels = torch.stack([torch.from_numpy(u), torch.from_numpy(v)], dim=1).float()
    edges = [(i, j) for i in range(keyframes) for j in range(i + 1, min(keyframes, i + 1 + neighbours))]
    edges += [(j, i) for i, j in edges]
    parts = {"pixels": [], "depth": [], "target": []}
    for i, j in edges:
        z = 1.0 + 2.0 * torch.rand(len(pixels), generator=g)
        x = torch.stack([(pixels[:, 0] - intr.cx) / intr.fx * z, (pixels[:, 1] - intr.cy) / intr.fy * z, z,
                         torch.ones_like(z)], dim=1)
        xj = x @ (se3_inverse(T_wc[j]) @ T_wc[i]).T
        target = torch.stack([intr.fx * xj[:, 0] / xj[:, 2] + intr.cx, intr.fy * xj[:, 1] / xj[:, 2] + intr.cy], 1)
        parts["pixels"].append(pixels)
        parts["depth"].append(z)
        parts["target"].append(target)
    n = len(pixels)
    corr = Correspondences(
        src=torch.tensor([e[0] for e in edges], device=device), dst=torch.tensor([e[1] for e in edges], device=device),
        offsets=torch.arange(0, n * len(edges) + 1, n, dtype=torch.int32, device=device),
        **{k: torch.cat(v).to(device) for k, v in parts.items()},
        confidence=torch.ones(n * len(edges), device=device))
    return T_wc.to(device), corr


def bench(args: argparse.Namespace) -> dict:
    check_device(args.device, "--device")
    width, height = parse_size(args.size)
    for flag, value, least in (("--keyframes", args.keyframes, 2), ("--neighbours", args.neighbours, 1),
                               ("--stride", args.stride, 1), ("--iterations", args.iterations, 1),
                               ("--warmup", args.warmup, 0)):
        if value < least:
            raise InputError(f"{flag}: must be >= {least}, got {value}")
    intr = Intrinsics(fx=525.0 * width / 640, fy=525.0 * width / 640, cx=(width - 1) / 2, cy=(height - 1) / 2,
                      width=width, height=height)
    T_wc, corr = window_graph(args.keyframes, args.neighbours, intr, args.stride, args.device)
    fixed = torch.zeros(args.keyframes, dtype=torch.bool, device=args.device)
    fixed[0] = True
    times = []
    for it in range(args.warmup + args.iterations):
        synchronize(torch.device(args.device))
        t0 = time.perf_counter()
        eq = normal_equations(T_wc, corr, intr, scale=2.0)
        damped_step(eq, ~fixed, 1e-4)
        synchronize(torch.device(args.device))
        if it >= args.warmup:
            times.append((time.perf_counter() - t0) * 1e3)
    return {"device": args.device, "device_name": torch.cuda.get_device_name(args.device)
            if args.device.startswith("cuda") else platform.processor() or platform.machine(),
            "size": [width, height], "stride": args.stride, "keyframes": args.keyframes,
            "edges": corr.edges, "correspondences": int(corr.offsets[-1]),
            "iteration_ms": {"median": statistics.median(times), "mean": statistics.fmean(times), "all": times}}


def print_table(result: dict) -> None:
    t = result["iteration_ms"]
    print(f"{'device':12s} {'keyframes':>9s} {'edges':>6s} {'corresp.':>9s} {'median ms':>10s} {'mean ms':>9s}")
    print(f"{result['device']:12s} {result['keyframes']:9d} {result['edges']:6d} {result['correspondences']:9d} "
          f"{t['median']:10.2f} {t['mean']:9.2f}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda:0" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--size", default="640x480")
    parser.add_argument("--stride", type=int, default=8)
    parser.add_argument("--keyframes", type=int, default=10)
    parser.add_argument("--neighbours", type=int, default=3, help="later keyframes each keyframe is joined to")
    parser.add_argument("--iterations", type=int, default=10, help="timed iterations")
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--out", default="bench_dba.json")
    args = parser.parse_args(argv)
    return report("bench_dba", lambda: bench(args), print_table, args.out)


if __name__ == "__main__":
    sys.exit(main())
