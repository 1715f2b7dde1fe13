"""A small run directory written directly (no pipeline run): a static map, a dynamic map, poses, masks."""

from pathlib import Path

import cv2
import numpy as np
import torch

from d2gslam_warp.data.tum import intrinsics_json
from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.io.dynamic_npz import write_dynamic_npz
from d2gslam_warp.io.ply import write_gaussians_ply
from d2gslam_warp.io.trajectory import write_tum_trajectory
from d2gslam_warp.render import DynamicGaussians

INTR = Intrinsics(fx=50.0, fy=50.0, cx=31.5, cy=23.5, width=64, height=48)
FRAMES = 6
T0 = 1000.0
DT = 0.1


def poses(frames: int = FRAMES) -> np.ndarray:
    """[N, 4, 4] camera-to-world: frame 0 at the identity, then 5 cm steps along x."""
    T = np.repeat(np.eye(4)[None], frames, axis=0)
    T[:, 0, 3] = 0.05 * np.arange(frames)
    return T


def dynamic_gaussians(seed: int = 0, count: int = 40) -> DynamicGaussians:
    """4D Gaussians 2 m ahead, time centres over the run, random 4D rotations (space-time coupled)."""
    g = torch.Generator().manual_seed(seed)
    means = torch.cat([torch.randn(count, 3, generator=g) * 0.2 + torch.tensor([0.0, 0.0, 2.0]),
                       torch.rand(count, 1, generator=g) * DT * (FRAMES - 1)], dim=1)
    return DynamicGaussians(means=means, log_scales=torch.log(torch.full((count, 4), 0.05)),
                            rotors_left=torch.randn(count, 4, generator=g), rotors_right=torch.randn(count, 4, generator=g),
                            opacity_logits=torch.full((count,), 2.0), colors=torch.rand(count, 3, generator=g))


def write_run(root: Path, with_dynamic: bool = True, static_count: int = 200) -> Path:
    """Write the run directory; returns it."""
    rng = np.random.default_rng(0)
    (root / "map").mkdir(parents=True)
    (root / "masks").mkdir()
    means = rng.normal(0, 0.5, (static_count, 3)) + [0.0, 0.0, 3.0]
    write_gaussians_ply(root / "map" / "static.ply", means, np.log(rng.uniform(0.01, 0.05, (static_count, 3))),
                        rng.normal(size=(static_count, 4)), rng.normal(size=static_count), rng.uniform(size=(static_count, 3)))
    if with_dynamic:
        write_dynamic_npz(root / "map" / "dynamic.npz", dynamic_gaussians(), T0)
    stamps = T0 + DT * np.arange(FRAMES)
    write_tum_trajectory(root / "trajectory.txt", stamps, poses())
    (root / "intrinsics.json").write_text(intrinsics_json(INTR))
    for k, t in enumerate(stamps):
        mask = np.zeros((INTR.height, INTR.width), np.uint8)
        mask[10:20, 5 + 5 * k:15 + 5 * k] = 255
        cv2.imwrite(str(root / "masks" / f"{t:.6f}.png"), mask)
    return root


def write_inputs(root: Path, T_world_gt: np.ndarray) -> Path:
    """An input folder for the run: rgb.txt + images, and groundtruth.txt holding the run's poses
    seen from another world frame (``T_world_gt`` [4, 4] maps the run's world into it)."""
    root.mkdir(parents=True)
    (root / "rgb").mkdir()
    stamps = T0 + DT * np.arange(FRAMES)
    lines = []
    for k, t in enumerate(stamps):
        image = np.full((INTR.height, INTR.width, 3), 40 * k, np.uint8)
        cv2.imwrite(str(root / "rgb" / f"{t:.6f}.png"), image)
        lines.append(f"{t:.6f} rgb/{t:.6f}.png")
    (root / "rgb.txt").write_text("\n".join(lines) + "\n")
    write_tum_trajectory(root / "groundtruth.txt", stamps, T_world_gt[None] @ poses())
    return root
