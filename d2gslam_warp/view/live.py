"""``d2gslam run --viewer``: the map in the browser while the run goes on.

After a frame, :meth:`LiveView.offer` redraws the scene (static splats, the dynamic map sliced at
the frame's time, the trajectory so far, the frame's frustum with its image, moving pixels
tinted) only when the time since the last redraw is at least ``budget`` times the last redraw's
own duration and at least ``min_period`` seconds: the redraws then take at most ``1 / (budget +
1)`` of the run's wall time (4.8 % with the default 20). The scene names follow
``view/server.py``.
"""

import math
import time

import numpy as np
import viser

from d2gslam_warp.pipeline_view import PipelineView
from d2gslam_warp.view.content import (dynamic_splats, first_frame_viewpoint, path_segments, pose_wxyz_position,
                                       static_splats, tinted, visible)
from d2gslam_warp.view.server import CURRENT_COLOUR, ESTIMATED_COLOUR, set_initial_camera


class LiveView:
    """Throttled redraws of a running pipeline into a viser server.

    Args:
        server: the viser server.
        budget: wait at least this many times the last redraw's duration between redraws.
        min_period: and at least this many seconds.
        min_opacity: sliced dynamic Gaussians fainter than this are not drawn.
    """

    def __init__(self, server: viser.ViserServer, budget: float = 20.0, min_period: float = 0.5,
                 min_opacity: float = 0.02):
        self.server = server
        self.budget = budget
        self.min_period = min_period
        self.min_opacity = min_opacity
        self.last_end = -math.inf
        self.last_cost = 0.0
        self.redraws = 0
        self.seconds = 0.0

    def due(self) -> bool:
        """Whether enough time has passed since the last redraw (module docstring)."""
        return time.perf_counter() - self.last_end >= max(self.min_period, self.budget * self.last_cost)

    def offer(self, view: PipelineView, rgb: np.ndarray, mask: np.ndarray, force: bool = False) -> bool:
        """Redraw from the pipeline's ``view`` after its latest frame, if due (or ``force``).

        Args:
            rgb: [H, W, 3] uint8 RGB of the latest frame; mask: [H, W] bool its motion mask.

        Returns:
            Whether it redrew.
        """
        if not (force or self.due()):
            return False
        start = time.perf_counter()
        self.draw(view, rgb, mask)
        end = time.perf_counter()
        self.last_cost, self.last_end = end - start, end
        self.redraws += 1
        self.seconds += self.last_cost
        return True

    def draw(self, view: PipelineView, rgb: np.ndarray, mask: np.ndarray) -> None:
        scene = self.server.scene
        g = static_splats(view.static_gaussians())
        scene.add_gaussian_splats("/map/static", g.centers, g.covariances, g.rgbs, g.opacities)
        poses = view.poses_wc().cpu().numpy().astype(np.float64)
        if self.redraws == 0:
            set_initial_camera(self.server, first_frame_viewpoint(poses[0], g.centers))
        latest = view.latest()
        now = view.time_of(latest.timestamp) if latest is not None else 0.0
        if view.dynamic_gaussians:
            d = visible(dynamic_splats(view.dynamic_map(), now), self.min_opacity)
            if len(d):
                scene.add_gaussian_splats("/map/dynamic", d.centers, d.covariances, d.rgbs, d.opacities)
        if len(poses) > 1:
            scene.add_line_segments("/trajectory/estimated", path_segments(poses), ESTIMATED_COLOUR, thickness=2.0,
                                    thickness_units="screen")
        k = latest.intrinsics if latest is not None else None
        if k is not None:
            wxyz, position = pose_wxyz_position(poses[-1])
            scene.add_camera_frustum("/frames/current", 2.0 * math.atan(0.5 * k.height / k.fy), k.width / k.height,
                                     scale=0.05, color=CURRENT_COLOUR, image=tinted(rgb, mask), wxyz=wxyz,
                                     position=position, thickness=2.0, thickness_units="screen")

    def summary(self, run_seconds: float) -> dict:
        """Redraw count and time, and their share of ``run_seconds`` (for metrics.json)."""
        return {"redraws": self.redraws, "seconds": self.seconds,
                "share_of_run": self.seconds / run_seconds if run_seconds > 0 else 0.0}
