"""Revising the masks of the frames just before a mover was first found.

Two-frame geometry finds a slow mover only once it has moved enough, often a few frames after it
came into view, and meanwhile those frames were tracked and mapped with the mover in them (frame 0
always is: nothing can be seen to move yet). Once a frame's mask holds the mover, confirmed over
``separation.confirm_frames`` frames (a false detection of one frame is not spread over others),
it is carried back one frame at a time (``carry.carry_mask`` through the estimated relative pose,
each earlier frame's depth-continuous segments taken whole where mostly covered,
``refine.grow_carried``) for as long as it reaches a segment, over a window of recent frames; the
frames it reaches that already hold it are walked through. The caller takes the added pixels out
of the keyframes among them and the Gaussians mapped from there out of the map.
"""

from dataclasses import dataclass

from torch import Tensor

from d2gslam_warp.config import SeparationConfig
from d2gslam_warp.geometry.se3 import se3_inverse
from d2gslam_warp.observation import Observation
from d2gslam_warp.resolution import length_at_resolution
from d2gslam_warp.separation.carry import carry_mask
from d2gslam_warp.separation.morphology import dilate
from d2gslam_warp.separation.refine import grow_carried


@dataclass
class RecentFrame:
    """A frame inside the revision window.

    Attributes:
        obs: the frame.
        T_cw: [4, 4] its estimated world-to-camera pose.
        moving: [H, W] bool its motion mask so far.
    """

    obs: Observation
    T_cw: Tensor
    moving: Tensor

    def state_dict(self) -> dict:
        return {"obs": self.obs.state_dict(), "T_cw": self.T_cw, "moving": self.moving}

    @classmethod
    def from_state(cls, state: dict) -> "RecentFrame":
        return cls(Observation.from_state(state["obs"]), state["T_cw"], state["moving"])


def revise_backwards(recent: list[RecentFrame], confirmed: Tensor,
                     cfg: SeparationConfig) -> list[tuple[RecentFrame, Tensor]]:
    """Carry ``confirmed`` [H, W] bool, the confirmed part of the last frame's mask, back through
    the earlier frames of ``recent`` (oldest first), updating their ``moving`` masks in place.

    Returns:
        (frame, added [H, W] bool pixels) for each earlier frame whose mask grew, newest first; the
        walk stops at the first frame where the carried mask covers no segment.
    """
    revised = []
    carried_from, T_lw = confirmed, recent[-1].T_cw
    for earlier in reversed(recent[:-1]):
        k = earlier.obs.intrinsics
        carried = carry_mask(earlier.obs.depth, carried_from, T_lw @ se3_inverse(earlier.T_cw), k)
        if not bool(carried.any()):
            break
        grown = grow_carried(carried, earlier.obs.depth, cfg.depth_step, cfg.carry_share)
        if not bool(grown.any()):
            break
        added = dilate(grown, length_at_resolution(cfg.dilation, k.width, k.height)) & ~earlier.moving
        if bool(added.any()):
            earlier.moving = earlier.moving | added
            revised.append((earlier, added))
        carried_from, T_lw = grown, earlier.T_cw
    return revised
