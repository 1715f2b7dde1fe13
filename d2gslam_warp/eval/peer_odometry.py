"""A peer baseline for tracking: Open3D's dense RGB-D odometry, frame to frame, poses chained.

Each frame ``i >= 1`` is registered to frame ``i - 1`` with
``open3d.pipelines.odometry.compute_rgbd_odometry`` and the hybrid (photometric + geometric)
Jacobian term, starting from identity. Open3D returns the transform ``trans`` that maps points of
the source camera into the target camera; with source = frame ``i`` and target = frame ``i - 1``
that is ``T_{c(i-1) c(i)}``, so ``T_wc[i] = T_wc[i - 1] @ trans``. The first pose is identity
(the world frame is the first camera); ATE aligns the trajectory to ground truth, so this choice
does not change it.

Open3D is imported inside the functions that need it: the rest of the package imports without it.
"""

import time
from dataclasses import dataclass

import numpy as np

from d2gslam_warp.data.frame import Frame, Sequence
from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.open3d_loader import import_open3d

COARSEST_ROWS = 120
"""Pyramid levels are chosen so the coarsest has about this many rows (Open3D's default pyramid
of 3 levels at 640x480 ends at 160x120)."""

ITERATIONS_COARSE_TO_FINE = (20, 10, 5)
"""Gauss-Newton iterations per level from the coarsest (Open3D's defaults); deeper levels get 5."""


@dataclass(frozen=True)
class OdometryResult:
    """Chained odometry of a sequence.

    Attributes:
        T_wc: [N, 4, 4] float64 camera-to-world poses, metres; ``T_wc[0]`` is identity.
        failures: number of steps (out of N - 1) that failed (no solution, or too few
            correspondences: see :func:`register_pair`); those steps repeat the previous relative
            motion (identity for the first step).
        odometry_seconds: wall time spent inside ``compute_rgbd_odometry``, seconds (image
            loading and conversion excluded).
        iterations: Gauss-Newton iterations per pyramid level used, coarsest level first.
    """

    T_wc: np.ndarray
    failures: int
    odometry_seconds: float
    iterations: tuple[int, ...]


def pyramid_iterations(height: int) -> list[int]:
    """Iterations per pyramid level, coarsest first, for images of ``height`` rows.

    The number of levels makes the coarsest level about ``COARSEST_ROWS`` rows high at any image
    scale (640x480: 3 levels [20, 10, 5]; 320x240: [20, 10]; 160x120: [20]), so a level of a
    given resolution gets the same iterations whatever the input scale.

    Args:
        height: image height in pixels (>= 1).

    Returns:
        One iteration count per level, ``len`` >= 1.
    """
    levels = max(1, 1 + round(np.log2(max(height, 1) / COARSEST_ROWS)))
    return [ITERATIONS_COARSE_TO_FINE[min(k, len(ITERATIONS_COARSE_TO_FINE) - 1)] for k in range(levels)]


def open3d_intrinsic(intrinsics: Intrinsics):
    """``open3d.camera.PinholeCameraIntrinsic`` of a pinhole camera (distortion ignored)."""
    o3d = import_open3d()

    return o3d.camera.PinholeCameraIntrinsic(intrinsics.width, intrinsics.height, intrinsics.fx, intrinsics.fy,
                                             intrinsics.cx, intrinsics.cy)


def open3d_rgbd(frame: Frame, depth_max: float):
    """``open3d.geometry.RGBDImage`` of a frame: intensity from RGB, depth in metres.

    Args:
        frame: ``rgb`` [H, W, 3] uint8 and ``depth`` [H, W] float32 metres (0 invalid).
        depth_max: depths beyond this many metres become invalid (0).
    """
    o3d = import_open3d()

    color = o3d.geometry.Image(np.ascontiguousarray(frame.rgb, dtype=np.uint8))
    depth = o3d.geometry.Image(np.ascontiguousarray(frame.depth, dtype=np.float32))
    return o3d.geometry.RGBDImage.create_from_color_and_depth(color, depth, depth_scale=1.0, depth_trunc=depth_max,
                                                              convert_rgb_to_intensity=True)


def odometry_option(iterations: list[int], depth_max: float, depth_diff_max: float):
    """``open3d.pipelines.odometry.OdometryOption`` for frame-to-frame registration.

    Args:
        iterations: Gauss-Newton iterations per pyramid level, coarsest first (the list length
            is the number of levels).
        depth_max: pixels deeper than this (metres) are ignored.
        depth_diff_max: largest depth difference (metres) of a source pixel warped into the
            target and the target depth there for the pair to count as a correspondence.

    ``depth_min`` is 0: invalid pixels already have depth 0, so no further near cut is applied.
    """
    o3d = import_open3d()

    return o3d.pipelines.odometry.OdometryOption(
        iteration_number_per_pyramid_level=o3d.utility.IntVector(iterations),
        depth_diff_max=depth_diff_max, depth_min=0.0, depth_max=depth_max)


def correspondence_count(information: np.ndarray) -> int:
    """About how many correspondences an Open3D odometry result rests on.

    Open3D's [6, 6] information matrix sums, per depth-gated correspondence at the final pose,
    three rank-1 terms that each add 1 to one translation diagonal entry, so entry (3, 3) is the
    count (older Open3D releases start the sum from identity, adding a few: harmless here).
    """
    return int(round(float(np.asarray(information)[3, 3])))


def register_pair(source, target, camera, option, min_correspondences: int) -> np.ndarray | None:
    """``T_{target source}`` [4, 4] float64 from Open3D hybrid RGB-D odometry, or None on failure.

    Args:
        source, target: ``open3d.geometry.RGBDImage`` of the moving and the reference frame.
        camera: ``open3d.camera.PinholeCameraIntrinsic`` of both.
        option: ``open3d.pipelines.odometry.OdometryOption``.
        min_correspondences: fewest depth-gated correspondences at the result to accept it.

    Open3D's success flag only says the normal equations were solvable: a pair with no
    correspondence at all "succeeds" with identity. Such results are failures here too.
    """
    odometry = import_open3d().pipelines.odometry

    success, trans, information = odometry.compute_rgbd_odometry(
        source, target, camera, np.eye(4), odometry.RGBDOdometryJacobianFromHybridTerm(), option)
    if not success or correspondence_count(information) < min_correspondences:
        return None
    return np.asarray(trans, dtype=np.float64)


def open3d_rgbd_odometry(sequence: Sequence, depth_max: float = 3.0, depth_diff_max: float = 0.07,
                         min_overlap: float = 0.05) -> OdometryResult:
    """Frame-to-frame Open3D RGB-D odometry (hybrid term) over a sequence, poses chained.

    Each pair is solved from identity. A failed pair (see :func:`register_pair`) repeats the
    previous relative motion (constant velocity; identity for the first pair) and is counted.

    Args:
        sequence: anything with ``len``, indexing to :class:`Frame` and ``.intrinsics`` (the
            intrinsics of the frames as indexed, i.e. after scaling), e.g. a :class:`Sequence`.
        depth_max: depth truncation, metres; farther pixels are unused.
        depth_diff_max: correspondence depth gate, metres (see :func:`odometry_option`).
        min_overlap: fewest correspondences for a pair to count as registered, as a fraction of
            the image's pixels (consecutive fr1/xyz frames at 30 Hz have about 0.6).

    Returns:
        :class:`OdometryResult` with [N, 4, 4] float64 ``T_wc`` (first pose identity).
    """
    o3d = import_open3d()

    intrinsics = sequence.intrinsics
    iterations = pyramid_iterations(intrinsics.height)
    camera = open3d_intrinsic(intrinsics)
    option = odometry_option(iterations, depth_max, depth_diff_max)
    min_correspondences = int(np.ceil(min_overlap * intrinsics.width * intrinsics.height))
    T_wc = [np.eye(4)]
    relative = np.eye(4)
    failures, seconds = 0, 0.0
    target = open3d_rgbd(sequence[0], depth_max)
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        for i in range(1, len(sequence)):
            source = open3d_rgbd(sequence[i], depth_max)
            start = time.perf_counter()
            trans = register_pair(source, target, camera, option, min_correspondences)
            seconds += time.perf_counter() - start
            failures += trans is None
            relative = relative if trans is None else trans
            T_wc.append(T_wc[-1] @ relative)
            target = source
    return OdometryResult(np.stack(T_wc), failures, seconds, tuple(iterations))
