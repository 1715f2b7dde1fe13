"""What the pipeline reports of each frame: its pose and masks (tensors) and its numbers."""

from dataclasses import asdict, dataclass

from torch import Tensor

STAGES = ("separation", "tracking", "mapping", "dynamic", "dba")
"""The stages timed on every frame, in the order they run (``FrameStats.ms``)."""


@dataclass(frozen=True)
class FrameStats:
    """The numbers of one frame: plain values only, so that a long run can keep one per frame.

    Attributes:
        keyframe: the frame became a keyframe.
        ms: wall time in milliseconds of each stage in ``STAGES`` that ran (separation counts both
            of its passes, at the predicted and at the tracked pose, and the mask revision), and of
            each part of separation as ``"separation.<part>"`` (``separation/motion_mask.py``).
        tracking_iterations: pose optimisation steps of the first tracking stage.
        tracking_loss: its final loss (nan for frame 0).
        tracking_failed: tracking diverged (``tracking/stage.py``): the pose is the odometry
            pose (or the constant-velocity prediction) and the frame is not mapped.
        tracking_init: where the pose kept started (``tracking.stage.INITS``).
        tracking_recovered: the first try failed and a second chance did not (``tracking/stage.py``).
        joint_iterations: steps of the second tracking stage (None: it did not run).
        gaussians: static map size after the frame.
        dynamic_gaussians: dynamic map size after the frame.
        dynamic_mapped: the frame updated the dynamic map.
        ram_mib: resident memory of the process after the frame, MiB (None: unknown).
        gpu_mib: memory torch held allocated on the GPU after the frame, MiB (None: CPU run).
    """

    keyframe: bool
    ms: dict[str, float]
    tracking_iterations: int
    tracking_loss: float
    tracking_failed: bool
    tracking_init: str
    tracking_recovered: bool
    joint_iterations: int | None
    gaussians: int
    dynamic_gaussians: int
    dynamic_mapped: bool
    ram_mib: float | None
    gpu_mib: float | None

    def stage_ms(self, stage: str) -> float:
        """Milliseconds of ``stage`` (0 when it did not run)."""
        return self.ms.get(stage, 0.0)

    def total_ms(self) -> float:
        """Wall time of the frame over all stages, milliseconds."""
        return sum(self.stage_ms(stage) for stage in STAGES)

    def state_dict(self) -> dict:
        return asdict(self)


@dataclass
class FrameReport:
    """What happened to one frame.

    Attributes:
        T_wc: [4, 4] float32 estimated camera-to-world pose (detached, on the compute device).
        mask: [H, W] bool motion mask of the frame (on the compute device).
        revised: the masks of earlier frames this frame revised (``separation/revise.py``), by
            frame index, [H, W] bool each; they replace those frames' masks.
        stats: the frame's numbers.
    """

    T_wc: Tensor
    mask: Tensor
    revised: dict[int, Tensor]
    stats: FrameStats
