"""The per-frame pipeline: separate moving content, track against the static map, map on keyframes.

Frame 0 fixes the world frame (its camera-to-world pose is the identity) and seeds the map
(it is taken to be static). Every later frame: constant-velocity prediction, the motion mask at
the predicted pose, render-based tracking on the static pixels, the motion mask again at the
tracked pose when the first one holds anything (the mask of record: mapped with, held for the
next frame and written; a mispredicted pose makes whole surfaces look as if they had moved), once
the dynamic map is mature the second tracking stage against both maps (``tracking/joint.py``),
the mask's confirmed part carried back over the recent frames that missed the mover
(``separation/revise.py``), and, when it is a keyframe, map expansion where the map does not
explain the frame's static pixels, removal of the surfaces of earlier keyframes that it sees
through (from their static pixels and from the map), with ``dba.enabled`` the bundle adjustment
of its window of keyframes (``tracking/adjust.py``: keyframes, the frames and static Gaussians
they anchor move together), keyframe optimisation and pruning. A frame
whose mask holds anything then updates the dynamic map of 4D Gaussians
(``mapping/dynamic_mapping.py``) at its time, seconds since frame 0.
"""

import math
import statistics
import time
from collections import deque
from dataclasses import dataclass

import torch
from torch import Tensor

from d2gslam_warp.config import Config
from d2gslam_warp.gaussians.static import StaticMap
from d2gslam_warp.geometry.motion import predict_next_pose
from d2gslam_warp.geometry.se3 import se3_inverse, se3_orthonormalize
from d2gslam_warp.mapping.dynamic_mapping import DynamicMapping, DynamicUpdate
from d2gslam_warp.mapping.expansion import add_at_rate, unobserved_pixels
from d2gslam_warp.mapping.keyframes import is_keyframe
from d2gslam_warp.mapping.optimise import Keyframe, optimise_map
from d2gslam_warp.observation import Observation
from d2gslam_warp.render import render
from d2gslam_warp.resolution import area_at_resolution, length_at_resolution
from d2gslam_warp.separation.hold import Hold
from d2gslam_warp.separation.motion_mask import MotionMask, motion_mask, no_motion
from d2gslam_warp.separation.refine import dilate
from d2gslam_warp.separation.revise import RecentFrame, revise_backwards
from d2gslam_warp.separation.segmenter import make_segmenter
from d2gslam_warp.separation.vanished import on_vanished_surface, vanished_pixels
from d2gslam_warp.timing import StageClock, synchronize
from d2gslam_warp.tracking.adjust import Adjustment, BundleAdjuster
from d2gslam_warp.tracking.joint import refine_with_dynamic
from d2gslam_warp.tracking.track import TrackingResult, track

LOSS_HISTORY = 10
"""Tracked frames whose final losses set the divergence threshold (``tracking.max_loss_ratio``)."""


@dataclass
class FrameReport:
    """What happened to one frame.

    Attributes:
        T_wc: [4, 4] float32 estimated camera-to-world pose (detached, on the compute device).
        keyframe: whether the frame became a keyframe.
        dynamic: [H, W] bool motion mask of the frame (on the compute device).
        separation_ms, tracking_ms, mapping_ms, dynamic_ms, dba_ms: wall time of the five stages,
            milliseconds (separation counts both of its passes, at the predicted and at the tracked
            pose; dynamic is the dynamic mapping, 0 on frames without moving content; dba is the
            keyframe window's bundle adjustment, 0 on other frames).
        separation_stages: milliseconds of each separation stage that ran (``motion_mask``'s clock).
        tracking_iterations: pose optimisation steps.
        tracking_loss: final tracking loss (nan for frame 0).
        tracking_failed: tracking diverged (:meth:`StaticSlam.diverged`: no pixel compared, a non-finite
            loss, or a loss far above the recent ones); the pose is then the constant-velocity
            prediction and the frame is not mapped.
        gaussians: static map size after the frame.
        dynamic_gaussians: dynamic map size after the frame.
        dynamic_update: what the frame did to the dynamic map (None: nothing moved or dynamic
            mapping is off).
        joint: the second tracking stage (None: not run, see ``refine_with_dynamic``).
        revised: the masks of earlier frames this frame revised (``separation/revise.py``), by
            frame index, [H, W] bool each; they replace those frames' masks of record.
    """

    T_wc: Tensor
    keyframe: bool
    dynamic: Tensor
    separation_ms: float
    tracking_ms: float
    mapping_ms: float
    dynamic_ms: float
    dba_ms: float
    separation_stages: dict[str, float]
    tracking_iterations: int
    tracking_loss: float
    tracking_failed: bool
    gaussians: int
    dynamic_gaussians: int
    dynamic_update: DynamicUpdate | None
    joint: TrackingResult | None
    revised: dict[int, Tensor]


class StaticSlam:
    """Tracking and mapping state of one run: the map, the keyframes and the poses so far."""

    def __init__(self, config: Config, device: torch.device | str):
        self.config = config
        self.device = torch.device(device)
        self.map = StaticMap(self.device)
        self.keyframes: list[Keyframe] = []
        self.poses_wc: list[Tensor] = []
        self.previous: Observation | None = None
        self.frames_since_keyframe = 0
        self.hold = Hold(config.separation.hold_frames)
        self.recent: deque[RecentFrame] = deque(maxlen=config.separation.hold_frames + 1)
        self.generator = torch.Generator().manual_seed(config.run.seed)
        self.segmenter = make_segmenter(config.separation, self.device) if config.separation.enabled else None
        self.dynamic = (DynamicMapping(config.dynamic, config.mapping, self.device, config.run.seed)
                        if config.dynamic.enabled and config.separation.enabled else None)
        self.first_timestamp = 0.0
        self.adjuster: BundleAdjuster | None = None
        self.anchor: dict[int, int] = {}
        self.frame_indices: list[int] = []
        self.adjustments: list[Adjustment] = []
        """The local adjustment of every keyframe's window, in order."""
        self.track_losses: deque[float] = deque(maxlen=LOSS_HISTORY)
        """Final tracking losses of the last frames that tracked."""

    def __getstate__(self) -> dict:
        """Pickled state (checkpoints) without the segmenter, which may hold ONNX sessions."""
        state = self.__dict__.copy()
        state["segmenter"] = None
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        if self.config.separation.enabled:
            self.segmenter = make_segmenter(self.config.separation, self.device)

    def diverged(self, pixels: int, loss: float) -> bool:
        """Whether a frame's tracking failed: nothing compared, a non-finite loss, or a loss beyond
        ``tracking.max_loss_ratio`` times the median of the recent ones (at least 3 known)."""
        if pixels == 0 or not math.isfinite(loss):
            return True
        ratio = self.config.tracking.max_loss_ratio
        return ratio > 0 and len(self.track_losses) >= 3 and loss > ratio * statistics.median(self.track_losses)

    def process(self, obs: Observation) -> FrameReport:
        """Track and map one frame; returns its pose and statistics."""
        m = self.config.mapping
        t0 = time.perf_counter()
        if not self.poses_wc:
            self.first_timestamp = obs.timestamp
            T_cw = torch.eye(4, device=self.device)
            mask, iterations, loss, failed, stages, revised = no_motion(obs), 0, float("nan"), False, {}, {}
            joint = None
            self.recent.append(RecentFrame(obs, T_cw, mask.dynamic))
            t1 = time.perf_counter()
            separation_s = tracking_s = 0.0
            self.add_gaussians(obs, T_cw, torch.ones_like(obs.depth, dtype=torch.bool), m.init_downsample)
            keyframe = True
        else:
            T_cw_pred = se3_inverse(predict_next_pose(self.poses_wc[-2:]))
            clock = StageClock(self.device)
            mask = self.separate(obs, T_cw_pred, clock)
            synchronize(self.device)
            t_sep = time.perf_counter()
            static_pixels = ~mask.dynamic if mask.masked else None
            result = track(self.map, obs, T_cw_pred, self.config.tracking, static_pixels)
            T_cw, iterations, loss = result.T_cw, result.iterations, result.loss
            failed = self.diverged(result.pixels, loss)
            if failed:
                T_cw = T_cw_pred
            else:
                self.track_losses.append(loss)
            synchronize(self.device)
            t_track = time.perf_counter()
            clock.restart()
            if self.config.separation.recheck and not failed and mask.masked:
                mask = self.separate(obs, T_cw, clock)
            synchronize(self.device)
            t_recheck = time.perf_counter()
            joint = self.refine_with_dynamic(obs, T_cw) if mask.masked and not failed else None
            if joint is not None:
                T_cw = joint.T_cw
            synchronize(self.device)
            t_joint = time.perf_counter()
            clock.restart()
            self.hold.remember(mask)
            self.recent.append(RecentFrame(obs, T_cw, mask.dynamic))
            revised = {}
            if self.config.separation.enabled and mask.masked and not failed:
                revised = self.revise_recent(mask.confirmed(self.config.separation.confirm_frames))
                clock.lap("revise")
            stages = clock.ms
            synchronize(self.device)
            t1 = time.perf_counter()
            separation_s = (t_sep - t0) + (t_recheck - t_track) + (t1 - t_joint)
            tracking_s = (t_track - t_sep) + (t_joint - t_recheck)
            keyframe = not failed and self.expand_if_keyframe(obs, T_cw, mask)
        self.anchor[obs.index] = len(self.keyframes) - 1 + int(keyframe)
        t_dba = 0.0
        if keyframe:
            self.keyframes.append(Keyframe(obs, T_cw, ~mask.dynamic if mask.masked else None))
            self.forget_vanished()
            t_dba = time.perf_counter()
            T_cw = self.adjust_window(obs)
            synchronize(self.device)
            t_dba = time.perf_counter() - t_dba
            optimise_map(self.map, self.keyframes, m, self.generator)
            self.map.prune(m.prune_opacity, m.prune_scale)
            self.retire_keyframes()
            self.frames_since_keyframe = 0
        else:
            self.frames_since_keyframe += 1
        synchronize(self.device)
        t2 = time.perf_counter()
        update = None
        if self.dynamic is not None and mask.masked and not failed:
            update = self.dynamic.update(self.map, obs, T_cw, mask.dynamic, self.time_of(obs))
        synchronize(self.device)
        t3 = time.perf_counter()
        T_wc = se3_orthonormalize(se3_inverse(T_cw))
        self.poses_wc.append(T_wc)
        self.frame_indices.append(obs.index)
        self.previous = obs
        return FrameReport(T_wc, keyframe, mask.dynamic, separation_s * 1e3, tracking_s * 1e3,
                           (t2 - t1 - t_dba) * 1e3, (t3 - t2) * 1e3, t_dba * 1e3, stages, iterations, loss, failed,
                           len(self.map), len(self.dynamic.map) if self.dynamic is not None else 0, update, joint,
                           revised)

    def retire_keyframes(self) -> None:
        """Retire (``Keyframe.retire``) the keyframes that neither keyframe optimisation (the
        newest one and the ``mapping.window`` before it) nor mask revision (``recent``) can reach
        again. Dense bundle adjustment keeps its own copies of the images (``tracking/graph.py``)."""
        oldest_recent = self.recent[0].obs.index
        for kf in self.keyframes[:-1 - self.config.mapping.window]:
            if kf.obs is not None and kf.index < oldest_recent:
                kf.retire()

    def adjust_window(self, obs: Observation) -> Tensor:
        """Add the new keyframe (``keyframes[-1]``, frame ``obs``) to the bundle adjustment's graph
        and adjust its window (``tracking/adjust.py``); returns its world-to-camera pose [4, 4]
        afterwards."""
        cfg = self.config.dba
        if not cfg.enabled:
            return self.keyframes[-1].T_cw
        if self.adjuster is None:
            self.adjuster = BundleAdjuster(cfg, obs.intrinsics)
        new = self.keyframes[-1]
        self.adjuster.add_keyframe(obs.rgb, obs.depth, new.static_pixels, self.keyframe_poses())
        adjustment = self.adjuster.local(self.keyframe_poses())
        self.adjustments.append(adjustment)
        self.apply(adjustment)
        return new.T_cw

    def finish(self) -> Adjustment | None:
        """The final bundle adjustment over every keyframe (None when off or with nothing to
        adjust); call once after the last frame."""
        if self.adjuster is None or not self.config.dba.final_iterations:
            return None
        adjustment = self.adjuster.final(self.keyframe_poses())
        self.apply(adjustment)
        return adjustment

    def keyframe_poses(self) -> Tensor:
        """[K, 4, 4] camera-to-world pose of every keyframe."""
        return se3_inverse(torch.stack([kf.T_cw for kf in self.keyframes]))

    def apply(self, adjustment: Adjustment) -> None:
        """Move with each keyframe's motion the keyframe, the frames it anchors (later frames up to
        the next keyframe: poses, the revision window and the dynamic replay buffer) and its static
        Gaussians. The dynamic Gaussians stay: the replay buffer refits them."""
        motion = adjustment.motion
        if adjustment.report is None:
            return
        inverse = se3_inverse(motion)
        for k, kf in enumerate(self.keyframes):
            kf.T_cw = kf.T_cw @ inverse[k]
        self.poses_wc = [se3_orthonormalize(motion[self.anchor[i]] @ T)
                         for i, T in zip(self.frame_indices, self.poses_wc)]
        frames = list(self.recent) + (list(self.dynamic.buffer) if self.dynamic is not None else [])
        for frame in frames:
            frame.T_cw = frame.T_cw @ inverse[self.anchor[frame.obs.index]]
        self.map.follow(motion)

    def refine_with_dynamic(self, obs: Observation, T_cw: Tensor) -> TrackingResult | None:
        """The second tracking stage from the first stage's ``T_cw`` [4, 4] (``tracking/joint.py``);
        None when it is off or the dynamic map is not mature (``DynamicMapping.mature``)."""
        t = self.config.tracking
        if self.dynamic is None or not t.joint_iterations or not self.dynamic.mature(t):
            return None
        return refine_with_dynamic(self.map.gaussians(), self.dynamic.map.gaussians(), obs, T_cw, self.time_of(obs), t)

    def time_of(self, obs: Observation) -> float:
        """The frame's time for the dynamic map: seconds since the first frame processed."""
        return obs.timestamp - self.first_timestamp

    def separate(self, obs: Observation, T_cw: Tensor, clock: StageClock | None = None) -> MotionMask:
        """The frame's motion mask with the camera at ``T_cw`` [4, 4] world-to-camera (none when
        separation is switched off); ``clock`` gets the time of each separation stage."""
        sep = self.config.separation
        if not sep.enabled:
            return no_motion(obs)
        T_pc = se3_inverse(self.poses_wc[-1]) @ se3_inverse(T_cw)

        def render_static():
            with torch.no_grad():
                return render(obs.camera(T_cw), self.map.gaussians())

        return motion_mask(obs, self.previous, T_pc, render_static, sep, self.segmenter, self.hold.held(), clock)

    def forget_vanished(self) -> None:
        """Drop from the static pixels of the keyframes that mapping revisits those the new keyframe
        sees through, and from the map the Gaussians on them (see ``separation/vanished.py``)."""
        sep = self.config.separation
        if not sep.enabled:
            return
        new = self.keyframes[-1]
        k = new.obs.intrinsics
        radius = length_at_resolution(sep.dilation, k.width, k.height)
        min_area = area_at_resolution(sep.min_area, k.width, k.height)
        remove = torch.zeros(len(self.map), dtype=torch.bool, device=self.device)
        for kf in self.keyframes[-1 - self.config.mapping.window:-1]:
            gone = vanished_pixels(kf.obs.depth, new.obs.depth, new.T_cw @ se3_inverse(kf.T_cw), k,
                                   sep.geometric_threshold, min_area)
            if bool(gone.any()):
                remove |= self.unmap(kf, dilate(gone, radius))
        self.map.keep(~remove)

    def unmap(self, kf: Keyframe, pixels: Tensor) -> Tensor:
        """Take ``pixels`` [H, W] bool out of the keyframe's static pixels; returns [N] bool the
        Gaussians lying on the keyframe's surface there (within ``geometric_threshold``)."""
        static = kf.static_pixels if kf.static_pixels is not None else torch.ones_like(pixels)
        kf.static_pixels = static & ~pixels
        return on_vanished_surface(self.map.means.detach(), kf.T_cw, kf.obs.depth, pixels, kf.obs.intrinsics,
                                   self.config.separation.geometric_threshold)

    def revise_recent(self, confirmed: Tensor) -> dict[int, Tensor]:
        """Carry ``confirmed`` [H, W] bool, the confirmed part of the newest mask, back over the
        recent frames (``separation/revise.py``); the pixels it adds leave the static pixels of the
        keyframes among them, and the Gaussians on them the map. Returns the revised masks by frame
        index."""
        revised = revise_backwards(list(self.recent), confirmed, self.config.separation)
        keyframes = {kf.index: kf for kf in self.keyframes[-len(self.recent):]}
        remove = torch.zeros(len(self.map), dtype=torch.bool, device=self.device)
        for frame, added in revised:
            if frame.obs.index in keyframes:
                remove |= self.unmap(keyframes[frame.obs.index], added)
        self.map.keep(~remove)
        return {frame.obs.index: frame.dynamic for frame, _ in revised}

    def expand_if_keyframe(self, obs: Observation, T_cw: Tensor, mask: MotionMask) -> bool:
        """Decide whether the tracked frame is a keyframe; if so add Gaussians where it sees new
        static surface."""
        m = self.config.mapping
        with torch.no_grad():
            rendered = render(obs.camera(T_cw), self.map.gaussians())
        valid = (obs.depth > 0) & ~mask.dynamic
        coverage = float((rendered.alpha.detach() > 0.5)[valid].float().mean()) if bool(valid.any()) else 0.0
        if not is_keyframe(T_cw, self.keyframes[-1].T_cw, coverage, self.frames_since_keyframe + 1, m):
            return False
        candidates = unobserved_pixels(rendered, obs, m.unobserved_alpha, m.new_surface_margin) & ~mask.dynamic
        self.add_gaussians(obs, T_cw, candidates, m.expand_downsample)
        return True

    def add_gaussians(self, obs: Observation, T_cw: Tensor, candidates: Tensor, downsample_640: int) -> None:
        """Seed Gaussians at a share of the ``candidates`` [H, W] pixels of the frame at ``T_cw``, the
        keyframe about to be added: one in ``downsample_640`` at 640x480, scaled with the image area,
        within the map's size cap."""
        add_at_rate(self.map, obs, se3_inverse(T_cw), candidates, downsample_640, self.config.mapping, self.generator,
                    anchor=len(self.keyframes))
