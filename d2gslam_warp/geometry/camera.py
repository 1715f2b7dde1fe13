"""Pinhole camera: projection of camera-frame points and back-projection of depth maps.

Camera frame: x right, y down, z forward, metres. Pixels are (u, v) = (column, row) with pixel
centres at integer coordinates. ``K`` is the 3x3 intrinsic matrix ``[[fx, s, cx], [0, fy, cy],
[0, 0, 1]]`` in pixels (the skew ``s`` is usually 0).
"""

import torch
from torch import Tensor


def project(points_c: Tensor, K: Tensor) -> tuple[Tensor, Tensor]:
    """Pinhole projection ``(u, v, 1) ~ K p``.

    Points with ``z <= 0`` are behind the camera: their ``uv`` is meaningless (and infinite at
    ``z == 0``), so callers select valid points with ``z > 0`` by indexing.

    Args:
        points_c: [..., 3] points in the camera frame, metres.
        K: [3, 3] intrinsics, pixels, same dtype as ``points_c``.

    Returns:
        ``(uv, z)``: [..., 2] pixel coordinates (u = column, v = row) and [...] depths in metres.
    """
    homogeneous = points_c @ K.transpose(0, 1)
    z = points_c[..., 2]
    return homogeneous[..., :2] / z[..., None], z


def pixel_grid(H: int, W: int, dtype: torch.dtype, device: torch.device | str) -> Tensor:
    """Coordinates of every pixel centre.

    Args:
        H: image height (rows).
        W: image width (columns).
        dtype: floating dtype of the result.
        device: device of the result.

    Returns:
        [H, W, 2] with ``grid[v, u] = (u, v)``, pixels.
    """
    v, u = torch.meshgrid(torch.arange(H, dtype=dtype, device=device),
                          torch.arange(W, dtype=dtype, device=device), indexing="ij")
    return torch.stack([u, v], dim=-1)


def backproject(depth: Tensor, K: Tensor) -> Tensor:
    """Camera-frame points of every pixel of a depth map: ``p = depth * K^-1 (u, v, 1)``.

    ``K`` must be upper triangular with ``K[2, 2] == 1`` (a pinhole intrinsic matrix).

    Pixels with depth 0 (missing measurements) map to the camera centre.

    Args:
        depth: [H, W] depth (z) in metres, floating dtype.
        K: [3, 3] intrinsics, pixels, same dtype as ``depth``.

    Returns:
        [H, W, 3] points in the camera frame, metres, with ``points[..., 2] == depth``.
    """
    H, W = depth.shape
    u, v = pixel_grid(H, W, depth.dtype, depth.device).unbind(-1)
    y = (v - K[1, 2]) / K[1, 1]
    x = (u - K[0, 2] - K[0, 1] * y) / K[0, 0]
    return torch.stack([x * depth, y * depth, depth], dim=-1)
