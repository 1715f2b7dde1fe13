"""The data types every reader produces: one RGB-D frame and a lazy sequence (with its
:class:`~d2gslam_warp.geometry.camera.Intrinsics`)."""

import hashlib
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from d2gslam_warp.errors import InputError
from d2gslam_warp.geometry.camera import Intrinsics


@dataclass
class Frame:
    """One RGB-D observation.

    Attributes:
        index: position of the frame in its sequence (after stride and max_frames).
        timestamp: rgb timestamp in seconds.
        rgb: [H, W, 3] uint8, RGB order.
        depth: [H, W] float32 metres, 0 where invalid.
        T_wc_gt: [4, 4] float64 ground-truth camera-to-world pose, or None when unknown.
        motion_mask_gt: [H, W] bool, True where a moving object is the nearest surface, or None.
    """

    index: int
    timestamp: float
    rgb: np.ndarray
    depth: np.ndarray
    T_wc_gt: np.ndarray | None = None
    motion_mask_gt: np.ndarray | None = None


@dataclass(frozen=True)
class FrameRecord:
    """Where one frame's files are, before loading.

    Attributes:
        timestamp: rgb timestamp in seconds.
        rgb_path: colour image (8-bit, 3 channels).
        depth_path: depth image (16-bit, ``value / depth_scale`` metres, 0 invalid; or 32-bit float
            metres, NaN / inf / <= 0 invalid).
        mask_path: optional motion mask (8-bit, non-zero = moving).
        T_wc_gt: optional [4, 4] ground-truth camera-to-world pose at ``timestamp``.
    """

    timestamp: float
    rgb_path: Path
    depth_path: Path
    mask_path: Path | None = None
    T_wc_gt: np.ndarray | None = None


class Sequence:
    """An RGB-D sequence whose frames load from disk when indexed.

    Args:
        name: display name (usually the folder name).
        intrinsics: intrinsics of the images on disk, before ``scale``.
        records: every associated frame in time order.
        depth_scale: depth units per metre in the depth images (5000 for TUM and Bonn).
        stride: keep every ``stride``-th record.
        max_frames: keep at most this many frames after striding (None: all).
        scale: resize factor in (0, 1] applied to rgb, depth, masks and intrinsics alike.
        rgb_without_depth: rgb images of the folder left out before ``records`` because no depth
            image was close enough in time (reported, not an error).

    Resizing uses area averaging for colour and nearest-neighbour sampling for depth and masks,
    so no depth value mixes two surfaces.
    """

    def __init__(self, name: str, intrinsics: Intrinsics, records: list[FrameRecord],
                 depth_scale: float = 5000.0, stride: int = 1, max_frames: int | None = None,
                 scale: float = 1.0, rgb_without_depth: int = 0):
        if stride < 1:
            raise InputError(f"stride must be >= 1, got {stride}")
        if max_frames is not None and max_frames < 1:
            raise InputError(f"max_frames must be >= 1, got {max_frames}")
        if not (0.0 < scale <= 1.0):
            raise InputError(f"scale must be in (0, 1], got {scale}")
        if depth_scale <= 0:
            raise InputError(f"depth_scale must be positive, got {depth_scale}")
        self.name = name
        self.source_intrinsics = intrinsics
        self.depth_scale = float(depth_scale)
        self.scale = float(scale)
        self.rgb_without_depth = rgb_without_depth
        kept = records[::stride]
        if max_frames is not None:
            kept = kept[:max_frames]
        if not kept:
            raise InputError(f"{name}: the sequence has no frames")
        self.records = kept
        width = max(1, round(intrinsics.width * scale))
        height = max(1, round(intrinsics.height * scale))
        self.intrinsics = intrinsics if scale == 1.0 else intrinsics.resized(width, height)

    def __len__(self) -> int:
        return len(self.records)

    def __iter__(self):
        for i in range(len(self)):
            yield self[i]

    def __getitem__(self, i: int) -> Frame:
        if not -len(self) <= i < len(self):
            raise IndexError(f"frame {i} out of range for a sequence of {len(self)}")
        i = i % len(self)
        rec = self.records[i]
        rgb = read_rgb(rec.rgb_path)
        depth = read_depth(rec.depth_path, self.depth_scale)
        if depth.shape != rgb.shape[:2]:
            raise InputError(f"{rec.depth_path}: depth is {depth.shape[1]}x{depth.shape[0]} but "
                             f"{rec.rgb_path.name} is {rgb.shape[1]}x{rgb.shape[0]}")
        src = self.source_intrinsics
        if rgb.shape[:2] != (src.height, src.width):
            raise InputError(f"{rec.rgb_path}: image is {rgb.shape[1]}x{rgb.shape[0]} but the "
                             f"intrinsics are for {src.width}x{src.height}")
        mask = read_mask(rec.mask_path, rgb.shape[:2]) if rec.mask_path is not None else None
        if self.scale != 1.0:
            size = (self.intrinsics.width, self.intrinsics.height)
            rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
            depth = resize_nearest(depth, size)
            if mask is not None:
                mask = resize_nearest(mask.astype(np.uint8), size).astype(bool)
        return Frame(index=i, timestamp=rec.timestamp, rgb=rgb, depth=depth,
                     T_wc_gt=None if rec.T_wc_gt is None else rec.T_wc_gt.copy(),
                     motion_mask_gt=mask)

    def fingerprint(self) -> str:
        """SHA-256 (hex) of the kept frames' list: every frame's rgb timestamp, the names and byte
        sizes of its colour, depth and mask files, and the scale and depth scale they are read with;
        a changed list or file, or another stride, frame count or scale, changes it."""
        digest = hashlib.sha256(f"{self.scale!r} {self.depth_scale!r} {len(self.records)}\n".encode())
        for r in self.records:
            files = (r.rgb_path, r.depth_path) + ((r.mask_path,) if r.mask_path is not None else ())
            sizes = " ".join(f"{f.name} {f.stat().st_size if f.is_file() else -1}" for f in files)
            digest.update(f"{r.timestamp:.6f} {sizes}\n".encode())
        return digest.hexdigest()

    @property
    def timestamps(self) -> np.ndarray:
        """[N] float64 rgb timestamps of the kept frames."""
        return np.array([r.timestamp for r in self.records], dtype=np.float64)

    def gt_poses(self) -> np.ndarray | None:
        """[N, 4, 4] ground-truth ``T_wc`` of every kept frame, or None if any is unknown."""
        if any(r.T_wc_gt is None for r in self.records):
            return None
        return np.stack([r.T_wc_gt for r in self.records])


def resize_nearest(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Nearest-neighbour resize that samples the source pixel under each target pixel centre.

    Args:
        image: [H, W] array.
        size: target (width, height).
    """
    h, w = image.shape[:2]
    tw, th = size
    cols = np.minimum(((np.arange(tw) + 0.5) * w / tw).astype(np.int64), w - 1)
    rows = np.minimum(((np.arange(th) + 0.5) * h / th).astype(np.int64), h - 1)
    return image[rows[:, None], cols[None, :]]


def read_rgb(path: Path) -> np.ndarray:
    """[H, W, 3] uint8 RGB of an 8-bit colour (or grey) image file."""
    if not path.is_file():
        raise InputError(f"{path}: image file not found")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InputError(f"{path}: not a readable image")
    if img.dtype != np.uint8:
        raise InputError(f"{path}: colour image must be 8-bit, got {img.dtype}")
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    else:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return np.ascontiguousarray(img)


def read_depth(path: Path, depth_scale: float) -> np.ndarray:
    """[H, W] float32 metres of a single-channel depth image, 0 where invalid.

    A 16-bit image holds ``metres * depth_scale`` (0 = invalid, the TUM convention); a 32-bit
    float image (TIFF, EXR, as simulators write) holds metres, with NaN, infinities and values
    <= 0 taken as invalid.
    """
    if not path.is_file():
        raise InputError(f"{path}: depth file not found")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InputError(f"{path}: not a readable image")
    if img.dtype not in (np.uint16, np.float32) or img.ndim != 2:
        channels = 1 if img.ndim == 2 else img.shape[2]
        raise InputError(f"{path}: depth must be a 16-bit (or 32-bit float, metres) single-channel image, got "
                         f"{img.dtype} with {channels} channel(s)")
    if img.dtype == np.float32:
        return np.where(np.isfinite(img) & (img > 0), img, np.float32(0.0)).astype(np.float32)
    return img.astype(np.float32) / np.float32(depth_scale)


def read_mask(path: Path, shape: tuple[int, int]) -> np.ndarray:
    """[H, W] bool motion mask (non-zero pixels are moving) of an 8-bit image of ``shape``."""
    if not path.is_file():
        raise InputError(f"{path}: mask file not found")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InputError(f"{path}: not a readable image")
    if img.ndim != 2:
        img = img[..., 0]
    if img.shape != tuple(shape):
        raise InputError(f"{path}: mask is {img.shape[1]}x{img.shape[0]}, expected {shape[1]}x{shape[0]}")
    return img > 0
