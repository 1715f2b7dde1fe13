"""Benchmark of the Warp Gaussian rasteriser, side by side with gsplat when it is importable.

Scenes at 640x480 (median of timed repeats after warm-up, colour + depth + alpha):

* ``depth_every_px``: one Gaussian per pixel of a synthetic depth map (the generator's first
  frame), isotropic with the pixel footprint at its depth, colour of the pixel;
* ``depth_every_4px``: the same on every 4th pixel in both directions, footprint x4;
* ``random_100k`` / ``random_500k``: random anisotropic Gaussians in the view frustum, 1-8 m deep.

Forward and forward+backward (loss = sum of colour, depth and alpha) are timed. gsplat's
``rasterization(..., render_mode="RGB+ED")`` renders the same parameters in the same process;
the ratio is ours / gsplat. Prints a table and writes JSON.

Usage: ``python apps/bench_raster.py --device cuda:0 [--out bench_raster.json] [--repeats 30]``
"""

import argparse
import math
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

from d2gslam_warp.data.synthetic.generate import render_frame, synthetic_intrinsics
from d2gslam_warp.data.synthetic.raycast import pixel_directions
from d2gslam_warp.data.synthetic.scene import synthetic_scene
from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.io.json_text import json_text
from d2gslam_warp.render import Camera, StaticGaussians, render

WIDTH, HEIGHT = 640, 480


def depth_scene(stride: int, device: str) -> tuple[StaticGaussians, Camera]:
    """Gaussians back-projected from every ``stride``-th pixel of a synthetic 640x480 frame."""
    intr = synthetic_intrinsics(WIDTH, HEIGHT)
    scene = synthetic_scene(seed=0, frames=2)
    rgb, depth, _ = render_frame(scene, 0, intr, pixel_directions(intr))
    v, u = np.mgrid[0:HEIGHT:stride, 0:WIDTH:stride]
    z = depth[v, u]
    points_c = np.stack([(u - intr.cx) / intr.fx * z, (v - intr.cy) / intr.fy * z, z], axis=-1).reshape(-1, 3)
    T_wc = scene.T_wc[0]
    means = points_c @ T_wc[:3, :3].T + T_wc[:3, 3]
    n = len(means)
    sigma = (z.reshape(-1) / intr.fx) * stride * 0.5
    f32 = dict(dtype=torch.float32, device=device)
    gaussians = StaticGaussians(
        means=torch.tensor(means, **f32),
        log_scales=torch.tensor(np.log(sigma), **f32)[:, None].repeat(1, 3),
        quats=torch.tensor([[1.0, 0.0, 0.0, 0.0]], **f32).repeat(n, 1),
        opacity_logits=torch.full((n,), 2.0, **f32),
        colors=torch.tensor(rgb[v, u].reshape(-1, 3) / 255.0, **f32),
    )
    T_cw = torch.tensor(np.linalg.inv(T_wc), **f32)
    return gaussians, Camera(T_cw, intr)


def random_scene(n: int, device: str) -> tuple[StaticGaussians, Camera]:
    """``n`` random Gaussians in the frustum of an identity camera, 1 to 8 m deep."""
    g = torch.Generator().manual_seed(n)
    fx = fy = 0.8 * WIDTH
    cx, cy = (WIDTH - 1) / 2, (HEIGHT - 1) / 2
    z = 1.0 + 7.0 * torch.rand(n, generator=g)
    x = (torch.rand(n, generator=g) * WIDTH - cx) / fx * z
    y = (torch.rand(n, generator=g) * HEIGHT - cy) / fy * z
    f32 = dict(dtype=torch.float32, device=device)
    gaussians = StaticGaussians(
        means=torch.stack([x, y, z], 1).to(**f32),
        log_scales=(math.log(0.01) + 0.5 * torch.randn(n, 3, generator=g)).to(**f32),
        quats=torch.randn(n, 4, generator=g).to(**f32),
        opacity_logits=torch.randn(n, generator=g).to(**f32),
        colors=torch.rand(n, 3, generator=g).to(**f32),
    )
    return gaussians, Camera(torch.eye(4, **f32), Intrinsics(fx, fy, cx, cy, WIDTH, HEIGHT))


def leaves(g: StaticGaussians) -> list[torch.Tensor]:
    """Fresh leaf copies of the parameters that require grad."""
    return [t.detach().clone().requires_grad_(True) for t in (g.means, g.log_scales, g.quats, g.opacity_logits,
                                                               g.colors)]


def ours(g: StaticGaussians, cam: Camera, backward: bool):
    """One render (and backward) with this project's rasteriser."""
    params = leaves(g) if backward else [g.means, g.log_scales, g.quats, g.opacity_logits, g.colors]

    def step():
        out = render(cam, StaticGaussians(*params))
        if backward:
            (out.color.sum() + out.depth.sum() + out.alpha.sum()).backward()
    return step


def gsplat_step(g: StaticGaussians, cam: Camera, backward: bool):
    """One render (and backward) of the same Gaussians with gsplat, or None if it is missing."""
    try:
        from gsplat import rasterization
    except ImportError:
        return None
    params = leaves(g) if backward else [g.means, g.log_scales, g.quats, g.opacity_logits, g.colors]
    k = cam.intrinsics
    K = torch.tensor(k.K, dtype=torch.float32, device=cam.T_cw.device)

    def step():
        means, log_scales, quats, logits, colors = params
        rgbd, alphas, _ = rasterization(means, quats, torch.exp(log_scales), torch.sigmoid(logits), colors,
                                        cam.T_cw[None], K[None], k.width, k.height, render_mode="RGB+ED")
        if backward:
            (rgbd.sum() + alphas.sum()).backward()
    return step


def median_ms(step, device: str, repeats: int, warmup: int) -> float:
    """Median wall time of ``step`` in ms, synchronising the device around each call."""
    sync = torch.cuda.synchronize if device.startswith("cuda") else (lambda: None)
    for _ in range(warmup):
        step()
    sync()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        step()
        sync()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--device", default="cuda:0" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--repeats", type=int, default=None, help="timed repeats (default 30 on CUDA, 3 on CPU)")
    parser.add_argument("--scenes", default="depth_every_px,depth_every_4px,random_100k,random_500k")
    parser.add_argument("--out", default="bench_raster.json")
    args = parser.parse_args(argv)
    cuda = args.device.startswith("cuda")
    repeats = args.repeats or (30 if cuda else 3)
    warmup = 5 if cuda else 1
    builders = {"depth_every_px": lambda: depth_scene(1, args.device),
                "depth_every_4px": lambda: depth_scene(4, args.device),
                "random_100k": lambda: random_scene(100_000, args.device),
                "random_500k": lambda: random_scene(500_000, args.device)}
    rows = []
    for name in args.scenes.split(","):
        g, cam = builders[name]()
        row = {"scene": name, "gaussians": len(g)}
        for label, make in (("ours", ours), ("gsplat", gsplat_step)):
            for mode, backward in (("fwd", False), ("fwd_bwd", True)):
                step = make(g, cam, backward)
                row[f"{label}_{mode}_ms"] = None if step is None else median_ms(step, args.device, repeats, warmup)
        for mode in ("fwd", "fwd_bwd"):
            ref = row[f"gsplat_{mode}_ms"]
            row[f"ratio_{mode}"] = None if ref is None else row[f"ours_{mode}_ms"] / ref
        rows.append(row)
        print(f"{name}: done", file=sys.stderr)
    device_name = torch.cuda.get_device_name(args.device) if cuda else platform.processor() or platform.machine()
    result = {"device": args.device, "device_name": device_name, "width": WIDTH, "height": HEIGHT,
              "repeats": repeats, "warmup": warmup, "torch": torch.__version__, "rows": rows}
    Path(args.out).write_text(json_text(result))
    fmt = lambda v, p=2: "-" if v is None else f"{v:.{p}f}"  # noqa: E731
    print(f"device {args.device} ({device_name}), {WIDTH}x{HEIGHT}, median of {repeats}")
    print(f"{'scene':<16}{'N':>9}{'fwd ms':>10}{'f+b ms':>10}{'gsplat fwd':>12}{'gsplat f+b':>12}{'ratio fwd':>11}"
          f"{'ratio f+b':>11}")
    for r in rows:
        print(f"{r['scene']:<16}{r['gaussians']:>9}{fmt(r['ours_fwd_ms']):>10}{fmt(r['ours_fwd_bwd_ms']):>10}"
              f"{fmt(r['gsplat_fwd_ms']):>12}{fmt(r['gsplat_fwd_bwd_ms']):>12}{fmt(r['ratio_fwd']):>11}"
              f"{fmt(r['ratio_fwd_bwd']):>11}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
