"""The per-frame sequence of the stages; each stage owns its state (see the README's "Architecture").

tracking (prealignment) -> separation (mask at that pose) -> tracking (first stage) ->
separation (mask at the tracked pose) -> tracking (joint stage, once the dynamic map is mature) ->
separation (accept the mask, revise the recent ones) -> static mapping (keyframe?) -> bundle
adjustment -> static mapping (optimise) -> dynamic mapping. Frame 0 fixes the world frame and
seeds the static map.
"""

import torch
from torch import Tensor

from d2gslam_warp.config import Config
from d2gslam_warp.mapping.dynamic_stage import DynamicMappingStage
from d2gslam_warp.mapping.static_stage import StaticMappingStage
from d2gslam_warp.observation import Observation
from d2gslam_warp.pipeline_view import PipelineView
from d2gslam_warp.report import FrameReport, FrameStats
from d2gslam_warp.separation.motion_mask import MotionMask
from d2gslam_warp.separation.stage import SeparationStage
from d2gslam_warp.timing import Clock, current_memory
from d2gslam_warp.tracking.adjust import Adjustment
from d2gslam_warp.tracking.dba_stage import BundleAdjustmentStage
from d2gslam_warp.tracking.stage import TrackingStage

STAGE_NAMES = ("separation", "tracking", "static_mapping", "dynamic_mapping", "bundle_adjustment")
"""The stages, by the names of their state in a checkpoint."""


class Pipeline:
    """One run's stages, fed one frame at a time (``process``), then ``finish``."""

    def __init__(self, config: Config, device: torch.device | str):
        self._config = config
        self._device = torch.device(device)
        self._separation = SeparationStage(config.separation, self._device)
        self._tracking = TrackingStage(config.tracking)
        self._static = StaticMappingStage(config.mapping, config.separation, self._device, config.run.seed)
        self._dynamic = (DynamicMappingStage(config.dynamic, config.mapping, self._device, config.run.seed)
                         if config.dynamic.enabled and config.separation.enabled else None)
        self._adjustment = BundleAdjustmentStage(config.dba)

    def view(self) -> PipelineView:
        """A read-only view for viewers and summaries."""
        return PipelineView(self._separation, self._tracking.trajectory, self._static, self._dynamic,
                            self._adjustment)

    def process(self, obs: Observation) -> FrameReport:
        """Track and map one frame; returns its pose, mask and numbers."""
        clock = Clock(self._device, self._config.run.timings)
        trajectory, joint, revised, dynamic_mapped = self._tracking.trajectory, None, [], False
        if not len(trajectory):
            tracked = self._tracking.start(obs, self._device)
            with clock.stage("separation"):
                mask = self._separation.start(obs, tracked.T_cw)
            with clock.stage("mapping"):
                self._static.seed(obs, tracked.T_cw)
            keyframe, T_cw = True, tracked.T_cw
        else:
            with clock.stage("tracking"):
                start = self._tracking.prealign(obs, self._static.keyframes[-1])
            with clock.stage("separation"):
                mask = self._mask(obs, start.T_cw, clock)
            with clock.stage("tracking"):
                tracked = self._tracking.track(self._static.map, obs, start, mask, self._static.keyframes[-1])
            T_cw, ok = tracked.T_cw, not tracked.failed
            with clock.stage("separation"):
                if self._config.separation.recheck and ok and mask.masked:
                    mask = self._mask(obs, T_cw, clock)
            with clock.stage("tracking"):
                if ok and mask.masked and self._dynamic is not None and self._dynamic.mature(self._config.tracking):
                    joint = self._tracking.refine(self._static.map.gaussians(), self._dynamic.map.gaussians(), obs,
                                                  T_cw, trajectory.time_of(obs.timestamp), self._static.keyframes[-1])
                    T_cw = T_cw if joint is None else joint.T_cw
            with clock.stage("separation"):
                revised = self._separation.accept(obs, T_cw, mask, ok, clock.scoped("separation"))
                self._static.unmap(revised)
            with clock.stage("mapping"):
                keyframe = ok and self._static.is_keyframe(obs, T_cw, mask)
        trajectory.keyframe_of[obs.index] = len(self._static.keyframes) - 1 + int(keyframe)
        if keyframe:
            T_cw = self._keyframe(obs, T_cw, mask, clock)
        else:
            self._static.skip()
        with clock.stage("dynamic"):
            if self._dynamic is not None and mask.masked and not tracked.failed:
                self._dynamic.update(self._static.map, obs, T_cw, mask.moving, trajectory.time_of(obs.timestamp))
                dynamic_mapped = True
        T_wc = trajectory.append(obs.index, T_cw)
        ram_mib, gpu_mib = current_memory(self._device)
        stats = FrameStats(keyframe=keyframe, ms=clock.ms, tracking_iterations=tracked.iterations,
                           tracking_loss=tracked.loss, tracking_failed=tracked.failed,
                           tracking_init=tracked.init, tracking_recovered=tracked.recovered,
                           joint_iterations=None if joint is None else joint.iterations,
                           gaussians=len(self._static.map),
                           dynamic_gaussians=0 if self._dynamic is None else len(self._dynamic.map),
                           dynamic_mapped=dynamic_mapped, ram_mib=ram_mib, gpu_mib=gpu_mib)
        return FrameReport(T_wc=T_wc, mask=mask.moving, revised={r.index: r.mask for r in revised}, stats=stats)

    def finish(self) -> Adjustment | None:
        """The final bundle adjustment over every keyframe (None when off or with nothing to
        adjust); call once after the last frame."""
        adjustment = self._adjustment.final(self._static.keyframe_poses_wc())
        if adjustment is not None:
            self._follow(adjustment)
        return adjustment

    def _mask(self, obs: Observation, T_cw: Tensor, clock: Clock) -> MotionMask:
        return self._separation.mask(obs, T_cw, self._tracking.trajectory.poses_wc[-1],
                                     lambda: self._static.render(obs, T_cw), clock.scoped("separation"))

    def _keyframe(self, obs: Observation, T_cw: Tensor, mask: MotionMask, clock: Clock) -> Tensor:
        """Add the keyframe, adjust its window and optimise the map; returns the keyframe's
        world-to-camera pose [4, 4] after the adjustment."""
        with clock.stage("mapping"):
            keyframe = self._static.add_keyframe(obs, T_cw, mask)
        with clock.stage("dba"):
            adjustment = self._adjustment.add_keyframe(obs.rgb, obs.depth, keyframe.static_pixels, obs.intrinsics,
                                                       self._static.keyframe_poses_wc())
            if adjustment is not None:
                self._follow(adjustment)
        with clock.stage("mapping"):
            self._static.optimise(self._separation.oldest_frame())
        return keyframe.T_cw

    def _follow(self, adjustment: Adjustment) -> None:
        """Move with each keyframe's motion every pose and Gaussian anchored to it."""
        if adjustment.report is None:
            return
        keyframe_of = self._tracking.trajectory.keyframe_of
        self._static.follow(adjustment.motion)
        self._tracking.trajectory.follow(adjustment.motion)
        self._separation.follow(adjustment.motion, keyframe_of)
        if self._dynamic is not None:
            self._dynamic.follow(adjustment.motion, keyframe_of)

    def state_dict(self) -> dict:
        """Every stage's state by name (``STAGE_NAMES``; the dynamic one None when off)."""
        stages = (self._separation, self._tracking, self._static, self._dynamic, self._adjustment)
        return {name: None if stage is None else stage.state_dict() for name, stage in zip(STAGE_NAMES, stages)}

    def load_state_dict(self, state: dict) -> None:
        stages = (self._separation, self._tracking, self._static, self._dynamic, self._adjustment)
        for name, stage in zip(STAGE_NAMES, stages):
            if stage is not None:
                stage.load_state_dict(state[name])
