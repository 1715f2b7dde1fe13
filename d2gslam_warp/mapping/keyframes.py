"""Keyframes: the frames the static map is fitted to, and when a frame becomes one (enough motion
since the last keyframe, too little map coverage, or time)."""

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from d2gslam_warp.config import MappingConfig
from d2gslam_warp.observation import Observation

COVERED_ALPHA = 0.5
"""A pixel the map renders with a larger alpha is covered by the map (keyframe coverage)."""


@dataclass
class Keyframe:
    """A frame kept for mapping.

    Attributes:
        index: the frame's index in the sequence.
        obs: its observation (None once retired).
        T_cw: [4, 4] float32 its world-to-camera pose.
        static_pixels: [H, W] bool the pixels of the static scene when moving content was
            detected (None: every pixel; None once retired).

    A keyframe that mapping no longer revisits is retired: it keeps only its index and pose, so
    memory does not grow with the length of the run.
    """

    index: int
    obs: Observation | None
    T_cw: Tensor
    static_pixels: Tensor | None = None

    def retire(self) -> None:
        """Drop the images and the static pixels; the index and the pose stay."""
        self.obs = None
        self.static_pixels = None

    def state_dict(self) -> dict:
        return {"index": self.index, "obs": None if self.obs is None else self.obs.state_dict(), "T_cw": self.T_cw,
                "static_pixels": self.static_pixels}

    @classmethod
    def from_state(cls, state: dict) -> "Keyframe":
        obs = None if state["obs"] is None else Observation.from_state(state["obs"])
        return cls(state["index"], obs, state["T_cw"], state["static_pixels"])


def relative_motion(T_cw_a: Tensor, T_cw_b: Tensor) -> tuple[float, float]:
    """(translation in metres, rotation in degrees) between two world-to-camera poses [4, 4]."""
    T_ab = T_cw_a @ torch.linalg.inv(T_cw_b)
    translation = float(torch.linalg.norm(T_ab[:3, 3]))
    cos = float(((torch.trace(T_ab[:3, :3]) - 1.0) / 2.0).clamp(-1.0, 1.0))
    return translation, math.degrees(math.acos(cos))


def is_keyframe(T_cw: Tensor, T_cw_last_keyframe: Tensor, coverage: float, frames_since: int,
                cfg: MappingConfig) -> bool:
    """Whether the frame at ``T_cw`` becomes a keyframe.

    Args:
        T_cw, T_cw_last_keyframe: [4, 4] world-to-camera poses of this frame and the last keyframe.
        coverage: share of the frame's valid-depth pixels that the map covers (``COVERED_ALPHA``).
        frames_since: frames since the last keyframe.
        cfg: thresholds (keyframe_translation m, keyframe_rotation deg, keyframe_overlap, keyframe_every).
    """
    translation, rotation = relative_motion(T_cw, T_cw_last_keyframe)
    return (translation > cfg.keyframe_translation or rotation > cfg.keyframe_rotation
            or coverage < cfg.keyframe_overlap or frames_since >= cfg.keyframe_every)
