"""``d2gslam run``: validate the input, run the SLAM pipeline, write the run directory.

Run directory (written only after every frame was processed, into a folder that did not exist or
was empty, and that the run owns while it works: ``io/claim.py``):

* ``OUT/config.yaml``: the fully resolved config.
* ``OUT/trajectory.txt``: camera-to-world pose of every input frame, TUM format, rgb timestamps.
* ``OUT/intrinsics.json``: the camera of the processed (possibly rescaled) images.
* ``OUT/map/static.ply``: the static Gaussians, standard 3DGS PLY layout.
* ``OUT/map/dynamic.npz``: the dynamic 4D Gaussians (keys in ``d2gslam_warp/io/dynamic_npz.py``).
* ``OUT/masks/<rgb timestamp>.png``: every frame's motion mask, 8-bit, 255 = moving content.
* ``OUT/metrics.json``: ATE/RPE when ground truth exists (with the protocol), keyframe render
  PSNR and depth L1, PSNR and SSIM of every frame rendered from the final maps at its pose and
  time (whole image, and the moving region: ground-truth masks where the data has them, else the
  estimated ones), motion-mask IoU/precision/recall when the data has ground-truth masks
  (means over the frames with a visible mover), per-stage timings, Gaussian counts, frames processed,
  the frames the second tracking stage ran on (``joint_tracking_frames``) and its median steps,
  peak memory and a memory timeline (``run_summary.memory_timeline``).

While the run goes on, ``OUT/checkpoint/`` holds the last checkpoint (``io/checkpoint.py``) and
the masks settled so far (``io/mask_store.py``); the finished run moves the masks and removes it.
The pipeline itself is ``pipeline.py``; this module reads it only through its view.
"""

import math
import shutil
import statistics
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from d2gslam_warp.config import Config, dump_config
from d2gslam_warp.data.frame import Sequence
from d2gslam_warp.data.open import open_sequence
from d2gslam_warp.data.tum import intrinsics_json
from d2gslam_warp.device import check_device
from d2gslam_warp.errors import InputError
from d2gslam_warp.eval.masks import mask_scores, mean_mask_scores
from d2gslam_warp.eval.reconstruction import frame_scores, mean_scores, render_quality, spread_on_background
from d2gslam_warp.eval.trajectory import ate, protocol_sentence, rpe
from d2gslam_warp.geometry.se3 import se3_inverse
from d2gslam_warp.io.checkpoint import CHECKPOINT, load_checkpoint, save_checkpoint
from d2gslam_warp.io.claim import claim_folder
from d2gslam_warp.io.dynamic_npz import write_dynamic_npz
from d2gslam_warp.io.json_text import json_text
from d2gslam_warp.io.mask_store import MaskStore
from d2gslam_warp.io.ply import write_gaussians_ply
from d2gslam_warp.io.trajectory import write_text_atomic, write_tum_trajectory
from d2gslam_warp.losses import SSIM_WINDOW
from d2gslam_warp.observation import Observation
from d2gslam_warp.pipeline import Pipeline
from d2gslam_warp.pipeline_view import PipelineView
from d2gslam_warp.progress import Bar, single_step, track
from d2gslam_warp.render import render
from d2gslam_warp.report import FrameStats
from d2gslam_warp.resolution import length_at_resolution
from d2gslam_warp.run_summary import MaskTally, memory_timeline, timing_summary
from d2gslam_warp.timing import peak_memory
from d2gslam_warp.warp_interop import kernel_modules, load_kernels

BACKGROUND_MARGIN = 4
"""The background whose dynamic-map cover ``metrics.json`` reports starts this many pixels (at
640x480; scaled with the image size, at least 1) outside the moving region."""


def check_image_size(sequence: Sequence, data_dir: str | Path) -> None:
    """Refuse images (after ``data.scale``) whose smaller side is below the SSIM window, which
    every stage's loss needs."""
    k = sequence.intrinsics
    if min(k.width, k.height) < SSIM_WINDOW:
        scaled = f" after data.scale={sequence.scale:g}" if sequence.scale != 1.0 else ""
        raise InputError(f"{data_dir}: images of {k.width}x{k.height} pixels{scaled}; each side must be at least "
                         f"{SSIM_WINDOW} pixels (the SSIM window)")


def check_frames(sequence: Sequence, progress: bool) -> None:
    """Load every frame once so that a bad file stops the run before anything is written."""
    for _ in track(sequence, len(sequence), "checking frames", enabled=progress):
        pass


def keyframe_render_quality(view: PipelineView, sequence: Sequence, device: torch.device, progress: bool) -> dict:
    """Mean PSNR [dB] and depth L1 [m] of the final map rendered at every keyframe's pose (the
    images of retired keyframes are read again from the sequence)."""
    static = view.static_gaussians()

    def observation(kf):
        return kf.obs or Observation.from_frame(sequence[kf.index], sequence.intrinsics, device)

    keyframes = list(view.keyframes())
    psnrs, l1s = zip(*(render_quality(static, observation(kf), kf.T_cw)
                       for kf in track(keyframes, len(keyframes), "scoring keyframe renders", progress,
                                       unit="keyframe")))
    return {"keyframe_psnr_db": statistics.fmean(psnrs), "keyframe_depth_l1_m": statistics.fmean(l1s)}


def trajectory_metrics(sequence: Sequence, poses_wc: np.ndarray) -> dict:
    """ATE and RPE against the sequence's ground truth over the frames that have it
    (``frames_without_ground_truth`` says how many do not; with fewer than 3 the protocol says
    why there is no ATE), or an empty dict when no frame has any."""
    has_gt = np.array([r.T_wc_gt is not None for r in sequence.records])
    if not has_gt.any():
        return {}
    if has_gt.sum() < 3:
        return {"frames_without_ground_truth": int((~has_gt).sum()),
                "protocol": f"no ATE: {int(has_gt.sum())} frames have ground truth, at least 3 are needed"}
    if not np.isfinite(poses_wc[has_gt]).all():
        return {"tracking_lost": True, "protocol": "no ATE: some estimated poses are not finite"}
    t = sequence.timestamps[has_gt]
    gt = np.stack([r.T_wc_gt for r in sequence.records if r.T_wc_gt is not None])
    result = ate(t, poses_wc[has_gt], t, gt, max_dt=1e-6)
    result.update(rpe(t, poses_wc[has_gt], t, gt, max_dt=1e-6))
    result["frames_without_ground_truth"] = int((~has_gt).sum())
    result["protocol"] = (protocol_sentence("se3", 1e-6) + " (ground truth interpolated at the rgb timestamps"
                          + (f"; {int((~has_gt).sum())} frames without ground truth left out)" if not has_gt.all()
                             else ")"))
    return result


def reconstruction_quality(view: PipelineView, sequence: Sequence, poses_wc: np.ndarray, masks: MaskStore,
                           device: torch.device, progress: bool) -> dict:
    """Mean PSNR/SSIM of every frame rendered from the final static and dynamic maps at its pose
    and time (``eval/reconstruction.py``), and the mean alpha of the dynamic map alone on the
    background (outside the moving region grown by ``BACKGROUND_MARGIN``; 0 without a dynamic
    map); the moving region is the ground-truth mask where the data has one, else the frame's
    estimated mask."""
    static = view.static_gaussians()
    dynamic = view.dynamic_map() if view.dynamic_gaussians else None
    k = sequence.intrinsics
    margin = max(1, length_at_resolution(BACKGROUND_MARGIN, k.width, k.height))
    scores, spreads, truth_regions = [], [], 0
    for i, frame in enumerate(track(sequence, len(sequence), "scoring frame renders", enabled=progress)):
        obs = Observation.from_frame(frame, sequence.intrinsics, device)
        T_cw = se3_inverse(torch.as_tensor(poses_wc[i], dtype=torch.float32, device=device))
        t = view.time_of(obs.timestamp)
        with torch.no_grad():
            out = render(obs.camera(T_cw), static, dynamic, t)
            alone = None if dynamic is None else render(obs.camera(T_cw), None, dynamic, t).alpha
        if frame.motion_mask_gt is not None:
            region, truth_regions = torch.from_numpy(frame.motion_mask_gt).to(device), truth_regions + 1
        else:
            region = torch.from_numpy(masks.read(i)).to(device)
        scores.append(frame_scores(out.color, obs.rgb, region))
        spreads.append(0.0 if alone is None else spread_on_background(alone, region, margin))
    result = mean_scores(scores)
    result["render_background_dynamic_alpha"] = statistics.fmean(spreads)
    result["render_region"] = "ground-truth masks" if truth_regions == len(sequence) else "estimated masks"
    return result


@dataclass
class RunState:
    """What the run loop carries from one frame to the next, and checkpoints.

    Attributes:
        pipeline: the stages.
        masks: the motion masks so far (the settled ones are files in ``OUT/checkpoint/masks``).
        tally: the scores of the settled masks.
        stats: the numbers of every frame processed.
        online: mask scores of each frame as it was tracked (before any revision).
        next_frame: index of the first frame not yet processed.
    """

    pipeline: Pipeline
    masks: MaskStore
    tally: MaskTally = field(default_factory=MaskTally)
    stats: list[FrameStats] = field(default_factory=list)
    online: list[dict] = field(default_factory=list)
    next_frame: int = 0

    def state_dict(self) -> dict:
        return {"next_frame": self.next_frame, "pipeline": self.pipeline.state_dict(),
                "masks": self.masks.state_dict(), "tally": self.tally.state_dict(),
                "stats": [s.state_dict() for s in self.stats], "online": list(self.online)}

    def load_state_dict(self, state: dict) -> None:
        self.next_frame = state["next_frame"]
        self.pipeline.load_state_dict(state["pipeline"])
        self.masks.load_state_dict(state["masks"])
        self.tally.load_state_dict(state["tally"])
        self.stats = [FrameStats(**s) for s in state["stats"]]
        self.online = list(state["online"])


def start_or_resume(config: Config, sequence: Sequence, out: Path, resume: bool, source: dict
                    ) -> tuple[RunState, str]:
    """A fresh run state, or (``resume``) the one in ``out``'s checkpoint (which must have been
    written with the same config, progress lines aside, and for the same input ``source``); and
    the config text checkpoints carry."""
    config_yaml = dump_config(replace(config, run=replace(config.run, progress=True)))
    pipeline = Pipeline(config, config.run.device)
    state = RunState(pipeline, MaskStore(out, sequence.timestamps, pipeline.view().revision_window))
    if resume:
        state.load_state_dict(load_checkpoint(out, config_yaml, source))
    return state, config_yaml


def prepare_kernels(device: torch.device, progress: bool) -> float:
    """Load the Warp kernels before the first frame (compiling them the first time), with a
    progress bar on stderr with ``progress``; returns the milliseconds it took."""
    start = time.perf_counter()
    if progress:
        with Bar(len(kernel_modules()), f"loading Warp kernels on {device} (compiled once, then cached)",
                 unit="module") as bar:
            load_kernels(device, lambda name: bar.step())
    else:
        load_kernels(device)
    return (time.perf_counter() - start) * 1e3


def slam_status(view: PipelineView, stats: list[FrameStats]) -> str:
    """The text after the SLAM loop's progress bar: map size and the last frame's tracking loss
    (the first frame is not tracked)."""
    loss = stats[-1].tracking_loss
    return (f"{view.gaussians} Gaussians, {view.keyframe_count} keyframes, tracking loss "
            + (f"{loss:.4f}" if math.isfinite(loss) else "-"))


def run(config: Config, data_dir: str | Path, out_dir: str | Path, resume: bool = False, viewer=None) -> dict:
    """Validate, run the SLAM pipeline over every frame, and write the run directory.

    Every ``run.checkpoint_every`` frames the state is saved to ``OUT/checkpoint`` (io/checkpoint.py);
    ``resume`` continues from it. The finished run removes the checkpoint. ``viewer``: a
    ``view.live.LiveView`` offered every frame (its redraw time is reported as ``metrics["viewer"]``).

    Returns:
        The metrics written to ``OUT/metrics.json``.
    """
    out = Path(out_dir)
    check_device(config.run.device, "run.device")
    sequence = open_sequence(data_dir, config.data, config.camera)
    check_image_size(sequence, data_dir)
    if sequence.rgb_without_depth:
        print(f"note: {data_dir}: {sequence.rgb_without_depth} rgb image(s) without a depth image within "
              f"data.max_dt={config.data.max_dt:g} s, left out (metrics.json: rgb_without_depth)",
              file=sys.stderr, flush=True)
    if resume and not out.is_dir():
        raise InputError(f"{out}: run directory not found (--resume continues an interrupted run)")
    with claim_folder(out, "run", fresh=not resume, hint=" (--resume continues an interrupted run)"):
        return run_claimed(config, sequence, data_dir, out, resume, viewer)


def run_claimed(config: Config, sequence: Sequence, data_dir: str | Path, out: Path, resume: bool,
                viewer) -> dict:
    """:func:`run` in its claimed output folder."""
    source = {"data": str(Path(data_dir).resolve()), "fingerprint": sequence.fingerprint()}
    state, config_yaml = start_or_resume(config, sequence, out, resume, source)
    if state.next_frame > len(sequence):
        raise InputError(f"{out / CHECKPOINT}: {state.next_frame} frames done, but {data_dir} has {len(sequence)}")
    check_frames(sequence, config.run.progress)
    pipeline, view, masks = state.pipeline, state.pipeline.view(), state.masks
    device = torch.device(config.run.device)
    todo = range(state.next_frame, len(sequence))
    frames = track((sequence[i] for i in todo), len(todo), "slam", enabled=config.run.progress,
                   status=lambda: slam_status(view, state.stats))
    every = config.run.checkpoint_every
    kernel_ms = prepare_kernels(device, config.run.progress)
    loop_start = time.perf_counter()
    for i, frame in zip(todo, frames):
        report = pipeline.process(Observation.from_frame(frame, sequence.intrinsics, device))
        for j, revised in report.revised.items():
            masks.revise(j, revised.cpu().numpy())
        state.tally.add(masks.add(i, report.mask.cpu().numpy(), frame.motion_mask_gt))
        state.stats.append(report.stats)
        if frame.motion_mask_gt is not None and frame.motion_mask_gt.any():
            state.online.append(mask_scores(masks.latest(), frame.motion_mask_gt))
        if every and (i + 1) % every == 0 and i + 1 < len(sequence):
            state.next_frame = i + 1
            save_checkpoint(out, state.state_dict(), config_yaml, source)
        if viewer is not None:
            viewer.offer(view, frame.rgb, masks.latest(), force=i + 1 == len(sequence))
    loop_s = time.perf_counter() - loop_start
    t_final = time.perf_counter()
    final = single_step(pipeline.finish, f"final bundle adjustment of {view.keyframe_count} keyframes",
                        config.run.progress)
    final_ms = (time.perf_counter() - t_final) * 1e3
    poses_wc = view.poses_wc().cpu().numpy().astype(np.float64)
    stats = state.stats
    failures = [i for i, s in enumerate(stats) if s.tracking_failed]
    joint_steps = [s.joint_iterations for s in stats if s.joint_iterations is not None]
    state.tally.add(masks.finish())
    metrics = {"frames": len(sequence), "rgb_without_depth": sequence.rgb_without_depth,
               "keyframes": view.keyframe_count, "gaussians": view.gaussians,
               "dynamic_gaussians": stats[-1].dynamic_gaussians,
               "tracking_failures": len(failures), "first_tracking_failure": failures[0] if failures else None,
               "tracking_failure_frames": failures,
               "tracking_recovered_frames": [i for i, s in enumerate(stats) if s.tracking_recovered],
               "tracking_init": [s.tracking_init for s in stats],
               "tracking_iterations_mean": statistics.fmean(s.tracking_iterations for s in stats[1:]) if len(stats) > 1
               else 0.0,
               "gaussians_max": max(s.gaussians for s in stats), "device": config.run.device,
               "size": [sequence.intrinsics.width, sequence.intrinsics.height],
               "frames_with_motion": state.tally.frames_with_motion,
               "joint_tracking_frames": len(joint_steps),
               "joint_tracking_steps_median": statistics.median(joint_steps) if joint_steps else 0}
    metrics.update(mean_mask_scores(state.tally.scores))
    online = mean_mask_scores(state.online)
    metrics.update({f"{key}_online": value for key, value in online.items() if key != "mask_frames"})
    metrics.update(trajectory_metrics(sequence, poses_wc))
    metrics.update(keyframe_render_quality(view, sequence, device, config.run.progress))
    metrics.update(reconstruction_quality(view, sequence, poses_wc, masks, device, config.run.progress))
    metrics["dba"] = view.bundle_adjustment_summary(final, final_ms)
    metrics["timings"] = timing_summary(stats) | {"synchronised": config.run.timings, "kernel_load_ms": kernel_ms}
    metrics["memory"] = peak_memory(device, [s.ram_mib for s in stats]) | {"timeline": memory_timeline(stats)}
    if viewer is not None:
        metrics["viewer"] = viewer.summary(loop_s)
    write_run_directory(out, config, sequence, poses_wc, view, metrics)
    return metrics


def write_run_directory(out: Path, config: Config, sequence: Sequence, poses_wc: np.ndarray, view: PipelineView,
                        metrics: dict) -> None:
    """Write the run directory's files (module docstring) and remove the checkpoint; the number of
    Gaussians of each map left out for a non-finite parameter goes into ``metrics``
    (``map_non_finite_left_out``)."""
    (out / "map").mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / "config.yaml", dump_config(config))
    write_tum_trajectory(out / "trajectory.txt", sequence.timestamps, poses_wc, header="T_wc, rgb timestamps")
    write_text_atomic(out / "intrinsics.json", intrinsics_json(sequence.intrinsics))
    g = view.static_gaussians()
    left_out = {"static": write_gaussians_ply(out / "map" / "static.ply", g.means, g.log_scales, g.quats,
                                              g.opacity_logits, g.colors)}
    if view.dynamic_enabled:
        left_out["dynamic"] = write_dynamic_npz(out / "map" / "dynamic.npz", view.dynamic_map(), view.first_timestamp)
    metrics["map_non_finite_left_out"] = left_out
    write_text_atomic(out / "metrics.json", json_text(metrics))
    shutil.rmtree(out / CHECKPOINT.parent, ignore_errors=True)
