"""Keyframe selection: enough motion since the last keyframe, too little map coverage, or time."""

import math

import torch
from torch import Tensor

from d2gslam_warp.config import MappingConfig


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
        coverage: share of the frame's valid-depth pixels that the map renders with alpha > 0.5.
        frames_since: frames since the last keyframe.
        cfg: thresholds (keyframe_translation m, keyframe_rotation deg, keyframe_overlap, keyframe_every).
    """
    translation, rotation = relative_motion(T_cw, T_cw_last_keyframe)
    return (translation > cfg.keyframe_translation or rotation > cfg.keyframe_rotation
            or coverage < cfg.keyframe_overlap or frames_since >= cfg.keyframe_every)
