"""The separation stage: each frame's motion mask, and the revision of the recent frames' masks.

It owns the segmenter, the detector's hold (``hold.py``), the revision window: the last
``separation.hold_frames + 1`` frames with their poses and masks (``revise.py``), and the reference
frames of the long baseline: one kept every ``separation.baseline_frames`` frames, the older of the
last two compared with each frame (``motion_mask.Reference``), so a frame is compared with one
between ``baseline_frames`` and twice that many frames back (the first frame, before that). The
mask of a frame is computed at the predicted pose and, once tracking has run, again at the tracked
pose (``separation.recheck``); the second one is the mask the frame keeps (``accept``): it is held
for the next frame, mapped with and written. A mispredicted pose makes whole surfaces look as if
they had moved, which is why the first mask only guides tracking. The smooth surfaces of a frame
are cut once, for both its masks, for it as a reference frame and for revision.
"""

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

from d2gslam_warp.config import SeparationConfig
from d2gslam_warp.geometry.se3 import se3_inverse
from d2gslam_warp.observation import Observation
from d2gslam_warp.render.types import RenderOutput
from d2gslam_warp.separation.components import Components
from d2gslam_warp.separation.hold import Hold
from d2gslam_warp.separation.morphology import dilate
from d2gslam_warp.separation.motion_mask import MotionMask, Reference, motion_mask, no_motion
from d2gslam_warp.separation.revise import RecentFrame, revise_backwards
from d2gslam_warp.separation.segmenter import make_segmenter
from d2gslam_warp.separation.surfaces import surface_segments
from d2gslam_warp.timing import Clock


@dataclass
class RevisedMask:
    """An earlier frame's mask after revision.

    Attributes:
        index: the frame's index.
        mask: [H, W] bool its revised motion mask.
        added: [H, W] bool the pixels the revision added, grown by the mask's ring
            (``MotionMask.excluded``): they leave the static map.
    """

    index: int
    mask: Tensor
    added: Tensor


class SeparationStage:
    """Motion masks of a run's frames (module docstring).

    Args:
        cfg: the ``separation`` settings.
        device: the compute device.
    """

    def __init__(self, cfg: SeparationConfig, device: torch.device):
        self._cfg = cfg
        self._segmenter = make_segmenter(cfg, device) if cfg.enabled else None
        self._hold = Hold(cfg.hold_frames)
        self._recent: deque[RecentFrame] = deque(maxlen=cfg.hold_frames + 1)
        self._references: deque[RecentFrame] = deque(maxlen=2)
        self._surfaces: dict[int, Components] = {}

    @property
    def window(self) -> int:
        """Frames whose masks revision may still change, the newest included."""
        return self._recent.maxlen

    def latest(self) -> Observation | None:
        """The newest frame (None before the first)."""
        return self._recent[-1].obs if self._recent else None

    def oldest_frame(self) -> int:
        """Index of the oldest frame revision can still reach."""
        return self._recent[0].obs.index

    def start(self, obs: Observation, T_cw: Tensor) -> MotionMask:
        """The first frame, at world-to-camera ``T_cw`` [4, 4]: nothing can be seen to move yet."""
        mask = no_motion(obs)
        self._recent.append(RecentFrame(obs, T_cw, mask.moving))
        self._keep_reference(obs, T_cw, mask)
        return mask

    def _keep_reference(self, obs: Observation, T_cw: Tensor, mask: MotionMask) -> None:
        baseline = self._cfg.baseline_frames
        if baseline > 0 and (not self._references or obs.index - self._references[-1].obs.index >= baseline):
            self._references.append(RecentFrame(obs, T_cw, mask.moving))

    def _reference(self, obs: Observation, T_cw: Tensor) -> Reference | None:
        """The older of the last two reference frames (the first frame until there are two), once
        it is older than the previous frame."""
        if not self._references or obs.index - self._references[0].obs.index < 2:
            return None
        frame = self._references[0]
        return Reference(frame.obs, frame.T_cw @ se3_inverse(T_cw), lambda: self._surfaces_of(frame.obs))

    def _surfaces_of(self, frame: Observation) -> Components:
        """The smooth surfaces of ``frame`` (the one being separated, a reference frame or one in
        the revision window), cut once for its masks, the gone-surface test and revision while it
        is any of these (those of the frames that left them all are dropped)."""
        if frame.index not in self._surfaces:
            kept = {f.obs.index for f in (*self._recent, *self._references)}
            self._surfaces = {i: s for i, s in self._surfaces.items() if i in kept}
            self._surfaces[frame.index] = surface_segments(frame.depth, frame.intrinsics, self._cfg)
        return self._surfaces[frame.index]

    def mask(self, obs: Observation, T_cw: Tensor, T_wc_previous: Tensor, render_static: Callable[[], RenderOutput],
             clock: Clock) -> MotionMask:
        """The frame's motion mask with its camera at ``T_cw`` [4, 4] world-to-camera (none when
        separation is off).

        Args:
            T_wc_previous: [4, 4] camera-to-world pose of the frame before.
            render_static: renders the static map at ``T_cw`` (called only when something moves).
            clock: charges each part's time (``motion_mask``).
        """
        if not self._cfg.enabled:
            return no_motion(obs)
        T_pc = se3_inverse(T_wc_previous) @ se3_inverse(T_cw)
        previous = self._recent[-1].obs
        return motion_mask(obs, previous, T_pc, render_static, self._cfg, self._segmenter, self._hold.held(), clock,
                           self._reference(obs, T_cw), lambda: self._surfaces_of(obs))

    def accept(self, obs: Observation, T_cw: Tensor, mask: MotionMask, revise: bool,
               clock: Clock) -> list[RevisedMask]:
        """Keep ``mask`` as the frame's mask (held for the next frame, in the revision window at the
        frame's pose ``T_cw`` [4, 4]) and, with ``revise`` (tracking succeeded), carry its confirmed
        part with evidence of its own back over the recent frames (``MotionMask.revisable``, timed
        as ``revise`` by ``clock``); returns the masks that revision changed, newest first."""
        self._hold.remember(mask)
        self._recent.append(RecentFrame(obs, T_cw, mask.moving))
        self._keep_reference(obs, T_cw, mask)
        if not (revise and self._cfg.enabled and mask.masked):
            return []
        with clock.stage("revise"):
            revised = revise_backwards(list(self._recent), mask.revisable(self._cfg.confirm_frames),
                                       self._surfaces_of, self._cfg)
        return [RevisedMask(frame.obs.index, frame.moving, dilate(added, mask.ring)) for frame, added in revised]

    def follow(self, motion: Tensor, keyframe_of: dict[int, int]) -> None:
        """Move the recent frames with their keyframes' world-frame motion ``motion`` [K, 4, 4]
        (bundle adjustment); ``keyframe_of`` maps a frame index to its keyframe."""
        inverse = se3_inverse(motion)
        for frame in (*self._recent, *self._references):
            frame.T_cw = frame.T_cw @ inverse[keyframe_of[frame.obs.index]]

    def state_dict(self) -> dict:
        return {"hold": self._hold.state_dict(), "recent": [frame.state_dict() for frame in self._recent],
                "references": [frame.state_dict() for frame in self._references]}

    def load_state_dict(self, state: dict) -> None:
        self._hold.load_state_dict(state["hold"])
        self._surfaces = {}
        for frames, key in ((self._recent, "recent"), (self._references, "references")):
            frames.clear()
            frames.extend(RecentFrame.from_state(frame) for frame in state[key])
