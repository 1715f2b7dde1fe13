"""What a run keeps of each frame, and the summaries of ``metrics.json`` built from it."""

import statistics
from dataclasses import dataclass

from d2gslam_warp.slam import FrameReport, StaticSlam
from d2gslam_warp.tracking.adjust import Adjustment

STAGES = ("separation_ms", "tracking_ms", "mapping_ms", "dynamic_ms", "dba_ms")
"""The pipeline stages timed on every frame (``FrameReport``)."""

MEMORY_SAMPLES = 50
"""Largest number of frames in the memory timeline of ``metrics.json``."""


@dataclass(frozen=True)
class FrameStats:
    """The numbers of one frame's ``FrameReport`` (its tensors left out, so that a long run does
    not hold a mask per frame), and the memory held after it.

    Attributes:
        keyframe, separation_ms, tracking_ms, mapping_ms, dynamic_ms, dba_ms, separation_stages,
            tracking_loss, tracking_failed, gaussians, dynamic_gaussians: as in ``FrameReport``.
        dynamic_mapped: the frame updated the dynamic map.
        joint_iterations: steps of the second tracking stage (None: it did not run).
        ram_mib: resident memory of the process after the frame, MiB (None: unknown).
        gpu_mib: memory torch held allocated on the GPU after the frame, MiB (None: CPU run).
    """

    keyframe: bool
    separation_ms: float
    tracking_ms: float
    mapping_ms: float
    dynamic_ms: float
    dba_ms: float
    separation_stages: dict[str, float]
    tracking_loss: float
    tracking_failed: bool
    gaussians: int
    dynamic_gaussians: int
    dynamic_mapped: bool
    joint_iterations: int | None
    ram_mib: float | None
    gpu_mib: float | None

    @classmethod
    def of(cls, r: FrameReport, ram_mib: float | None, gpu_mib: float | None) -> "FrameStats":
        return cls(r.keyframe, r.separation_ms, r.tracking_ms, r.mapping_ms, r.dynamic_ms, r.dba_ms,
                   dict(r.separation_stages), r.tracking_loss, r.tracking_failed, r.gaussians,
                   r.dynamic_gaussians, r.dynamic_update is not None,
                   r.joint.iterations if r.joint is not None else None, ram_mib, gpu_mib)


def frame_ms(report: FrameStats) -> float:
    """Wall time of one frame over all stages, milliseconds."""
    return report.separation_ms + report.tracking_ms + report.mapping_ms + report.dynamic_ms + report.dba_ms


def bundle_adjustment_summary(slam: StaticSlam, final: Adjustment | None, final_ms: float) -> dict:
    """What dense bundle adjustment did over the run: windows, edges, and the final pass."""
    local = [a for a in slam.adjustments if a.report is not None]
    reductions = [1.0 - a.report.final_cost / a.report.initial_cost for a in local if a.report.initial_cost > 0]
    out = {"enabled": slam.config.dba.enabled, "windows": len(local),
           "edges": len(slam.adjuster.graph.edges) if slam.adjuster is not None else 0,
           "window_cost_reduction_median": statistics.median(reductions) if reductions else None}
    if final is not None and final.report is not None:
        r = final.report
        out["final"] = {"keyframes": final.nodes, "edges": final.edges, "iterations": r.iterations,
                        "accepted": r.accepted, "initial_cost": r.initial_cost, "final_cost": r.final_cost,
                        "pixels": r.pixels, "ms": final_ms}
    return out


def timing_summary(reports: list[FrameStats]) -> dict:
    """Per-stage wall times in milliseconds (mean and median over frames after the first; for each
    separation stage, over the frames it ran in)."""
    later = reports[1:] or reports
    out = {}
    for stage in STAGES:
        values = [getattr(r, stage) for r in later]
        out[stage] = {"mean": statistics.fmean(values), "median": statistics.median(values)}
    windows = [r.dba_ms for r in later if r.keyframe]
    out["dba_ms_per_keyframe"] = {"mean": statistics.fmean(windows) if windows else 0.0,
                                  "median": statistics.median(windows) if windows else 0.0, "keyframes": len(windows)}
    dynamic = [r.dynamic_ms for r in later if r.dynamic_mapped]
    out["dynamic_ms_per_dynamic_frame"] = {"mean": statistics.fmean(dynamic) if dynamic else 0.0,
                                           "median": statistics.median(dynamic) if dynamic else 0.0,
                                           "frames": len(dynamic)}
    totals = [frame_ms(r) for r in later]
    out["frame_ms"] = {"mean": statistics.fmean(totals), "median": statistics.median(totals)}
    out["first_frame_ms"] = frame_ms(reports[0])
    stages: dict[str, list[float]] = {}
    for r in later:
        for name, ms in r.separation_stages.items():
            stages.setdefault(name, []).append(ms)
    out["separation_stages_ms"] = {name: {"mean": statistics.fmean(v), "median": statistics.median(v), "frames": len(v)}
                                   for name, v in stages.items()}
    return out


def memory_timeline(reports: list[FrameStats]) -> list[dict]:
    """Memory and map sizes after at most ``MEMORY_SAMPLES`` evenly spaced frames, the last one
    included: ``frame`` (index), ``ram_mib``, ``gpu_mib``, ``gaussians``, ``dynamic_gaussians``."""
    n = len(reports)
    count = min(n, MEMORY_SAMPLES)
    frames = sorted({round(k * (n - 1) / max(count - 1, 1)) for k in range(count)})
    return [{"frame": i, "ram_mib": reports[i].ram_mib, "gpu_mib": reports[i].gpu_mib,
             "gaussians": reports[i].gaussians, "dynamic_gaussians": reports[i].dynamic_gaussians} for i in frames]
