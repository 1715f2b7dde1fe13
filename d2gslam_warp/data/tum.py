"""Readers for folders in the TUM RGB-D layout.

A folder holds ``rgb.txt`` and ``depth.txt`` (lines ``timestamp relative/path.png``, ``#``
comments), the images they list, and optionally ``groundtruth.txt`` (TUM trajectory of the
camera, camera-to-world), ``masks.txt`` (motion masks, same format as ``rgb.txt``) and
``intrinsics.json`` (``fx fy cx cy width height distortion``). The synthetic generator writes this
layout too, so one reader serves TUM, Bonn and generated data.

Intrinsics come, in order of preference, from the caller, from ``intrinsics.json``, or from a
``freiburg1|2|3`` (or ``fr1|2|3``) in the folder name (TUM's published calibration of the colour
cameras).
"""

import json
import re
from pathlib import Path

import numpy as np

from d2gslam_warp.data.association import associate_timestamps
from d2gslam_warp.data.frame import FrameRecord, Sequence, read_rgb
from d2gslam_warp.errors import InputError
from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.geometry.interpolation import interpolate_poses
from d2gslam_warp.io.trajectory import read_tum_trajectory

TUM_CAMERAS: dict[str, Intrinsics] = {
    "freiburg1": Intrinsics(517.3, 516.5, 318.6, 255.3, 640, 480,
                            distortion=(0.2624, -0.9531, -0.0054, 0.0026, 1.1633)),
    "freiburg2": Intrinsics(520.9, 521.0, 325.1, 249.7, 640, 480,
                            distortion=(0.2312, -0.7849, -0.0033, -0.0001, 0.9172)),
    "freiburg3": Intrinsics(535.4, 539.2, 320.1, 247.6, 640, 480),
}
"""TUM's published colour-camera calibrations (640x480), keyed by the name in the folder."""


def read_file_list(path: Path) -> tuple[np.ndarray, list[Path]]:
    """Read a TUM image list (``timestamp relative/path`` per line, UTF-8).

    Args:
        path: ``rgb.txt``, ``depth.txt`` or ``masks.txt``.

    Returns:
        ``(timestamps, files)``: [N] float64 seconds in increasing order and the absolute paths.

    Raises:
        InputError: a missing or non-UTF-8 file, a malformed or non-finite line, no entries, or two
            entries whose timestamps are equal to the microsecond (the precision of the names of
            the files a run writes per frame, which would overwrite each other).
    """
    if not path.is_file():
        raise InputError(f"{path}: list file not found")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    stamps, files, lines = [], [], []
    for lineno, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        try:
            stamp = float(parts[0])
        except ValueError:
            stamp = float("nan")
        if len(parts) < 2 or not np.isfinite(stamp):
            raise InputError(f"{path}:{lineno}: expected 'timestamp path'")
        stamps.append(stamp)
        files.append(path.parent / parts[1])
        lines.append(lineno)
    if not stamps:
        raise InputError(f"{path}: lists no images")
    order = np.argsort(stamps, kind="stable")
    for a, b in zip(order[:-1], order[1:]):
        if f"{stamps[a]:.6f}" == f"{stamps[b]:.6f}":
            first, second = sorted((lines[a], lines[b]))
            raise InputError(f"{path}:{first} and line {second}: the same timestamp {stamps[a]:.6f} (to the "
                             "microsecond); every frame needs its own")
    return np.asarray(stamps, np.float64)[order], [files[i] for i in order]


def intrinsics_json(intrinsics: Intrinsics) -> str:
    """The text of an ``intrinsics.json`` that :func:`read_intrinsics_json` reads back."""
    k = intrinsics
    return json.dumps({"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy, "width": k.width, "height": k.height,
                       "distortion": list(k.distortion)}, indent=1) + "\n"


def read_intrinsics_json(path: Path) -> Intrinsics:
    """Intrinsics from an ``intrinsics.json`` with keys fx fy cx cy width height [distortion]."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        return Intrinsics(float(data["fx"]), float(data["fy"]), float(data["cx"]), float(data["cy"]),
                          int(data["width"]), int(data["height"]),
                          distortion=tuple(float(d) for d in data.get("distortion", ())))
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    except InputError as exc:
        raise InputError(f"{path}: {str(exc).removeprefix('intrinsics: ')}") from None
    except (json.JSONDecodeError, KeyError, TypeError, ValueError, OverflowError) as exc:
        raise InputError(f"{path}: invalid intrinsics file ({type(exc).__name__}: {exc})") from None


def find_intrinsics(folder: Path, given: Intrinsics | None) -> Intrinsics:
    """The intrinsics to use for ``folder``: given, else intrinsics.json, else freiburg1|2|3 / fr1|2|3."""
    if given is not None:
        return given
    json_path = folder / "intrinsics.json"
    if json_path.is_file():
        return read_intrinsics_json(json_path)
    match = re.search(r"(?<![a-z])(?:freiburg|fr)([123])(?![0-9])", folder.resolve().name.lower())
    if match:
        return TUM_CAMERAS[f"freiburg{match.group(1)}"]
    raise InputError(f"{folder}: cannot tell the camera intrinsics; set camera.fx, camera.fy, camera.cx, "
                     f"camera.cy, camera.width and camera.height in the config (or --set camera.fx=...), "
                     f"or add an intrinsics.json")


def check_files_exist(files: list[Path]) -> None:
    """Raise InputError naming the first listed file that does not exist."""
    for f in files:
        if not f.is_file():
            raise InputError(f"{f}: listed image not found")


def open_tum_sequence(path: str | Path, intrinsics: Intrinsics | None = None, max_dt: float = 0.02,
                      depth_scale: float = 5000.0, stride: int = 1, max_frames: int | None = None,
                      scale: float = 1.0, gt_max_gap: float = 0.1,
                      gt_correction=None) -> Sequence:
    """Open a TUM-layout folder as a lazily loaded sequence.

    Colour and depth images are associated one-to-one by nearest timestamp within ``max_dt``
    (frames keep the rgb timestamp); rgb images left without a depth image are counted
    (``Sequence.rgb_without_depth``). Ground truth, when present, is interpolated at each rgb
    timestamp (linear in translation, slerp in rotation) from the two samples around it, if those
    are at most ``gt_max_gap`` seconds apart; other frames get no ground truth. Motion masks are
    matched to rgb timestamps within ``max_dt``.

    Args:
        path: the folder.
        intrinsics: camera of the images on disk; None to look it up (see module docstring).
        max_dt: rgb/depth/mask association tolerance in seconds.
        depth_scale: depth image units per metre.
        stride, max_frames, scale: passed to :class:`Sequence`.
        gt_max_gap: largest gap in seconds between ground-truth samples to interpolate across.
        gt_correction: optional function mapping [N, 4, 4] raw ground-truth poses to camera-to-world
            poses (the Bonn dataset needs one), applied before interpolation.

    Raises:
        InputError: missing folder, list or image; unreadable first image; size mismatch with the
            intrinsics; no rgb/depth pair within ``max_dt``.
    """
    folder = Path(path)
    if not folder.is_dir():
        raise InputError(f"{folder}: data folder not found")
    rgb_t, rgb_files = read_file_list(folder / "rgb.txt")
    depth_t, depth_files = read_file_list(folder / "depth.txt")
    ia, ib = associate_timestamps(rgb_t, depth_t, max_dt)
    if len(ia) == 0:
        raise InputError(f"{folder / 'depth.txt'}: no depth timestamp within {max_dt} s of any rgb timestamp")
    unpaired = len(rgb_t) - len(ia)
    rgb_t = rgb_t[ia]
    rgb_files = [rgb_files[i] for i in ia]
    depth_files = [depth_files[j] for j in ib]
    check_files_exist(rgb_files)
    check_files_exist(depth_files)

    masks: list[Path | None] = [None] * len(rgb_t)
    mask_list = folder / "masks.txt"
    if mask_list.is_file():
        mask_t, mask_files = read_file_list(mask_list)
        im, jm = associate_timestamps(rgb_t, mask_t, max_dt)
        check_files_exist([mask_files[j] for j in jm])
        for i, j in zip(im, jm):
            masks[i] = mask_files[j]

    gt: list[np.ndarray | None] = [None] * len(rgb_t)
    gt_file = folder / "groundtruth.txt"
    if gt_file.is_file():
        gt_t, gt_T = read_tum_trajectory(gt_file)
        if gt_correction is not None:
            gt_T = gt_correction(gt_T)
        T, valid = interpolate_poses(rgb_t, gt_t, gt_T, max_gap=gt_max_gap)
        gt = [T[k] if valid[k] else None for k in range(len(rgb_t))]

    camera = find_intrinsics(folder, intrinsics)
    first = read_rgb(rgb_files[0])
    if first.shape[:2] != (camera.height, camera.width):
        raise InputError(f"{rgb_files[0]}: image is {first.shape[1]}x{first.shape[0]} but the camera "
                         f"intrinsics are for {camera.width}x{camera.height}")
    records = [FrameRecord(float(t), rf, df, mf, g)
               for t, rf, df, mf, g in zip(rgb_t, rgb_files, depth_files, masks, gt)]
    return Sequence(folder.resolve().name, camera, records, depth_scale=depth_scale, stride=stride,
                    max_frames=max_frames, scale=scale, rgb_without_depth=unpaired)
