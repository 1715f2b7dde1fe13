"""What the browser viewer shows of a run directory, as plain arrays (no viser here).

Splats are the map's Gaussians after activation: world means in metres, world covariances in
metres^2, colours clipped to [0, 1] and opacities in [0, 1]; the dynamic ones are the 3D
Gaussians that the 4D Gaussians are at the chosen time (``render.slice_dynamic``), with the
temporal weight folded into the opacity. Frames are the run's frames in order, each with its
estimated camera-to-world pose, its motion mask (``OUT/masks``) and, when the input folder is
given, its colour image; the ground-truth trajectory comes from that folder's groundtruth.txt.
"""

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from d2gslam_warp.errors import InputError
from d2gslam_warp.eval.trajectory import gt_to_run_frame
from d2gslam_warp.geometry.rotation import matrix_to_quat
from d2gslam_warp.io.trajectory import read_tum_trajectory
from d2gslam_warp.render import DynamicGaussians, StaticGaussians, activate_static, slice_dynamic
from d2gslam_warp.replay import RunMaps, input_frames

MASK_TINT = np.array([255, 40, 40], dtype=np.float32)
"""Colour blended over the moving pixels of a frame image when the mask overlay is on (RGB)."""
MASK_TINT_WEIGHT = 0.5
"""Share of MASK_TINT in a tinted pixel."""


@dataclass
class Splats:
    """Gaussians ready to draw (numpy, float32).

    Attributes:
        centers: [N, 3] world means, metres.
        covariances: [N, 3, 3] world covariances, metres^2.
        rgbs: [N, 3] colours in [0, 1].
        opacities: [N, 1] opacities in [0, 1].
    """

    centers: np.ndarray
    covariances: np.ndarray
    rgbs: np.ndarray
    opacities: np.ndarray

    def __len__(self) -> int:
        return int(self.centers.shape[0])


def _as_splats(centers: torch.Tensor, covariances: torch.Tensor, colors: torch.Tensor,
               opacities: torch.Tensor) -> Splats:
    f = lambda t: t.detach().float().cpu().numpy()
    return Splats(f(centers), f(covariances), np.clip(f(colors), 0.0, 1.0), f(opacities)[:, None])


def static_splats(static: StaticGaussians) -> Splats:
    """The static map's Gaussians."""
    with torch.no_grad():
        covariances, opacities = activate_static(static)
    return _as_splats(static.means, covariances, static.colors, opacities)


def dynamic_splats(dynamic: DynamicGaussians, time: float) -> Splats:
    """The dynamic map's Gaussians sliced at ``time`` (seconds since the first frame)."""
    with torch.no_grad():
        means, covariances, opacities = slice_dynamic(dynamic, time)
    return _as_splats(means, covariances, dynamic.colors, opacities)


def visible(splats: Splats, min_opacity: float) -> Splats:
    """The splats whose opacity reaches ``min_opacity`` (a sliced 4D Gaussian far from its time
    centre has almost none and is not worth drawing)."""
    keep = splats.opacities[:, 0] >= min_opacity
    return Splats(splats.centers[keep], splats.covariances[keep], splats.rgbs[keep], splats.opacities[keep])


def tinted(image: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """[H, W, 3] uint8 RGB ``image`` with MASK_TINT blended over the pixels of ``mask`` [H, W] bool."""
    out = image.astype(np.float32)
    out[mask] = (1.0 - MASK_TINT_WEIGHT) * out[mask] + MASK_TINT_WEIGHT * MASK_TINT
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)


def pose_wxyz_position(T_wc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orientation (w, x, y, z) and position (metres) of a camera-to-world pose [4, 4]."""
    q = matrix_to_quat(torch.as_tensor(T_wc[:3, :3], dtype=torch.float64)).numpy()
    return q, np.asarray(T_wc[:3, 3], dtype=np.float64)


@dataclass
class Viewpoint:
    """Where the browser's camera starts, world frame: ``position`` and ``look_at`` [3] metres,
    ``up`` [3] unit vector."""

    position: np.ndarray
    look_at: np.ndarray
    up: np.ndarray


def first_frame_viewpoint(T_wc0: np.ndarray, centers: np.ndarray, back: float = 0.5) -> Viewpoint:
    """A view over the first camera's shoulder: looking along its optical axis at the median depth
    of the map centres ``centers`` [N, 3] (world, metres) in front of it (1 m without any), up its
    image-up (-y) direction, from ``back`` times that depth behind it and a fifth of that above.
    ``T_wc0``: [4, 4] camera-to-world pose of the first frame."""
    R, origin = T_wc0[:3, :3], T_wc0[:3, 3]
    forward, up = R[:, 2], -R[:, 1]
    depths = (centers - origin) @ forward if len(centers) else np.empty(0)
    depths = depths[depths > 0]
    depth = float(np.median(depths)) if len(depths) else 1.0
    position = origin - back * depth * forward + 0.2 * back * depth * up
    return Viewpoint(position, origin + depth * forward, up)


def path_segments(T_wc: np.ndarray) -> np.ndarray:
    """[N - 1, 2, 3] float32 line segments joining consecutive camera centres of poses [N, 4, 4]."""
    centres = T_wc[:, :3, 3].astype(np.float32)
    return np.stack([centres[:-1], centres[1:]], axis=1)


def gt_in_run_frame(t_gt: np.ndarray, T_gt: np.ndarray, t_run: np.ndarray, T_run: np.ndarray,
                    max_dt: float = 0.02) -> np.ndarray:
    """Ground-truth poses [M, 4, 4] moved into the run's world frame (``eval.trajectory.gt_to_run_frame``),
    kept within the run's time span.

    Args:
        t_gt, T_gt: [M] seconds and [M, 4, 4] float64 camera-to-world ground truth.
        t_run, T_run: [N] seconds and [N, 4, 4] float64 camera-to-world estimate of the run.
    """
    T_run_gt = gt_to_run_frame(t_gt, T_gt, t_run, T_run, max_dt)
    span = (t_gt >= t_run.min() - max_dt) & (t_gt <= t_run.max() + max_dt)
    return T_run_gt[None] @ np.asarray(T_gt[span], dtype=np.float64)


@dataclass
class RunView:
    """A run directory's maps and frames, as the viewer shows them.

    Attributes:
        maps: the run's maps, poses and camera (``replay.load_run``).
        masks: per frame, [H, W] bool motion mask, or None where the run wrote none.
        images: per frame, [H, W, 3] uint8 RGB input image at the run's image size, or None
            without the input folder.
        gt_wc: [M, 4, 4] float64 ground-truth camera-to-world poses in the run's world frame
            (:func:`gt_in_run_frame`), or None.
    """

    maps: RunMaps
    masks: list[np.ndarray | None]
    images: list[np.ndarray | None]
    gt_wc: np.ndarray | None

    @property
    def frames(self) -> int:
        return len(self.maps.timestamps)

    def time(self, index: int) -> float:
        """Dynamic-map time of frame ``index``, seconds since the first frame."""
        return float(self.maps.timestamps[index] - self.maps.time_origin)


def read_mask(path: Path, size: tuple[int, int]) -> np.ndarray | None:
    """[H, W] bool mask of a mask PNG (non-zero = moving) resized to ``size`` (W, H); None when absent."""
    if not path.is_file():
        return None
    mask = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if mask is None:
        raise InputError(f"{path}: unreadable mask image")
    return cv2.resize(mask, size, interpolation=cv2.INTER_NEAREST) > 0


def read_image(path: Path, size: tuple[int, int]) -> np.ndarray:
    """[H, W, 3] uint8 RGB image resized to ``size`` (W, H)."""
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise InputError(f"{path}: unreadable image")
    return cv2.cvtColor(cv2.resize(bgr, size, interpolation=cv2.INTER_AREA), cv2.COLOR_BGR2RGB)


def read_run_view(maps: RunMaps, run_dir: str | Path, data_dir: str | Path | None) -> RunView:
    """The frames' masks, images and ground truth of a run loaded as ``maps``."""
    size = (maps.intrinsics.width, maps.intrinsics.height)
    masks = [read_mask(Path(run_dir) / "masks" / f"{t:.6f}.png", size) for t in maps.timestamps]
    images: list[np.ndarray | None] = [None] * len(masks)
    gt = None
    if data_dir is not None:
        data = Path(data_dir)
        if not (data / "rgb.txt").is_file():
            raise InputError(f"--data {data}: no rgb.txt (the input folder of the run)")
        images = [read_image(p, size) for p in input_frames(data, maps.timestamps)]
        if (data / "groundtruth.txt").is_file():
            t_gt, T_gt = read_tum_trajectory(data / "groundtruth.txt")
            gt = gt_in_run_frame(t_gt, T_gt, maps.timestamps, maps.poses_wc)
    return RunView(maps, masks, images, gt)


