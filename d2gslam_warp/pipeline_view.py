"""A read-only view of a running pipeline, for the run loop's summaries, the live viewer and tests.

Nothing outside the pipeline reads a stage's attributes: what they need is here, as detached
tensors and plain values.
"""

from dataclasses import dataclass

from torch import Tensor

from d2gslam_warp.mapping.dynamic_stage import DynamicMappingStage
from d2gslam_warp.mapping.static_stage import StaticMappingStage
from d2gslam_warp.observation import Observation
from d2gslam_warp.render.types import DynamicGaussians, StaticGaussians, detached
from d2gslam_warp.separation.stage import SeparationStage
from d2gslam_warp.tracking.adjust import Adjustment
from d2gslam_warp.tracking.dba_stage import BundleAdjustmentStage
from d2gslam_warp.tracking.trajectory import Trajectory


@dataclass(frozen=True)
class KeyframeView:
    """A keyframe: its frame index, world-to-camera pose [4, 4] and, unless it was retired, its
    observation (None: read the frame again from the sequence)."""

    index: int
    T_cw: Tensor
    obs: Observation | None


class PipelineView:
    """What the pipeline's stages hold, read-only (built by ``Pipeline.view``)."""

    def __init__(self, separation: SeparationStage, trajectory: Trajectory, static: StaticMappingStage,
                 dynamic: DynamicMappingStage | None, adjustment: BundleAdjustmentStage):
        self._separation = separation
        self._trajectory = trajectory
        self._static = static
        self._dynamic = dynamic
        self._adjustment = adjustment

    @property
    def frames(self) -> int:
        """Frames processed so far."""
        return len(self._trajectory)

    def poses_wc(self) -> Tensor:
        """[N, 4, 4] float32 camera-to-world pose of every frame processed, in order (detached)."""
        return self._trajectory.stacked()

    def frame_indices(self) -> list[int]:
        """Sequence index of every frame processed, in order."""
        return list(self._trajectory.frames)

    def keyframe_of(self, frame: int) -> int:
        """Index (into ``keyframes()``) of the keyframe that frame ``frame`` belongs to."""
        return self._trajectory.keyframe_of[frame]

    @property
    def first_timestamp(self) -> float:
        """rgb timestamp of the first frame, seconds: the dynamic map's time origin."""
        return self._trajectory.first_timestamp

    def time_of(self, timestamp: float) -> float:
        """A frame's time for the dynamic map: seconds since the first frame."""
        return self._trajectory.time_of(timestamp)

    def latest(self) -> Observation | None:
        """The newest frame processed (None before the first)."""
        return self._separation.latest()

    @property
    def revision_window(self) -> int:
        """Frames whose masks may still be revised, the newest included."""
        return self._separation.window

    @property
    def keyframe_count(self) -> int:
        return len(self._static.keyframes)

    def keyframes(self) -> list[KeyframeView]:
        """Every keyframe so far, oldest first."""
        return [KeyframeView(kf.index, kf.T_cw.detach(), kf.obs) for kf in self._static.keyframes]

    def keyframe_poses_wc(self) -> Tensor:
        """[K, 4, 4] camera-to-world pose of every keyframe."""
        return self._static.keyframe_poses_wc().detach()

    @property
    def gaussians(self) -> int:
        """Static map size."""
        return len(self._static.map)

    @property
    def dynamic_gaussians(self) -> int:
        """Dynamic map size (0 when dynamic mapping is off)."""
        return 0 if self._dynamic is None else len(self._dynamic.map)

    @property
    def dynamic_enabled(self) -> bool:
        return self._dynamic is not None

    def static_gaussians(self) -> StaticGaussians:
        """The static map (detached)."""
        return detached(self._static.map.gaussians())

    def static_anchors(self) -> Tensor:
        """[N] int64 keyframe each static Gaussian belongs to (-1: none)."""
        return self._static.map.anchor.clone()

    def dynamic_map(self) -> DynamicGaussians | None:
        """The dynamic map (detached; None when dynamic mapping is off)."""
        return None if self._dynamic is None else detached(self._dynamic.map.gaussians())

    def bundle_adjustment_summary(self, final: Adjustment | None, final_ms: float) -> dict:
        """What bundle adjustment did over the run (``metrics.json``)."""
        return self._adjustment.summary(final, final_ms)
