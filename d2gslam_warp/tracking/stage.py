"""The tracking stage: each frame's pose, in two stages, and the trajectory so far.

Where a frame starts (``prealign``): the constant-velocity prediction, or with
``tracking.prealign`` (gauss_newton) the alignment of all the frame's pixels to the latest
keyframe from it, tried again from the previous pose when its loss is above ``DOUBTFUL_RATIO``
times the recent median (the lower loss kept). Motion separation computes the frame's mask at
that pose, so that a fast camera motion is not taken for moving content.

The first stage refines that start on the frame's static pixels (a frame without a motion mask
keeps the prealignment, which used the same pixels): by
Gauss-Newton alignment (``tracking.method`` gauss_newton, ``dense.py``) to the latest keyframe's
RGB-D image (``tracking.photometric`` keyframe) or to one render of the static map (render), or by
Adam steps on renders of the static map (adam, ``track.py``). It fails when it compared no pixel,
its loss is not finite, or the loss is above ``tracking.max_loss_ratio`` times the median of the
last ``LOSS_HISTORY`` frames that tracked (at least 3 known).

A failed frame gets a second chance (``tracking.recovery``): frame-to-frame RGB-D odometry
against the last frame that tracked, started from the frame's start (above) and from no motion,
gives poses found without the map (an odometry whose own loss fails the same test is not
used); the first stage runs again from each of them and from that frame's pose, and the lowest
loss that does not fail is kept (the frame has *recovered*). A frame that still fails keeps the
best odometry pose (the prediction when there is none) and is not mapped; after
``tracking.reanchor_after`` such frames in a row, the next one that fails with an odometry pose
is taken at it as tracked, and the loss history restarts from it (*re-anchored*). (With
``tracking.method`` adam the losses compared are the paper's loss of the map and the
Gauss-Newton loss of the odometry, about a third of it for the same colour error.)

The second stage (``joint.py``) refines the pose against the static and the dynamic map together,
once the dynamic map is mature (the pipeline asks the dynamic stage). The stage owns the
:class:`Trajectory`.
"""

import math
import statistics
from collections import deque
from dataclasses import dataclass, replace

import torch
from torch import Tensor

from d2gslam_warp.config import TrackingConfig
from d2gslam_warp.gaussians.static import StaticMap
from d2gslam_warp.geometry.se3 import se3_inverse
from d2gslam_warp.mapping.keyframes import Keyframe
from d2gslam_warp.observation import Observation
from d2gslam_warp.render import render
from d2gslam_warp.render.types import DynamicGaussians, StaticGaussians, detached
from d2gslam_warp.separation.motion_mask import MotionMask
from d2gslam_warp.tracking.dense import FrameLevels, SurfaceView, align_to_frame, align_to_render, keyframe_surface
from d2gslam_warp.tracking.joint import refine_with_dynamic
from d2gslam_warp.tracking.track import TrackingResult, refine_pose, track
from d2gslam_warp.tracking.trajectory import Trajectory

LOSS_HISTORY = 10
"""Tracked frames whose final losses set the divergence threshold (``tracking.max_loss_ratio``)."""
INITS = ("first_frame", "constant_velocity", "odometry_velocity", "odometry", "previous_pose", "reanchored")
"""How a frame's pose was started (``Tracked.init``): the world frame itself; the constant-velocity
prediction; odometry from the constant-velocity motion, from no motion; the previous pose; a failed
frame's odometry pose taken as tracked."""


DOUBTFUL_RATIO = 2.0
"""A prealignment whose loss exceeds this many times the median of the recent tracked losses is
tried again from the previous pose."""


@dataclass
class Start:
    """Where a frame's first stage starts (``TrackingStage.prealign``).

    Attributes:
        T_cw: [4, 4] float32 world-to-camera pose: the prediction or the prealignment's.
        predicted: [4, 4] float32 the constant-velocity prediction (what a frame that fails keeps
            when no odometry passes).
        init: how ``T_cw`` was found (``INITS``).
        aligned: the prealignment of all the frame's pixels (None: there was none).
        iterations: the prealignment's iterations (all its tries).
    """

    T_cw: Tensor
    predicted: Tensor
    init: str
    aligned: TrackingResult | None = None
    iterations: int = 0


@dataclass
class Tracked:
    """The first stage's outcome for one frame.

    Attributes:
        T_cw: [4, 4] float32 world-to-camera pose (on failure, the odometry pose or the prediction).
        iterations: optimisation steps (all tries, recovery's odometry included).
        loss: final loss of the pose kept (nan for the first frame).
        failed: tracking diverged (module docstring).
        init: where the kept pose started (``INITS``).
        recovered: the first try failed and a second chance did not.
    """

    T_cw: Tensor
    iterations: int
    loss: float
    failed: bool
    init: str = "constant_velocity"
    recovered: bool = False


class TrackingStage:
    """Camera poses of a run's frames (module docstring); ``cfg``: the ``tracking`` settings."""

    def __init__(self, cfg: TrackingConfig):
        self._cfg = cfg
        self._losses: deque[float] = deque(maxlen=LOSS_HISTORY)
        self._trajectory = Trajectory()
        self._failed_in_a_row = 0
        self._previous: tuple[Observation, Tensor | None] | None = None

    @property
    def trajectory(self) -> Trajectory:
        """The poses so far (read them; the pipeline alone changes them)."""
        return self._trajectory

    def start(self, obs: Observation, device: torch.device) -> Tracked:
        """The first frame: it fixes the world frame (identity pose) and the time origin."""
        self._trajectory.first_timestamp = obs.timestamp
        self._previous = (obs, None)
        return Tracked(torch.eye(4, device=device), 0, float("nan"), False, "first_frame")

    def prealign(self, obs: Observation, keyframe: Keyframe) -> Start:
        """Where separation and the first stage start (module docstring): the constant-velocity
        prediction, or with ``tracking.prealign`` (gauss_newton) the alignment of all of ``obs``'s
        pixels to ``keyframe``'s RGB-D image from it, tried again from the previous pose when its
        loss is doubtful (``DOUBTFUL_RATIO``)."""
        predicted = self._trajectory.predicted_T_cw()
        if not self._cfg.prealign or self._cfg.method != "gauss_newton" or keyframe is None or keyframe.obs is None:
            return Start(predicted, predicted, "constant_velocity")
        frame = FrameLevels(obs, None, self._cfg)
        result, init = self._align_to_keyframe(frame, keyframe, predicted), "constant_velocity"
        if self._doubtful(result.loss):
            again = self._align_to_keyframe(frame, keyframe, se3_inverse(self._trajectory.poses_wc[-1]))
            iterations = result.iterations + again.iterations
            if again.loss < result.loss or not math.isfinite(result.loss):
                result, init = again, "previous_pose"
            result = replace(result, iterations=iterations)
        if not math.isfinite(result.loss):
            return Start(predicted, predicted, "constant_velocity", None, result.iterations)
        return Start(result.T_cw, predicted, init, result, result.iterations)

    def track(self, static: StaticMap, obs: Observation, start: Start, mask: MotionMask,
              keyframe: Keyframe) -> Tracked:
        """The first stage from ``start`` (:meth:`prealign`) on the pixels outside ``mask``
        (``MotionMask.excluded``; without a mask the prealignment, when there is one, is the
        first stage's result), with recovery (module docstring); ``keyframe`` is the latest
        (``tracking.photometric``, ``tracking.geometry``)."""
        usable = ~mask.excluded() if mask.masked else None
        frame = FrameLevels(obs, usable, self._cfg)
        target = self._target(keyframe)
        surface = self._surface(keyframe, frame) if target is None else None
        if start.aligned is not None and not mask.masked:
            result = start.aligned
        else:
            result = self._first(static, frame, start.T_cw, usable, surface, target)
            result = replace(result, iterations=result.iterations + start.iterations)
        tracked = Tracked(result.T_cw, result.iterations, result.loss, self._diverged(result.pixels, result.loss),
                          start.init)
        if tracked.failed and self._cfg.recovery and self._previous is not None:
            tracked = self._recover(static, frame, start, usable, surface, target, tracked)
        if tracked.failed:
            self._failed_in_a_row += 1
        else:
            self._failed_in_a_row = 0
            self._losses.append(tracked.loss)
            self._previous = (obs, usable)
        return tracked

    def _target(self, keyframe: Keyframe) -> Keyframe | None:
        """The keyframe the Gauss-Newton tracker aligns to (``tracking.photometric`` keyframe), if any."""
        if self._cfg.method != "gauss_newton" or self._cfg.photometric != "keyframe":
            return None
        return keyframe if keyframe is not None and keyframe.obs is not None else None

    def _surface(self, keyframe: Keyframe, frame: FrameLevels) -> SurfaceView | None:
        return keyframe_surface(keyframe, frame, self._cfg) if self._cfg.method == "gauss_newton" else None

    def _first(self, static: StaticMap, frame: FrameLevels, T_cw_init: Tensor, usable: Tensor | None,
               surface: SurfaceView | None, target: Keyframe | None) -> TrackingResult:
        """One try of the first stage from ``T_cw_init``: Adam on renders, or Gauss-Newton alignment
        to ``target``'s RGB-D image (when given) or to a render (``surface``: its geometry)."""
        if self._cfg.method == "adam":
            return track(static, frame.obs, T_cw_init, self._cfg, usable)
        if target is not None:
            return self._align_to_keyframe(frame, target, T_cw_init)
        gaussians = detached(static.gaussians())
        with torch.no_grad():
            out = render(frame.obs.camera(T_cw_init), gaussians)
        result = align_to_render(frame, out, T_cw_init, T_cw_init, self._cfg, self._cfg.levels, surface)
        if not self._cfg.polish_iterations or not result.pixels:
            return result
        polished = refine_pose(frame.obs, result.T_cw, lambda T_cw: render(frame.obs.camera(T_cw), gaussians),
                               self._cfg, self._cfg.polish_iterations, usable)
        return TrackingResult(polished.T_cw, result.iterations + polished.iterations, polished.loss, polished.pixels)

    def _align_to_keyframe(self, frame: FrameLevels, keyframe: Keyframe, T_cw_init: Tensor) -> TrackingResult:
        """Gauss-Newton alignment of ``frame`` to ``keyframe``'s RGB-D image (its static pixels, at
        its pose) from ``T_cw_init`` [4, 4], ``tracking.levels`` iterations."""
        return align_to_frame(frame, keyframe.obs, keyframe.static_pixels, keyframe.T_cw, T_cw_init, self._cfg,
                              self._cfg.levels)

    def _recover(self, static: StaticMap, frame: FrameLevels, start: Start, usable: Tensor | None,
                 surface: SurfaceView | None, target: Keyframe | None, first: Tracked) -> Tracked:
        """Second chances for a failed frame (module docstring)."""
        previous_obs, previous_usable = self._previous
        T_cw_previous = se3_inverse(self._trajectory.poses_wc[self._trajectory.frames.index(previous_obs.index)])
        iterations = first.iterations
        odometries = []
        for init, T0 in (("odometry_velocity", start.T_cw), ("odometry", T_cw_previous)):
            odo = align_to_frame(frame, previous_obs, previous_usable, T_cw_previous, T0, self._cfg,
                                 self._cfg.odometry_levels)
            iterations += odo.iterations
            if not self._diverged(odo.pixels, odo.loss):
                odometries.append((odo.loss, init, odo.T_cw))
        odometries.sort(key=lambda o: o[0])
        starts = [(init, T_cw) for _, init, T_cw in odometries] + [("previous_pose", T_cw_previous)]
        best = None
        for init, T0 in starts:
            result = self._first(static, frame, T0, usable, surface, target)
            iterations += result.iterations
            if not self._diverged(result.pixels, result.loss) and (best is None or result.loss < best[1].loss):
                best = (init, result)
        if best is not None:
            return Tracked(best[1].T_cw, iterations, best[1].loss, False, best[0], True)
        T_cw = odometries[0][2] if odometries else start.predicted
        if self._cfg.reanchor_after and self._failed_in_a_row >= self._cfg.reanchor_after and odometries:
            self._losses.clear()
            return Tracked(T_cw, iterations, first.loss, False, "reanchored", True)
        return Tracked(T_cw, iterations, first.loss, True, odometries[0][1] if odometries else "constant_velocity")

    def refine(self, static: StaticGaussians, dynamic: DynamicGaussians, obs: Observation, T_cw: Tensor,
               time: float, keyframe: Keyframe) -> TrackingResult | None:
        """The second stage from the first stage's ``T_cw`` [4, 4] at the frame's ``time`` (seconds
        since the first frame), ``keyframe`` the latest; None when it is off
        (``tracking.joint_iterations`` 0)."""
        if not self._cfg.joint_iterations:
            return None
        return refine_with_dynamic(static, dynamic, obs, T_cw, time, self._cfg, keyframe)

    def _doubtful(self, loss: float) -> bool:
        """A prealignment's loss not finite, or above ``DOUBTFUL_RATIO`` times the median of the
        recent tracked losses (at least 3 known)."""
        return not math.isfinite(loss) or self._above_recent(loss, DOUBTFUL_RATIO)

    def _diverged(self, pixels: int, loss: float) -> bool:
        if pixels == 0 or not math.isfinite(loss):
            return True
        ratio = self._cfg.max_loss_ratio
        return ratio > 0 and self._above_recent(loss, ratio)

    def _above_recent(self, loss: float, ratio: float) -> bool:
        """``loss`` above ``ratio`` times the median of the recent tracked losses (at least 3 known)."""
        return len(self._losses) >= 3 and loss > ratio * statistics.median(self._losses)

    def state_dict(self) -> dict:
        previous = None
        if self._previous is not None:
            previous = {"obs": self._previous[0].state_dict(), "usable": self._previous[1]}
        return {"losses": list(self._losses), "trajectory": self._trajectory.state_dict(),
                "failed_in_a_row": self._failed_in_a_row, "previous": previous}

    def load_state_dict(self, state: dict) -> None:
        self._losses.clear()
        self._losses.extend(state["losses"])
        self._trajectory.load_state_dict(state["trajectory"])
        self._failed_in_a_row = state["failed_in_a_row"]
        previous = state["previous"]
        self._previous = None if previous is None else (Observation.from_state(previous["obs"]), previous["usable"])
