"""Pose interpolation against scipy Slerp and numpy linear interpolation."""

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from d2gslam_warp.geometry.interpolation import interpolate_poses


def sample_trajectory(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Sample times with one 0.5 s gap and random rigid poses."""
    rng = np.random.default_rng(seed)
    t = np.array([0.0, 0.1, 0.2, 0.3, 0.8, 0.9])
    T = np.tile(np.eye(4), (len(t), 1, 1))
    T[:, :3, :3] = Rotation.random(len(t), random_state=seed).as_matrix()
    T[:, :3, 3] = rng.normal(size=(len(t), 3))
    return t, T


def test_matches_scipy_slerp_and_linear_translation():
    t, T = sample_trajectory(0)
    rng = np.random.default_rng(1)
    queries = np.concatenate([rng.uniform(0.0, 0.3, 20), rng.uniform(0.8, 0.9, 5)])
    out, valid = interpolate_poses(queries, t, T, max_gap=0.15)
    assert valid.all() and out.dtype == np.float64
    R_ref = Slerp(t, Rotation.from_matrix(T[:, :3, :3]))(queries).as_matrix()
    np.testing.assert_allclose(out[:, :3, :3], R_ref, atol=1e-12)
    for axis in range(3):
        expected = np.interp(queries, t, T[:, axis, 3])
        np.testing.assert_allclose(out[:, axis, 3], expected, atol=1e-12)
    np.testing.assert_array_equal(out[:, 3], np.tile([0, 0, 0, 1.0], (len(queries), 1)))


def test_exact_samples_outside_and_gaps():
    t, T = sample_trajectory(2)
    queries = np.array([0.2, 0.9, 0.0, -0.01, 0.95, 0.5, 0.3])
    out, valid = interpolate_poses(queries, t, T, max_gap=0.15)
    np.testing.assert_array_equal(valid, [True, True, True, False, False, False, True])
    np.testing.assert_array_equal(out[0], T[2])
    np.testing.assert_array_equal(out[1], T[5])
    np.testing.assert_array_equal(out[2], T[0])
    np.testing.assert_array_equal(out[6], T[3])  # a sample next to a gap is still exact
    for i in (3, 4, 5):
        np.testing.assert_array_equal(out[i], np.eye(4))
    _, valid_wide = interpolate_poses(queries, t, T, max_gap=1.0)
    assert valid_wide[5]


def test_single_and_no_samples():
    t, T = sample_trajectory(3)
    out, valid = interpolate_poses(np.array([0.0, 0.05]), t[:1], T[:1], max_gap=1.0)
    np.testing.assert_array_equal(valid, [True, False])
    np.testing.assert_array_equal(out[0], T[0])
    out, valid = interpolate_poses(np.array([0.0]), t[:0], T[:0], max_gap=1.0)
    assert not valid.any() and out.shape == (1, 4, 4)
