"""``d2gslam render``: render a run directory's maps at any frame's pose and at any time.

Reads ``OUT/map/static.ply``, ``OUT/map/dynamic.npz`` (when present), ``OUT/trajectory.txt`` and
``OUT/intrinsics.json``, and writes, for every frame selected, ``DIR/rgb/<timestamp>.png``
(8-bit colour) and ``DIR/depth/<timestamp>.png`` (16-bit, metres * 5000, 0 where the render is
empty). The dynamic Gaussians are sliced at the frame's own time, or at ``time`` (seconds since
the first frame) for every frame. With the input folder given, ``DIR/video.mp4`` shows each input
frame (left) beside its render (right).
"""

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from d2gslam_warp.data.tum import read_file_list, read_intrinsics_json
from d2gslam_warp.device import check_device
from d2gslam_warp.errors import InputError
from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.geometry.se3 import se3_inverse
from d2gslam_warp.io.claim import fresh_output
from d2gslam_warp.io.dynamic_npz import read_dynamic_npz
from d2gslam_warp.io.image import write_image
from d2gslam_warp.io.ply import read_gaussians_ply
from d2gslam_warp.io.trajectory import read_tum_trajectory
from d2gslam_warp.progress import track
from d2gslam_warp.render import Camera, DynamicGaussians, StaticGaussians, render

DEPTH_SCALE = 5000.0
"""Depth PNG units per metre (the TUM convention)."""


@dataclass
class RunMaps:
    """What a run directory holds for rendering.

    Attributes:
        static: the static Gaussians.
        dynamic: the dynamic Gaussians, or None (none mapped, or dynamic mapping off).
        time_origin: timestamp of the first frame, seconds (dynamic time = timestamp - origin).
        timestamps: [N] float64 rgb timestamps of the frames.
        poses_wc: [N, 4, 4] float64 camera-to-world poses.
        intrinsics: the camera of the processed images.
    """

    static: StaticGaussians
    dynamic: DynamicGaussians | None
    time_origin: float
    timestamps: np.ndarray
    poses_wc: np.ndarray
    intrinsics: Intrinsics


def load_run(run_dir: str | Path, device: str) -> RunMaps:
    """Read the maps, poses and camera of a run directory (see the module docstring)."""
    root = Path(run_dir)
    if not root.is_dir():
        raise InputError(f"{root}: run directory not found")
    for name in ("map/static.ply", "trajectory.txt", "intrinsics.json"):
        if not (root / name).is_file():
            raise InputError(f"{root / name}: missing (is {root} the --out folder of 'd2gslam run'?)")
    arrays = read_gaussians_ply(root / "map" / "static.ply")
    static = StaticGaussians(**{k: torch.from_numpy(v).to(device) for k, v in arrays.items()})
    timestamps, poses_wc = read_tum_trajectory(root / "trajectory.txt")
    dynamic, origin = None, float(timestamps[0])
    if (root / "map" / "dynamic.npz").is_file():
        dynamic, origin = read_dynamic_npz(root / "map" / "dynamic.npz", device)
        dynamic = dynamic if len(dynamic) else None
    return RunMaps(static, dynamic, origin, timestamps, poses_wc, read_intrinsics_json(root / "intrinsics.json"))


def render_frame(maps: RunMaps, index: int, time: float | None, device: str) -> tuple[np.ndarray, np.ndarray]:
    """Colour [H, W, 3] uint8 RGB and expected depth [H, W] float32 metres of frame ``index``'s
    pose, the dynamic Gaussians sliced at ``time`` (None: the frame's own time)."""
    T_cw = se3_inverse(torch.as_tensor(maps.poses_wc[index], dtype=torch.float32, device=device))
    t = float(maps.timestamps[index] - maps.time_origin) if time is None else time
    with torch.no_grad():
        out = render(Camera(T_cw, maps.intrinsics), maps.static, maps.dynamic, t)
    color = (out.color.clamp(0, 1) * 255.0 + 0.5).to(torch.uint8).cpu().numpy()
    return color, out.expected_depth().cpu().numpy()


def input_frames(data_dir: str | Path, timestamps: np.ndarray) -> list[Path]:
    """The input colour image of each rendered frame, matched by rgb timestamp (rgb.txt)."""
    stamps, files = read_file_list(Path(data_dir) / "rgb.txt")
    matched = []
    for t in timestamps:
        i = int(np.argmin(np.abs(stamps - t)))
        if abs(stamps[i] - t) > 1e-4:
            raise InputError(f"{Path(data_dir) / 'rgb.txt'}: no image at timestamp {t:.6f} of the run")
        matched.append(files[i])
    return matched


def render_run(run_dir: str | Path, out_dir: str | Path, frame: int | None = None, time: float | None = None,
               data_dir: str | Path | None = None, device: str = "cpu", progress: bool = True) -> int:
    """Render the selected frames (all, or only ``frame``) into ``out_dir``; returns how many."""
    check_device(device, "--device")
    maps = load_run(run_dir, device)
    n = len(maps.timestamps)
    if frame is not None and not 0 <= frame < n:
        raise InputError(f"--frame: the run has frames 0 to {n - 1}, got {frame}")
    indices = range(n) if frame is None else [frame]
    inputs = input_frames(data_dir, maps.timestamps[list(indices)]) if data_dir else None
    with fresh_output(out_dir, "render") as out:
        write_renders(maps, indices, inputs, time, device, out, progress)
    return len(indices)


def write_renders(maps: RunMaps, indices, inputs: list[Path] | None, time: float | None, device: str, out: Path,
                  progress: bool) -> None:
    """Render ``indices`` into the empty folder ``out`` (``rgb/``, ``depth/`` and, with the input
    images ``inputs``, ``video.mp4`` of input beside render)."""
    (out / "rgb").mkdir()
    (out / "depth").mkdir()
    k = maps.intrinsics
    video = None
    if inputs is not None:
        video = cv2.VideoWriter(str(out / "video.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (2 * k.width, k.height))
    try:
        for j, i in enumerate(track(indices, len(indices), "rendering", enabled=progress)):
            color, depth = render_frame(maps, i, time, device)
            name = f"{maps.timestamps[i]:.6f}.png"
            bgr = cv2.cvtColor(color, cv2.COLOR_RGB2BGR)
            write_image(out / "rgb" / name, bgr)
            write_image(out / "depth" / name, np.clip(depth * DEPTH_SCALE + 0.5, 0, 65535).astype(np.uint16))
            if video is not None:
                shown = cv2.imread(str(inputs[j]), cv2.IMREAD_COLOR)
                if shown is None:
                    raise InputError(f"{inputs[j]}: unreadable image")
                side = cv2.resize(shown, (k.width, k.height), interpolation=cv2.INTER_AREA)
                video.write(np.concatenate([side, bgr], 1))
    finally:
        if video is not None:
            video.release()
