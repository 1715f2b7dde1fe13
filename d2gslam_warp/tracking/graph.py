"""The keyframe graph of dense bundle adjustment: which keyframes are joined, and their correspondences.

Nodes are the run's keyframes, in order. A new keyframe is joined to the keyframes of its local
window (``dba.window`` - 1 before it) and to up to ``dba.long_edges`` older ones, when their views
overlap: the share of the new keyframe's sampled pixels with depth that, moved by the current
poses, land inside the other image in front of its camera must reach ``dba.min_overlap``. A
joined pair gets both directed edges, built from one pair of DIS flows (``tracking/flow.py``), and
an edge is kept only if at least ``min_overlap`` of its samples pass the flow checks. The
correspondences depend on the images and the masks, not on the poses, so each edge is computed
once, when its newer keyframe arrives, and reused by every later adjustment.
"""

from dataclasses import fields

import numpy as np
import torch

from d2gslam_warp.config import BundleConfig
from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.tracking.dba import Correspondences
from d2gslam_warp.tracking.flow import EdgePixels, edge_pixels, grey, grid, pair_flows, widen


class KeyframeGraph:
    """Host-side images of the keyframes and the edges between them."""

    def __init__(self, cfg: BundleConfig, intrinsics: Intrinsics, stride: int, flow_scale: float):
        """``stride``: sampling step at this resolution, pixels; ``flow_scale``: factor from 640x480
        pixels to this resolution for the flow thresholds and the mask margin."""
        self.cfg = cfg
        self.intrinsics = intrinsics
        self.stride = stride
        self.max_fb_error = cfg.max_fb_error * flow_scale
        self.fb_scale = cfg.fb_scale * flow_scale
        self.mask_margin = round(cfg.mask_margin * flow_scale)
        self.grey: list[np.ndarray] = []
        self.depth: list[np.ndarray] = []
        self.moving: list[np.ndarray | None] = []
        self.edges: dict[tuple[int, int], EdgePixels] = {}

    def __len__(self) -> int:
        return len(self.grey)

    def add(self, rgb: np.ndarray, depth: np.ndarray, moving: np.ndarray | None, T_wc: np.ndarray) -> list[int]:
        """Add the newest keyframe and join it to the earlier ones it overlaps; returns those.

        Args:
            rgb: [H, W, 3] uint8 colour image.
            depth: [H, W] float32 metres, 0 where invalid.
            moving: [H, W] bool moving content, or None; its pixels and those within the mask
                margin of them are left out.
            T_wc: [K + 1, 4, 4] float64 camera-to-world poses of every keyframe, this one last.
        """
        self.grey.append(grey(rgb))
        self.depth.append(depth)
        self.moving.append(widen(moving, self.mask_margin))
        new = len(self.grey) - 1
        m = self.cfg.min_overlap
        local = [k for k in range(max(0, new - self.cfg.window + 1), new) if self.overlap(new, k, T_wc) >= m]
        older: list[int] = []
        for k in range(new - self.cfg.window, -1, -1):
            if len(older) == self.cfg.long_edges:
                break
            if self.overlap(new, k, T_wc) >= m:
                older.append(k)
        return [k for k in local + older if self.join(k, new)]

    def overlap(self, i: int, j: int, T_wc: np.ndarray) -> float:
        """Share of keyframe ``i``'s samples with depth that project inside keyframe ``j`` in front
        of its camera, with the poses ``T_wc`` [K, 4, 4]."""
        k = self.intrinsics
        v, u = grid(k.height, k.width, self.stride)
        z = self.depth[i][v, u]
        has = z > 0
        if not has.any():
            return 0.0
        x = np.stack([(u[has] - k.cx) / k.fx * z[has], (v[has] - k.cy) / k.fy * z[has], z[has], np.ones(has.sum())])
        xj = (np.linalg.inv(T_wc[j]) @ T_wc[i] @ x)[:3]
        front = xj[2] > 1e-3
        px = k.fx * xj[0, front] / xj[2, front] + k.cx
        py = k.fy * xj[1, front] / xj[2, front] + k.cy
        inside = (px >= 0) & (px <= k.width - 1) & (py >= 0) & (py <= k.height - 1)
        return float(inside.sum()) / float(has.sum())

    def join(self, i: int, j: int) -> bool:
        """Compute the edges ``i -> j`` and ``j -> i``; keep those with enough correspondences.
        Returns whether any was kept."""
        forward, backward = pair_flows(self.grey[i], self.grey[j], self.cfg.flow_preset)
        samples = len(grid(*self.depth[i].shape, self.stride)[0])
        kept = False
        for a, b, fwd, bwd in ((i, j, forward, backward), (j, i, backward, forward)):
            pixels = edge_pixels(fwd, bwd, self.depth[a], self.moving[a], self.moving[b], self.stride,
                                 self.max_fb_error, self.fb_scale)
            if len(pixels.depth) >= self.cfg.min_overlap * samples and len(pixels.depth):
                self.edges[(a, b)] = pixels
                kept = True
        return kept

    def correspondences(self, nodes: list[int], device: torch.device) -> tuple[Correspondences, list[tuple[int, int]]]:
        """The edges among ``nodes`` (keyframe indices) as :class:`Correspondences` whose ``src`` and
        ``dst`` index into ``nodes``, and the keyframe pairs of those edges."""
        where = {k: n for n, k in enumerate(nodes)}
        pairs = [e for e in self.edges if e[0] in where and e[1] in where]
        parts = [self.edges[e] for e in pairs]
        counts = [len(p.depth) for p in parts]
        cat = (lambda name, tail: torch.from_numpy(np.concatenate([getattr(p, name) for p in parts]) if parts
                                                   else np.zeros((0, *tail), np.float32)).to(device))
        corr = Correspondences(
            src=torch.tensor([where[e[0]] for e in pairs], dtype=torch.int64, device=device),
            dst=torch.tensor([where[e[1]] for e in pairs], dtype=torch.int64, device=device),
            offsets=torch.tensor(np.concatenate([[0], np.cumsum(counts)]).astype(np.int32), device=device),
            pixels=cat("pixels", (2,)), depth=cat("depth", ()), target=cat("target", (2,)),
            confidence=cat("confidence", ()))
        return corr, pairs

    def state_dict(self) -> dict:
        """The keyframes' images and the edges, as tensors (the settings come from the config)."""
        def tensor(a: np.ndarray | None) -> torch.Tensor | None:
            return None if a is None else torch.from_numpy(a)

        return {"grey": [tensor(a) for a in self.grey], "depth": [tensor(a) for a in self.depth],
                "moving": [tensor(a) for a in self.moving],
                "edges": [[i, j, {f.name: tensor(getattr(e, f.name)) for f in fields(e)}]
                          for (i, j), e in self.edges.items()]}

    def load_state_dict(self, state: dict) -> None:
        def array(t: torch.Tensor | None) -> np.ndarray | None:
            return None if t is None else t.numpy()

        self.grey = [array(t) for t in state["grey"]]
        self.depth = [array(t) for t in state["depth"]]
        self.moving = [array(t) for t in state["moving"]]
        self.edges = {(i, j): EdgePixels(**{name: array(t) for name, t in e.items()}) for i, j, e in state["edges"]}
