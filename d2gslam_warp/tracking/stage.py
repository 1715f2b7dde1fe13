"""The tracking stage: each frame's pose, in two stages, and the trajectory so far.

The first stage (``track.py``) refines the constant-velocity prediction against the static map on
the frame's static pixels. It fails when it compared no pixel, its loss is not finite, or the loss
is above ``tracking.max_loss_ratio`` times the median of the last ``LOSS_HISTORY`` frames that
tracked (at least 3 known): the frame then keeps the prediction and is not mapped. The second stage
(``joint.py``) refines the pose against the static and the dynamic map together, once the dynamic
map is mature (the pipeline asks the dynamic stage). The stage owns the :class:`Trajectory`.
"""

import math
import statistics
from collections import deque
from dataclasses import dataclass

import torch
from torch import Tensor

from d2gslam_warp.config import TrackingConfig
from d2gslam_warp.gaussians.static import StaticMap
from d2gslam_warp.observation import Observation
from d2gslam_warp.render.types import DynamicGaussians, StaticGaussians
from d2gslam_warp.separation.motion_mask import MotionMask
from d2gslam_warp.tracking.joint import refine_with_dynamic
from d2gslam_warp.tracking.track import TrackingResult, track
from d2gslam_warp.tracking.trajectory import Trajectory

LOSS_HISTORY = 10
"""Tracked frames whose final losses set the divergence threshold (``tracking.max_loss_ratio``)."""


@dataclass
class Tracked:
    """The first stage's outcome for one frame.

    Attributes:
        T_cw: [4, 4] float32 world-to-camera pose (the prediction when tracking failed).
        iterations: optimisation steps.
        loss: final loss (nan for the first frame).
        failed: tracking diverged (module docstring).
    """

    T_cw: Tensor
    iterations: int
    loss: float
    failed: bool


class TrackingStage:
    """Camera poses of a run's frames (module docstring); ``cfg``: the ``tracking`` settings."""

    def __init__(self, cfg: TrackingConfig):
        self._cfg = cfg
        self._losses: deque[float] = deque(maxlen=LOSS_HISTORY)
        self._trajectory = Trajectory()

    @property
    def trajectory(self) -> Trajectory:
        """The poses so far (read them; the pipeline alone changes them)."""
        return self._trajectory

    def start(self, obs: Observation, device: torch.device) -> Tracked:
        """The first frame: it fixes the world frame (identity pose) and the time origin."""
        self._trajectory.first_timestamp = obs.timestamp
        return Tracked(torch.eye(4, device=device), 0, float("nan"), False)

    def track(self, static: StaticMap, obs: Observation, T_cw_predicted: Tensor, mask: MotionMask) -> Tracked:
        """The first stage from ``T_cw_predicted`` [4, 4] on the pixels outside ``mask``
        (``MotionMask.excluded``)."""
        result = track(static, obs, T_cw_predicted, self._cfg, ~mask.excluded() if mask.masked else None)
        failed = self._diverged(result.pixels, result.loss)
        if not failed:
            self._losses.append(result.loss)
        return Tracked(T_cw_predicted if failed else result.T_cw, result.iterations, result.loss, failed)

    def refine(self, static: StaticGaussians, dynamic: DynamicGaussians, obs: Observation, T_cw: Tensor,
               time: float) -> TrackingResult | None:
        """The second stage from the first stage's ``T_cw`` [4, 4] at the frame's ``time`` (seconds
        since the first frame); None when it is off (``tracking.joint_iterations`` 0)."""
        if not self._cfg.joint_iterations:
            return None
        return refine_with_dynamic(static, dynamic, obs, T_cw, time, self._cfg)

    def _diverged(self, pixels: int, loss: float) -> bool:
        if pixels == 0 or not math.isfinite(loss):
            return True
        ratio = self._cfg.max_loss_ratio
        return ratio > 0 and len(self._losses) >= 3 and loss > ratio * statistics.median(self._losses)

    def state_dict(self) -> dict:
        return {"losses": list(self._losses), "trajectory": self._trajectory.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self._losses.clear()
        self._losses.extend(state["losses"])
        self._trajectory.load_state_dict(state["trajectory"])
