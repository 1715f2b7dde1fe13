"""Bonn reader: the published ground-truth correction and camera."""

import numpy as np
from scipy.spatial.transform import Rotation

from d2gslam_warp.data.bonn import BONN_CAMERA, T_M, T_ROS, correct_bonn_groundtruth, open_bonn_sequence


def test_correction_translation_is_exact_formula_and_rotation_orthonormal():
    rng = np.random.default_rng(0)
    T = np.tile(np.eye(4), (10, 1, 1))
    T[:, :3, :3] = Rotation.random(10, random_state=1).as_matrix()
    T[:, :3, 3] = rng.normal(size=(10, 3))
    out = correct_bonn_groundtruth(T)
    for k in range(10):
        ref = T_ROS.T @ T[k] @ T_ROS @ T_M
        np.testing.assert_allclose(out[k, :3, 3], ref[:3, 3], atol=1e-12)
        R = out[k, :3, :3]
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) > 0
        # The nearest rotation is close to the (nearly orthonormal) corrected block.
        assert np.abs(R - ref[:3, :3]).max() < 0.2


def test_bonn_reader_uses_bonn_camera_and_corrects(make_tum_folder):
    folder = make_tum_folder("rgbd_bonn_test", size=(640, 480), frames=2, intrinsics=False)
    seq = open_bonn_sequence(folder)
    assert seq.intrinsics == BONN_CAMERA
    raw = np.eye(4)
    raw[0, 3] = 0.0
    expected = (T_ROS.T @ raw @ T_ROS @ T_M)[:3, 3]
    np.testing.assert_allclose(seq[0].T_wc_gt[:3, 3], expected, atol=1e-9)
