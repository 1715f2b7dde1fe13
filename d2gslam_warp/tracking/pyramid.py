"""Image pyramids for coarse-to-fine alignment (``tracking/gauss_newton.py``): the frame tracked
(``Reference``), the image it is compared with (``Moving``) and the depth image of the geometric
residuals (``Surface``).

Each level halves the one below: intensities are 2x2 means; a depth is the mean of the valid
depths of its 2x2 block, or none (0) when they spread by more than ``DEPTH_SPREAD`` of their mean
(a depth edge); a pixel is usable only where all four below it are. An odd row or column is
dropped first, so the level's intrinsics are those of the image resized by one half
(``Intrinsics.resized``), pixel centres at integer coordinates.
"""

from dataclasses import dataclass

import torch
from torch import Tensor

from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.kernels import depth_levels
from d2gslam_warp.warp_interop import launch, pinhole_camera

DEPTH_SPREAD = 0.05
"""A coarse depth is left out where its four depths spread by more than this share of their mean."""
NORMAL_SPREAD = 0.05
"""A normal is left out where a neighbour's depth differs from the pixel's by more than this share."""


@dataclass
class Reference:
    """One level of the image aligned to: what the current frame is compared with.

    Attributes:
        intensity: [h, w] float32 in [0, 1].
        depth: [h, w] float32 metres, 0 where the pixel takes no part.
        intrinsics: the level's camera.
    """

    intensity: Tensor
    depth: Tensor
    intrinsics: Intrinsics


@dataclass
class Moving:
    """One level of the image the reference is compared with, sampled where its pixels land.

    Attributes:
        intensity: [h, w] float32 in [0, 1].
        usable: [h, w] int32 1 where a pixel may take part.
        intrinsics: the level's camera.
    """

    intensity: Tensor
    usable: Tensor
    intrinsics: Intrinsics


@dataclass
class Surface:
    """One level of the depth image the geometric residuals are taken against.

    Attributes:
        points: [h, w, 3] float32 back-projected points, its camera frame, metres (z 0: none).
        normals: [h, w, 3] float32 unit normals facing the camera (zero: none, or not usable).
        intrinsics: the level's camera.
    """

    points: Tensor
    normals: Tensor
    intrinsics: Intrinsics


def intensity_of(rgb: Tensor) -> Tensor:
    """[H, W] float32 mean of the three channels of ``rgb`` [H, W, 3] in [0, 1]."""
    return rgb.mean(dim=-1)


def level_sizes(width: int, height: int, levels: int, min_width: int) -> list[tuple[int, int]]:
    """Sizes (w, h) of up to ``levels`` levels, finest first, each half the one before, none narrower
    than ``min_width`` pixels (the finest is always kept)."""
    sizes = [(width, height)]
    while len(sizes) < levels and sizes[-1][0] // 2 >= min_width and sizes[-1][1] // 2 >= 2:
        sizes.append((sizes[-1][0] // 2, sizes[-1][1] // 2))
    return sizes


def _blocks(image: Tensor, w: int, h: int) -> Tensor:
    """[h, w, 4] the 2x2 blocks of ``image`` [>= 2h, >= 2w] (extra rows and columns dropped)."""
    image = image[: 2 * h, : 2 * w]
    return image.reshape(h, 2, w, 2).permute(0, 2, 1, 3).reshape(h, w, 4)


def halve_intensity(image: Tensor, w: int, h: int) -> Tensor:
    """[h, w] 2x2 means of ``image`` [H, W]."""
    return _blocks(image, w, h).mean(dim=-1)


def halve_depth(depth: Tensor, w: int, h: int) -> Tensor:
    """[h, w] masked 2x2 means of ``depth`` [H, W] metres (module docstring); one Warp launch
    (``kernels/depth_levels.py``)."""
    halved = torch.empty((h, w), dtype=torch.float32, device=depth.device)
    launch(depth_levels.halve_depth_kernel, (h, w), depth.device, depth=depth.contiguous(), spread=DEPTH_SPREAD,
           halved=halved)
    return halved


def halve_usable(usable: Tensor, w: int, h: int) -> Tensor:
    """[h, w] bool: all four pixels below usable; ``usable`` [H, W] bool."""
    return _blocks(usable, w, h).all(dim=-1)


def points_and_normals(depth: Tensor, camera: Intrinsics) -> tuple[Tensor, Tensor]:
    """[h, w, 3] camera-frame points of ``depth`` [h, w] (metres, 0 = none; zero there) and [h, w, 3]
    their unit normals from central differences, facing the camera; zero on the border, without
    depth, or across a depth edge (``NORMAL_SPREAD``). One Warp launch (``kernels/depth_levels.py``)."""
    points = torch.empty((*depth.shape, 3), dtype=torch.float32, device=depth.device)
    normals = torch.empty_like(points)
    launch(depth_levels.points_normals_kernel, depth.shape, depth.device, depth=depth.contiguous(),
           camera=pinhole_camera(camera), spread=NORMAL_SPREAD, points=points, normals=normals)
    return points, normals


def moving_pyramid(rgb: Tensor, usable: Tensor | None, intrinsics: Intrinsics,
                   sizes: list[tuple[int, int]]) -> list[Moving]:
    """The levels of an image to compare with at ``sizes`` (finest first, the first its own size);
    ``rgb`` [H, W, 3] float32 in [0, 1], ``usable`` [H, W] bool (None: all)."""
    intensity = intensity_of(rgb)
    usable = torch.ones(intensity.shape, dtype=torch.bool, device=rgb.device) if usable is None else usable
    levels = []
    for i, (w, h) in enumerate(sizes):
        if i:
            intensity, usable = halve_intensity(intensity, w, h), halve_usable(usable, w, h)
        levels.append(Moving(intensity.contiguous(), usable.to(torch.int32).contiguous(), intrinsics.resized(w, h)))
    return levels


def surface_pyramid(depth: Tensor, usable: Tensor | None, intrinsics: Intrinsics,
                    sizes: list[tuple[int, int]]) -> list[Surface]:
    """The levels of a depth image [H, W] metres (0: none) at ``sizes``, its pixels outside
    ``usable`` [H, W] bool (None: all) left out."""
    if usable is not None:
        depth = torch.where(usable, depth, torch.zeros_like(depth))
    levels = []
    for i, (w, h) in enumerate(sizes):
        if i:
            depth = halve_depth(depth, w, h)
        camera = intrinsics.resized(w, h)
        levels.append(Surface(*points_and_normals(depth, camera), camera))
    return levels


def reference_pyramid(rgb: Tensor, depth: Tensor, intrinsics: Intrinsics,
                      sizes: list[tuple[int, int]]) -> list[Reference]:
    """The levels of an image to align to at ``sizes`` (finest first); ``rgb`` [H, W, 3] in [0, 1],
    ``depth`` [H, W] metres with 0 on every pixel that takes no part."""
    intensity = intensity_of(rgb)
    levels = []
    for i, (w, h) in enumerate(sizes):
        if i:
            intensity, depth = halve_intensity(intensity, w, h), halve_depth(depth, w, h)
        levels.append(Reference(intensity.contiguous(), depth.contiguous(), intrinsics.resized(w, h)))
    return levels
