"""Reader for the Bonn RGB-D Dynamic dataset (TUM layout, its own camera and ground-truth frame).

Bonn's ``groundtruth.txt`` is given in the motion-capture frame of the markers, not of the camera;
the dataset's published correction is ``T_wc = T_ROS^T @ T @ T_ROS @ T_m``. The 3x3 block of
``T_m`` is a calibrated, slightly non-orthonormal matrix, so the corrected rotation is replaced by
its nearest rotation (SVD); the corrected translation, which ATE uses, is kept exactly.
"""

from pathlib import Path

import numpy as np

from d2gslam_warp.data.frame import Sequence
from d2gslam_warp.data.tum import open_tum_sequence
from d2gslam_warp.geometry.camera import Intrinsics

BONN_CAMERA = Intrinsics(542.822841, 542.576870, 315.593520, 237.756098, 640, 480,
                         distortion=(0.039903, -0.099343, -0.000730, -0.000144, 0.0))
"""The published calibration of the Bonn RGB-D Dynamic dataset's colour camera (640x480)."""

T_ROS = np.array([[-1.0, 0, 0, 0], [0, 0, 1, 0], [0, 1, 0, 0], [0, 0, 0, 1]])
T_M = np.array([[1.0157, 0.1828, -0.2389, 0.0113], [0.0009, -0.8431, -0.6413, -0.0098],
                [-0.3009, 0.6147, -0.8085, 0.0111], [0.0, 0.0, 0.0, 1.0]])


def correct_bonn_groundtruth(T_raw: np.ndarray) -> np.ndarray:
    """Camera-to-world poses from Bonn's raw ground truth.

    Args:
        T_raw: [N, 4, 4] float64 poses read from Bonn's groundtruth.txt.

    Returns:
        [N, 4, 4] float64 ``T_wc``: translation ``(T_ROS^T T_raw T_ROS T_m)[:3, 3]`` and the nearest
        rotation to the corrected 3x3 block.
    """
    T = T_ROS.T @ T_raw @ T_ROS @ T_M
    U, _, Vt = np.linalg.svd(T[:, :3, :3])
    fix = np.ones((len(T), 3))
    fix[:, 2] = np.sign(np.linalg.det(U @ Vt))
    T[:, :3, :3] = (U * fix[:, None, :]) @ Vt
    return T


def open_bonn_sequence(path: str | Path, intrinsics: Intrinsics | None = None, **kwargs) -> Sequence:
    """Open a Bonn RGB-D Dynamic folder; keyword arguments as :func:`open_tum_sequence`.

    Uses Bonn's camera unless ``intrinsics`` is given, and corrects its ground truth.
    """
    return open_tum_sequence(path, intrinsics=intrinsics or BONN_CAMERA,
                             gt_correction=correct_bonn_groundtruth, **kwargs)
