"""TUM trajectory files: one pose per line, ``timestamp tx ty tz qx qy qz qw``.

The pose on each line is camera-to-world (``T_wc``): the translation is the camera centre in world
coordinates and the quaternion (x, y, z, w order in the file) rotates camera axes into world axes.
Lines that are empty or start with ``#`` are comments.
"""

import os
from pathlib import Path

import numpy as np
import torch

from d2gslam_warp.errors import InputError
from d2gslam_warp.geometry.rotation import matrix_to_quat, quat_to_matrix
from d2gslam_warp.io.atomic import replaced_atomically


def poses_from_tum_rows(rows: np.ndarray) -> np.ndarray:
    """Camera-to-world matrices from TUM rows.

    Args:
        rows: [N, 7] float64 ``tx ty tz qx qy qz qw``.

    Returns:
        [N, 4, 4] float64 ``T_wc``.
    """
    q_wxyz = torch.from_numpy(np.ascontiguousarray(rows[:, [6, 3, 4, 5]], dtype=np.float64))
    T = np.tile(np.eye(4), (len(rows), 1, 1))
    T[:, :3, :3] = quat_to_matrix(q_wxyz).numpy()
    T[:, :3, 3] = rows[:, :3]
    return T


def tum_rows_from_poses(T_wc: np.ndarray) -> np.ndarray:
    """TUM rows of camera-to-world matrices.

    Args:
        T_wc: [N, 4, 4] camera-to-world matrices.

    Returns:
        [N, 7] float64 ``tx ty tz qx qy qz qw`` (qw >= 0).
    """
    T_wc = np.asarray(T_wc, dtype=np.float64)
    q = matrix_to_quat(torch.from_numpy(np.ascontiguousarray(T_wc[:, :3, :3]))).numpy()
    return np.concatenate([T_wc[:, :3, 3], q[:, [1, 2, 3, 0]]], axis=1)


def read_tum_trajectory(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM trajectory file.

    Args:
        path: the file.

    Returns:
        ``(timestamps, T_wc)``: [N] float64 seconds in increasing order and [N, 4, 4] float64
        camera-to-world poses.

    Raises:
        InputError: the file is missing or not UTF-8, a line does not have 8 finite numbers, a
            quaternion is zero, or the file holds no pose.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: trajectory file not found")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    values = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.replace(",", " ").split()
        try:
            row = [float(p) for p in parts]
        except ValueError:
            row = []
        if len(row) != 8 or not np.all(np.isfinite(row)):
            raise InputError(f"{path}:{lineno}: expected 'timestamp tx ty tz qx qy qz qw'")
        if np.linalg.norm(row[4:]) < 1e-9:
            raise InputError(f"{path}:{lineno}: zero quaternion")
        values.append(row)
    if not values:
        raise InputError(f"{path}: no poses in trajectory file")
    data = np.asarray(values, dtype=np.float64)
    order = np.argsort(data[:, 0], kind="stable")
    data = data[order]
    return data[:, 0], poses_from_tum_rows(data[:, 1:])


def format_tum_trajectory(timestamps: np.ndarray, T_wc: np.ndarray) -> str:
    """TUM text of a trajectory, one line per pose, timestamps with 6 decimals."""
    rows = tum_rows_from_poses(T_wc)
    lines = [f"{t:.6f} " + " ".join(f"{v:.9f}" for v in row) for t, row in zip(timestamps, rows)]
    return "\n".join(lines) + "\n"


def write_tum_trajectory(path: str | os.PathLike, timestamps: np.ndarray, T_wc: np.ndarray,
                         header: str | None = None) -> None:
    """Write a TUM trajectory file atomically (a partial file never replaces a complete one).

    Args:
        path: destination file.
        timestamps: [N] seconds.
        T_wc: [N, 4, 4] camera-to-world poses.
        header: optional comment written as ``# header`` on the first line.

    A pose with a non-finite entry (a lost frame) is left out, and a comment line names how many
    and the first one's timestamp: the file never holds ``nan`` or ``inf``.
    """
    timestamps = np.asarray(timestamps, dtype=np.float64)
    T_wc = np.asarray(T_wc, dtype=np.float64)
    if T_wc.ndim != 3 or T_wc.shape[1:] != (4, 4) or len(T_wc) != len(timestamps):
        raise ValueError(f"expected [N] timestamps and [N, 4, 4] poses, got {timestamps.shape}, {T_wc.shape}")
    finite = np.isfinite(T_wc).all(axis=(1, 2)) & np.isfinite(timestamps)
    text = format_tum_trajectory(timestamps[finite], T_wc[finite]) if finite.any() else ""
    if not finite.all():
        lost = timestamps[~finite]
        text = (f"# {len(lost)} frames without a finite pose left out, the first at {lost[0]:.6f}\n") + text
    if header:
        text = f"# {header}\n" + text
    write_text_atomic(path, text)


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and a rename."""
    with replaced_atomically(path) as tmp:
        tmp.write_text(text)
