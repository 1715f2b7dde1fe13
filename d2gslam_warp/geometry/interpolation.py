"""Pose interpolation at query timestamps (e.g. ground truth at the camera frame times)."""

import numpy as np
import torch

from d2gslam_warp.geometry.rotation import matrix_to_quat, quat_slerp, quat_to_matrix


def interpolate_poses(t_query: np.ndarray, t_samples: np.ndarray, T_samples: np.ndarray,
                      max_gap: float) -> tuple[np.ndarray, np.ndarray]:
    """Poses at query times by linear translation and slerp rotation between bracketing samples.

    The poses may be in any frame convention (e.g. ``T_wc``): translation and rotation blocks are
    interpolated independently. A query that equals a sample time returns that sample exactly.
    A query before the first sample, after the last one, or between two samples more than
    ``max_gap`` seconds apart is invalid and gets the identity.

    Args:
        t_query: [M] float64 query times, seconds, any order.
        t_samples: [N] float64 sample times, seconds, sorted increasing.
        T_samples: [N, 4, 4] float64 rigid transforms at the sample times.
        max_gap: largest accepted time between the two bracketing samples, seconds.

    Returns:
        ``(T, valid)``: [M, 4, 4] float64 interpolated transforms and [M] bool validity.
    """
    t_query = np.asarray(t_query, dtype=np.float64)
    t_samples = np.asarray(t_samples, dtype=np.float64)
    T_samples = np.asarray(T_samples, dtype=np.float64)
    M, N = len(t_query), len(t_samples)
    T = np.tile(np.eye(4), (M, 1, 1))
    if N == 0:
        return T, np.zeros(M, bool)
    hi = np.searchsorted(t_samples, t_query, side="left")
    hi_c = np.minimum(hi, N - 1)
    exact = t_samples[hi_c] == t_query
    inside = (hi > 0) & (hi < N)
    lo_c = np.maximum(hi - 1, 0)
    between = inside & ~exact & (t_samples[hi_c] - t_samples[lo_c] <= max_gap)

    lo, up = lo_c[between], hi_c[between]
    alpha = (t_query[between] - t_samples[lo]) / (t_samples[up] - t_samples[lo])
    q = matrix_to_quat(torch.from_numpy(np.ascontiguousarray(T_samples[:, :3, :3])))
    q_mid = quat_slerp(q[lo], q[up], torch.from_numpy(alpha))
    T[between, :3, :3] = quat_to_matrix(q_mid).numpy()
    T[between, :3, 3] = ((1.0 - alpha)[:, None] * T_samples[lo, :3, 3]
                         + alpha[:, None] * T_samples[up, :3, 3])
    T[exact] = T_samples[hi_c[exact]]
    return T, exact | between
