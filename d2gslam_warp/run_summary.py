"""The summaries of ``metrics.json`` built from the per-frame statistics and the settled masks."""

import statistics

from d2gslam_warp.eval.masks import mask_scores
from d2gslam_warp.io.mask_store import SettledMask
from d2gslam_warp.report import STAGES, FrameStats

MEMORY_SAMPLES = 50
"""Largest number of frames in the memory timeline of ``metrics.json``."""


class MaskTally:
    """Scores of the settled masks: against the ground truth where it shows a mover (in frame
    order of settling), and how many frames hold moving content."""

    def __init__(self):
        self.scores: list[dict[str, float]] = []
        self.frames_with_motion = 0

    def add(self, settled: list[SettledMask]) -> None:
        for s in settled:
            if s.truth is not None and s.truth.any():
                self.scores.append(mask_scores(s.mask, s.truth))
            self.frames_with_motion += bool(s.mask.any())

    def state_dict(self) -> dict:
        return {"scores": list(self.scores), "frames_with_motion": self.frames_with_motion}

    def load_state_dict(self, state: dict) -> None:
        self.scores = list(state["scores"])
        self.frames_with_motion = state["frames_with_motion"]


def mean_median(values: list[float]) -> dict:
    """``{"mean": ..., "median": ...}`` of ``values`` (zeros for none)."""
    return {"mean": statistics.fmean(values) if values else 0.0,
            "median": statistics.median(values) if values else 0.0}


def timing_summary(stats: list[FrameStats]) -> dict:
    """Per-stage wall times in milliseconds (mean and median over frames after the first; for each
    part of separation, over the frames it ran in)."""
    later = stats[1:] or stats
    out = {f"{stage}_ms": mean_median([s.stage_ms(stage) for s in later]) for stage in STAGES}
    windows = [s.stage_ms("dba") for s in later if s.keyframe]
    out["dba_ms_per_keyframe"] = mean_median(windows) | {"keyframes": len(windows)}
    dynamic = [s.stage_ms("dynamic") for s in later if s.dynamic_mapped]
    out["dynamic_ms_per_dynamic_frame"] = mean_median(dynamic) | {"frames": len(dynamic)}
    out["frame_ms"] = mean_median([s.total_ms() for s in later])
    out["first_frame_ms"] = stats[0].total_ms()
    parts: dict[str, list[float]] = {}
    for s in later:
        for name, ms in s.ms.items():
            if name.startswith("separation."):
                parts.setdefault(name.removeprefix("separation."), []).append(ms)
    out["separation_stages_ms"] = {name: mean_median(v) | {"frames": len(v)} for name, v in parts.items()}
    return out


def memory_timeline(stats: list[FrameStats]) -> list[dict]:
    """Memory and map sizes after at most ``MEMORY_SAMPLES`` evenly spaced frames, the last one
    included: ``frame`` (index), ``ram_mib``, ``gpu_mib``, ``gaussians``, ``dynamic_gaussians``."""
    n = len(stats)
    count = min(n, MEMORY_SAMPLES)
    frames = sorted({round(k * (n - 1) / max(count - 1, 1)) for k in range(count)})
    return [{"frame": i, "ram_mib": stats[i].ram_mib, "gpu_mib": stats[i].gpu_mib,
             "gaussians": stats[i].gaussians, "dynamic_gaussians": stats[i].dynamic_gaussians} for i in frames]
