"""The bundle adjustment stage: the keyframe graph of a run and the adjustments over it.

With ``dba.enabled``, every new keyframe joins the graph and its window is adjusted
(``adjust.py``); after the last frame a final pass adjusts every keyframe. Each adjustment returns
the world-frame motion of every keyframe, which the pipeline applies to every stage that holds
poses or Gaussians anchored to keyframes.
"""

import statistics

from torch import Tensor

from d2gslam_warp.config import BundleConfig
from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.tracking.adjust import Adjustment, BundleAdjuster
from d2gslam_warp.tracking.dba import SolveReport


class BundleAdjustmentStage:
    """Local and final dense bundle adjustment of the keyframes; ``cfg``: the ``dba`` settings."""

    def __init__(self, cfg: BundleConfig):
        self._cfg = cfg
        self._adjuster: BundleAdjuster | None = None
        self._windows: list[SolveReport] = []
        """The solver's report of every keyframe window that had something to adjust, in order."""

    def add_keyframe(self, rgb: Tensor, depth: Tensor, static_pixels: Tensor | None, intrinsics: Intrinsics,
                     T_wc: Tensor) -> Adjustment | None:
        """Join the newest keyframe to the graph and adjust its window (None when off).

        Args:
            rgb: [H, W, 3] float32 colours in [0, 1]; depth: [H, W] float32 metres.
            static_pixels: [H, W] bool its static pixels (None: all).
            intrinsics: the camera of the images.
            T_wc: [K, 4, 4] camera-to-world poses of every keyframe, this one last.
        """
        if not self._cfg.enabled:
            return None
        if self._adjuster is None:
            self._adjuster = BundleAdjuster(self._cfg, intrinsics)
        self._adjuster.add_keyframe(rgb, depth, static_pixels, T_wc)
        adjustment = self._adjuster.local(T_wc)
        if adjustment.report is not None:
            self._windows.append(adjustment.report)
        return adjustment

    def final(self, T_wc: Tensor) -> Adjustment | None:
        """The final pass over every keyframe, ``T_wc`` [K, 4, 4] (None when off or no keyframe
        was added)."""
        if self._adjuster is None or not self._cfg.final_iterations:
            return None
        return self._adjuster.final(T_wc)

    def summary(self, final: Adjustment | None, final_ms: float) -> dict:
        """What bundle adjustment did over the run (``metrics.json``): windows, edges, the final pass."""
        reductions = [1.0 - r.final_cost / r.initial_cost for r in self._windows if r.initial_cost > 0]
        out = {"enabled": self._cfg.enabled, "windows": len(self._windows),
               "edges": len(self._adjuster.graph.edges) if self._adjuster is not None else 0,
               "window_cost_reduction_median": statistics.median(reductions) if reductions else None}
        if final is not None and final.report is not None:
            r = final.report
            out["final"] = {"keyframes": final.nodes, "edges": final.edges, "iterations": r.iterations,
                            "accepted": r.accepted, "initial_cost": r.initial_cost, "final_cost": r.final_cost,
                            "pixels": r.pixels, "ms": final_ms}
        return out

    def state_dict(self) -> dict:
        adjuster = self._adjuster
        return {"windows": [vars(r).copy() for r in self._windows],
                "intrinsics": None if adjuster is None else vars(adjuster.intrinsics).copy(),
                "adjuster": None if adjuster is None else adjuster.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self._windows = [SolveReport(**r) for r in state["windows"]]
        self._adjuster = None
        if state["adjuster"] is not None:
            self._adjuster = BundleAdjuster(self._cfg, Intrinsics(**state["intrinsics"]))
            self._adjuster.load_state_dict(state["adjuster"])
