"""Revising the masks of the frames just before a mover was first found.

Two-frame geometry finds a slow mover only once it has moved enough, often a few frames after it
came into view, and meanwhile those frames were tracked and mapped with the mover in them (frame 0
always is: nothing can be seen to move yet). Once a frame's mask holds the mover with evidence of
its own, confirmed over ``separation.confirm_frames`` frames (``MotionMask.revisable``: a false
detection of one frame, or a segment kept only by carrying, is not spread over others), it is
carried back one frame at a time through the estimated relative pose, onto the earlier frame's
pixels that land on it at its depth (within ``separation.agree_margin``, anywhere within
``separation.reach`` pixels: the same point in both frames, so a mover that moved on is not
carried onto what it covers later), and each earlier frame keeps the depth segments and the large
smooth surfaces mostly covered (``refine.carried_regions``, as carrying forward does: a box on a
table is one depth segment with the table but a surface of its own), for as long as it reaches
one, over a window of recent frames; the frames it reaches that already hold it are walked
through. The caller takes the added pixels out of the keyframes among them and the Gaussians
mapped from there out of the map.
"""

from collections.abc import Callable
from dataclasses import dataclass

from torch import Tensor

from d2gslam_warp.config import SeparationConfig
from d2gslam_warp.geometry.se3 import se3_inverse
from d2gslam_warp.observation import Observation
from d2gslam_warp.separation.carry import lookup
from d2gslam_warp.separation.components import Components
from d2gslam_warp.separation.evidence import reach_of
from d2gslam_warp.separation.refine import carried_regions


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


def revise_backwards(recent: list[RecentFrame], confirmed: Tensor, surfaces: Callable[[Observation], Components],
                     cfg: SeparationConfig) -> list[tuple[RecentFrame, Tensor]]:
    """Carry ``confirmed`` [H, W] bool, the revisable part of the last frame's mask
    (``MotionMask.revisable``), back through the earlier frames of ``recent`` (oldest first),
    updating their ``moving`` masks in place; ``surfaces`` gives a frame's smooth surfaces
    (``surfaces.surface_segments``).

    Returns:
        (frame, added [H, W] bool pixels) for each earlier frame whose mask grew, newest first; the
        walk stops at the first frame where the carried mask keeps nothing.
    """
    revised = []
    carried_from, later = confirmed, recent[-1]
    for earlier in reversed(recent[:-1]):
        k = earlier.obs.intrinsics
        landing = lookup(earlier.obs.depth, later.T_cw @ se3_inverse(earlier.T_cw), k)
        carried = landing.agreeing(landing.values(carried_from, False), later.obs.depth, cfg.agree_margin,
                                   reach_of(cfg, k))
        if not bool(carried.any()):
            break
        grown = carried_regions(carried, earlier.obs.depth, surfaces(earlier.obs), cfg, k)[1]
        if not bool(grown.any()):
            break
        added = grown & ~earlier.moving
        if bool(added.any()):
            earlier.moving = earlier.moving | added
            revised.append((earlier, added))
        carried_from, later = grown, earlier
    return revised
