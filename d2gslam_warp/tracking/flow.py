"""Correspondences between two keyframes from dense optical flow, for dense bundle adjustment.

DROID-SLAM's learned flow is not available; OpenCV's DIS flow (``cv2.DISOpticalFlow``) on the
grey images stands in for it. Flow is computed both ways and checked for forward-backward
consistency: a pixel ``p`` of keyframe ``i`` lands at ``q = p + f_ij(p)`` in keyframe ``j``, and
``f_ji(q)`` should bring it back, so ``e = |f_ij(p) + f_ji(q)|`` (pixels) measures how far the two
flows disagree. The correspondences are sampled on a grid one pixel in ``stride`` each way (the
pixel at the centre of each ``stride`` x ``stride`` block, 1/8 of the resolution as in
DROID-SLAM by default) and kept where ``i`` has depth, ``q`` lies inside ``j``, ``e`` is below
``max_fb_error`` and neither end is on moving content (masks widened by ``dba.mask_margin``); their confidence is ``1 / (1 + (e /
fb_scale)^2)``.
"""

from dataclasses import dataclass

import cv2
import numpy as np

PRESETS = {"ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST, "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
           "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM}
"""DIS presets by name (``dba.flow_preset``)."""


@dataclass
class EdgePixels:
    """Correspondences of one edge ``i -> j`` (numpy, host side).

    Attributes:
        pixels: [P, 2] float32 pixel (u, v) in keyframe ``i``, full-resolution pixels.
        depth: [P] float32 its depth in ``i``, metres.
        target: [P, 2] float32 where flow puts it in ``j``, pixels.
        confidence: [P] float32 forward-backward confidence in (0, 1].
    """

    pixels: np.ndarray
    depth: np.ndarray
    target: np.ndarray
    confidence: np.ndarray


def grey(rgb: np.ndarray) -> np.ndarray:
    """[H, W] uint8 grey image of an [H, W, 3] uint8 RGB image."""
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)


def dis_flow(src: np.ndarray, dst: np.ndarray, preset: str) -> np.ndarray:
    """[H, W, 2] float32 flow from grey ``src`` to grey ``dst`` [H, W] uint8: ``src`` pixel ``p``
    moves to ``p + flow[p]`` (x, y), pixels."""
    dis = cv2.DISOpticalFlow_create(PRESETS[preset])
    return dis.calc(src, dst, None)


def grid(height: int, width: int, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """Row and column [M] int64 of the centre pixel of every ``stride`` x ``stride`` block."""
    rows = np.arange(stride // 2, height, stride)
    cols = np.arange(stride // 2, width, stride)
    v, u = np.meshgrid(rows, cols, indexing="ij")
    return v.ravel(), u.ravel()


def widen(mask: np.ndarray | None, margin: int) -> np.ndarray | None:
    """[H, W] bool: the pixels within ``margin`` pixels (Euclidean) of a pixel of ``mask``; None
    for None."""
    if mask is None or margin <= 0:
        return mask
    d = np.arange(-margin, margin + 1)
    disc = (np.hypot(d[:, None], d[None, :]) <= margin).astype(np.uint8)
    return cv2.dilate(mask.astype(np.uint8), disc) > 0


def pair_flows(grey_i: np.ndarray, grey_j: np.ndarray, preset: str) -> tuple[np.ndarray, np.ndarray]:
    """Flows ``i -> j`` and ``j -> i`` (:func:`dis_flow`) of two grey images [H, W] uint8; both
    directed edges of the pair are built from them (:func:`edge_pixels`)."""
    return dis_flow(grey_i, grey_j, preset), dis_flow(grey_j, grey_i, preset)


def edge_pixels(forward: np.ndarray, backward: np.ndarray, depth_i: np.ndarray, moving_i: np.ndarray | None,
                moving_j: np.ndarray | None, stride: int, max_fb_error: float, fb_scale: float) -> EdgePixels:
    """The correspondences of edge ``i -> j`` (module docstring).

    Args:
        forward, backward: [H, W, 2] float32 flows ``i -> j`` and ``j -> i`` (:func:`pair_flows`).
        depth_i: [H, W] float32 depth of ``i``, metres, 0 where invalid.
        moving_i, moving_j: [H, W] bool motion masks (None: nothing moves).
        stride: sampling step, pixels.
        max_fb_error, fb_scale: forward-backward limit and confidence scale, pixels.
    """
    h, w = depth_i.shape
    v, u = grid(h, w, stride)
    f = forward[v, u]
    q = np.stack([u + f[:, 0], v + f[:, 1]], axis=1).astype(np.float32)
    back = cv2.remap(backward, q[:, 0].reshape(1, -1), q[:, 1].reshape(1, -1), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE)[0]
    error = np.linalg.norm(f + back, axis=1)
    depth = depth_i[v, u]
    keep = (depth > 0) & (error < max_fb_error)
    keep &= (q[:, 0] >= 0) & (q[:, 0] <= w - 1) & (q[:, 1] >= 0) & (q[:, 1] <= h - 1)
    if moving_i is not None:
        keep &= ~moving_i[v, u]
    if moving_j is not None:
        qi = np.clip(np.rint(q).astype(np.int64), 0, [w - 1, h - 1])
        keep &= ~moving_j[qi[:, 1], qi[:, 0]]
    pixels = np.stack([u, v], axis=1).astype(np.float32)
    confidence = (1.0 / (1.0 + (error / fb_scale) ** 2)).astype(np.float32)
    return EdgePixels(pixels[keep], depth[keep].astype(np.float32), q[keep], confidence[keep])
