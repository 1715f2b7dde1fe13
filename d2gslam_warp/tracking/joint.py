"""Second tracking stage (paper Sec. 3.D): refine the pose with the static and dynamic maps together.

The first stage (``track.py``) fits the pose to the static map on the static pixels only, because
dynamic Gaussians that do not yet describe the moving content would pull the pose towards their
errors. Once they do, the moving content is extra evidence for the pose, most of all when little
static scene is in view. This stage starts from the first stage's pose and minimises the same
photometric-geometric loss on the render of both maps, the dynamic Gaussians sliced at the
frame's time, over every pixel with valid depth. The maps are held fixed: the scene side of the
joint refinement is the dynamic mapping that follows at the refined pose (with the dynamic
Gaussians free as well, they took up the pose error: a perturbed pose ended further from the
truth while the loss fell).

When the dynamic map is mature enough for this is the caller's decision
(:meth:`d2gslam_warp.mapping.dynamic_stage.DynamicMappingStage.mature`).
"""

import torch
from torch import Tensor

from d2gslam_warp.config import TrackingConfig
from d2gslam_warp.mapping.keyframes import Keyframe
from d2gslam_warp.observation import Observation
from d2gslam_warp.render import DynamicGaussians, StaticGaussians, detached, render
from d2gslam_warp.tracking.dense import FrameLevels, align_to_render, keyframe_surface
from d2gslam_warp.tracking.track import TrackingResult, refine_pose


def refine_with_dynamic(static: StaticGaussians, dynamic: DynamicGaussians, obs: Observation, T_cw_init: Tensor,
                        time: float, cfg: TrackingConfig, keyframe: Keyframe | None = None) -> TrackingResult:
    """Refine the first stage's ``T_cw_init`` [4, 4] (world-to-camera) against both maps at
    ``time`` (seconds since the first frame), held fixed, over every pixel: Gauss-Newton alignment
    to their render at ``T_cw_init`` (``tracking.method`` gauss_newton; the geometric residuals
    against ``keyframe``'s depth with ``tracking.geometry`` keyframe, else the render's), or at most
    ``cfg.joint_iterations`` Adam steps (adam), which return ``T_cw_init`` itself when no step
    lowered the loss."""
    static, dynamic = detached(static), detached(dynamic)
    if cfg.method == "gauss_newton":
        frame = FrameLevels(obs, None, cfg)
        surface = keyframe_surface(keyframe, frame, cfg)
        with torch.no_grad():
            out = render(obs.camera(T_cw_init), static, dynamic, time)
        return align_to_render(frame, out, T_cw_init, T_cw_init, cfg, cfg.levels, surface)
    return refine_pose(obs, T_cw_init, lambda T_cw: render(obs.camera(T_cw), static, dynamic, time), cfg,
                       cfg.joint_iterations)
