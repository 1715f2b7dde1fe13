"""When and over which keyframes dense bundle adjustment runs, and what it returns to the pipeline.

After each new keyframe, a local adjustment: the last ``dba.window`` keyframes and the older ones
the new keyframe was joined to (``tracking/graph.py``), the oldest of the window and the older
ones held fixed. At the end of the run, a final pass over every keyframe and every edge, the first
keyframe held fixed. Each adjustment returns the world-frame motion of every keyframe,
``T_wc_new @ inverse(T_wc_old)``; the pipeline moves with it the keyframes, the frames that
follow each keyframe and the static Gaussians it anchors (``pipeline.py``).
"""

from dataclasses import dataclass

import torch
from torch import Tensor

from d2gslam_warp.config import BundleConfig
from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.geometry.se3 import se3_inverse
from d2gslam_warp.resolution import length_at_resolution, scale_to_resolution
from d2gslam_warp.tracking.dba import SolveReport, bundle_adjust
from d2gslam_warp.tracking.graph import KeyframeGraph


@dataclass
class Adjustment:
    """Outcome of one bundle adjustment.

    Attributes:
        motion: [K, 4, 4] float32 world-frame motion of each keyframe (identity where it stayed).
        nodes: keyframes in the adjustment; edges: directed edges among them.
        report: the solver's report (None: nothing to adjust).
    """

    motion: Tensor
    nodes: int
    edges: int
    report: SolveReport | None


class BundleAdjuster:
    """The keyframe graph of a run and the adjustments over it."""

    def __init__(self, cfg: BundleConfig, intrinsics: Intrinsics):
        w, h = intrinsics.width, intrinsics.height
        self.cfg = cfg
        self.intrinsics = intrinsics
        self.graph = KeyframeGraph(cfg, intrinsics, max(1, length_at_resolution(cfg.stride, w, h)),
                                   scale_to_resolution(w, h))
        self.robust_scale = cfg.robust_scale * scale_to_resolution(w, h)
        self.joined: list[int] = []

    def add_keyframe(self, rgb: Tensor, depth: Tensor, static_pixels: Tensor | None, T_wc: Tensor) -> None:
        """Add the newest keyframe to the graph.

        Args:
            rgb: [H, W, 3] float32 colours in [0, 1]; depth: [H, W] float32 metres.
            static_pixels: [H, W] bool its static pixels (None: all).
            T_wc: [K, 4, 4] camera-to-world poses of every keyframe, this one last.
        """
        image = (rgb.detach() * 255.0).round().clamp(0, 255).to(torch.uint8).cpu().numpy()
        moving = None if static_pixels is None else (~static_pixels).cpu().numpy()
        self.joined = self.graph.add(image, depth.cpu().numpy(), moving, T_wc.detach().double().cpu().numpy())

    def local(self, T_wc: Tensor) -> Adjustment:
        """Adjust the newest keyframe's window (module docstring); ``T_wc`` [K, 4, 4]."""
        k = T_wc.shape[0]
        window = list(range(max(0, k - self.cfg.window), k))
        nodes = sorted(set(window) | set(self.joined))
        fixed = [n <= window[0] for n in nodes]
        return self.adjust(T_wc, nodes, fixed, self.cfg.iterations)

    def final(self, T_wc: Tensor) -> Adjustment:
        """Adjust every keyframe over every edge, the first held fixed; ``T_wc`` [K, 4, 4]."""
        k = T_wc.shape[0]
        return self.adjust(T_wc, list(range(k)), [n == 0 for n in range(k)], self.cfg.final_iterations)

    def adjust(self, T_wc: Tensor, nodes: list[int], fixed: list[bool], iterations: int) -> Adjustment:
        """Bundle-adjust ``nodes`` (keyframe indices) with ``fixed`` ones held in place."""
        motion = torch.eye(4, device=T_wc.device).repeat(T_wc.shape[0], 1, 1)
        corr, pairs = self.graph.correspondences(nodes, T_wc.device)
        if not pairs or iterations == 0 or all(fixed):
            return Adjustment(motion, len(nodes), len(pairs), None)
        index = torch.tensor(nodes, device=T_wc.device)
        before = T_wc[index].float()
        after, report = bundle_adjust(before, torch.tensor(fixed, device=T_wc.device), corr, self.intrinsics,
                                      iterations, self.robust_scale)
        motion[index] = after @ se3_inverse(before)
        return Adjustment(motion, len(nodes), len(pairs), report)

    def state_dict(self) -> dict:
        return {"graph": self.graph.state_dict(), "joined": list(self.joined)}

    def load_state_dict(self, state: dict) -> None:
        self.graph.load_state_dict(state["graph"])
        self.joined = list(state["joined"])
