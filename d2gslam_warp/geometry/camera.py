"""Pinhole camera: its intrinsics, projection of camera-frame points, back-projection of depth maps.

Camera frame: x right, y down, z forward, metres. Pixels are (u, v) = (column, row) with pixel
centres at integer coordinates. ``K`` is the 3x3 intrinsic matrix ``[[fx, s, cx], [0, fy, cy],
[0, 0, 1]]`` in pixels (the skew ``s`` is usually 0).
"""

import math
from dataclasses import dataclass, replace

import numpy as np
import torch
from torch import Tensor

from d2gslam_warp.errors import InputError


@dataclass(frozen=True)
class Intrinsics:
    """The one record of a pinhole camera: intrinsics in pixels, image size, near plane.

    Attributes:
        fx, fy: focal lengths, pixels (> 0).
        cx, cy: principal point, pixels, pixel centres at integer coordinates.
        width, height: image size, pixels (> 0).
        near: near plane, metres (> 0); the renderer culls Gaussians whose camera depth is below it.
        distortion: OpenCV coefficients (k1, k2, p1, p2, k3) of the original images, or empty;
            readers report them, they do not undistort.

    Raises:
        InputError: a non-finite value, or a non-positive focal length, image size or near plane.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    near: float = 0.01
    distortion: tuple[float, ...] = ()

    def __post_init__(self):
        values = {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy, "near": self.near}
        values.update({f"distortion[{i}]": d for i, d in enumerate(self.distortion)})
        for name, value in values.items():
            if not math.isfinite(value):
                raise InputError(f"intrinsics: {name} must be a finite number, got {value}")
        if not (self.fx > 0 and self.fy > 0):
            raise InputError(f"intrinsics: fx and fy must be positive, got fx={self.fx} fy={self.fy}")
        if not (self.width > 0 and self.height > 0):
            raise InputError(f"intrinsics: width and height must be positive, got {self.width}x{self.height}")
        if not self.near > 0:
            raise InputError(f"intrinsics: near must be positive, got near={self.near}")

    @property
    def K(self) -> np.ndarray:
        """[3, 3] float64 camera matrix, pixels."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def resized(self, width: int, height: int) -> "Intrinsics":
        """Intrinsics of the same camera after resizing its images to ``width`` x ``height``.

        With pixel centres at integer coordinates, a pixel edge at -0.5 stays at -0.5, so
        ``cx' = (cx + 0.5) * sx - 0.5`` with ``sx = width / self.width`` (likewise for y).
        """
        sx, sy = width / self.width, height / self.height
        return replace(self, fx=self.fx * sx, fy=self.fy * sy, cx=(self.cx + 0.5) * sx - 0.5,
                       cy=(self.cy + 0.5) * sy - 0.5, width=width, height=height)

    def cropped(self, x0: int, y0: int, width: int, height: int) -> "Intrinsics":
        """Intrinsics of the ``width`` x ``height`` window of the image whose top-left pixel is
        (``x0``, ``y0``) (column, row): the same rays, the principal point moved by the offset."""
        return replace(self, cx=self.cx - x0, cy=self.cy - y0, width=width, height=height)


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
    return _scaled_rays(depth, K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1])


def back_project(depth: Tensor, intrinsics: Intrinsics) -> Tensor:
    """[H, W, 3] camera-frame points of every pixel of ``depth`` [H, W] (metres; zero where it is 0),
    the intrinsics taken as numbers (no host-to-device copy: nothing waits for the device)."""
    return _scaled_rays(depth, intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy, 0.0)


def _scaled_rays(depth: Tensor, fx, fy, cx, cy, skew) -> Tensor:
    """``depth * K^-1 (u, v, 1)`` of every pixel for the upper-triangular ``K`` of these entries
    (numbers, or 0-d tensors on ``depth``'s device)."""
    H, W = depth.shape
    u, v = pixel_grid(H, W, depth.dtype, depth.device).unbind(-1)
    y = (v - cy) / fy
    x = (u - cx - skew * y) / fx
    return torch.stack([x * depth, y * depth, depth], dim=-1)
