"""Trajectory accuracy: absolute trajectory error (ATE) and relative pose error (RPE).

Poses are camera-to-world ``T_wc`` [N, 4, 4] float64 with timestamps in seconds (TUM files).
Protocol: estimate and ground truth are matched one-to-one by nearest timestamp within
``max_dt`` (the TUM ``associate.py`` rule); the estimate is aligned onto the ground truth by
Umeyama's method over ALL matched camera centres (SE(3), Sim(3) or none); ATE is the statistics
of the camera-centre distances after alignment; RPE compares the relative motions of
consecutive matched frames (delta = 1 frame).
"""

import os

import numpy as np
import torch

from d2gslam_warp.data.association import associate_timestamps
from d2gslam_warp.errors import InputError
from d2gslam_warp.geometry.se3 import so3_log
from d2gslam_warp.io.trajectory import read_tum_trajectory

ALIGNMENTS = ("se3", "sim3", "none")
_ALIGNMENT_WORDS = {
    "se3": "after SE(3) Umeyama alignment of estimate to ground truth (no scale)",
    "sim3": "after Sim(3) Umeyama alignment of estimate to ground truth (with scale)",
    "none": "without alignment of estimate to ground truth",
}


def _check_alignment(alignment: str) -> None:
    """Raise ValueError unless ``alignment`` is one of ``ALIGNMENTS``."""
    if alignment not in ALIGNMENTS:
        raise ValueError(f"alignment must be one of {', '.join(ALIGNMENTS)}, got {alignment!r}")


def umeyama_alignment(src: np.ndarray, dst: np.ndarray,
                      with_scale: bool) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares similarity ``dst ~ s R src + t`` (Umeyama 1991), reflections excluded.

    Args:
        src: [N, 3] float64 points, metres, in the source frame.
        dst: [N, 3] float64 corresponding points, metres, in the destination frame.
        with_scale: estimate the scale ``s``; otherwise ``s = 1``.

    Returns:
        ``(R, t, s)``: [3, 3] rotation (det +1), [3] translation in metres and the scale,
        minimising ``sum ||dst - (s R src + t)||^2``.
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    mu_src, mu_dst = src.mean(axis=0), dst.mean(axis=0)
    src_c, dst_c = src - mu_src, dst - mu_dst
    cov = dst_c.T @ src_c / len(src)
    U, D, Vt = np.linalg.svd(cov)
    signs = np.ones(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        signs[2] = -1.0
    R = U @ np.diag(signs) @ Vt
    s = float((D * signs).sum() / (src_c ** 2).sum(axis=1).mean()) if with_scale else 1.0
    t = mu_dst - s * R @ mu_src
    return R, t, s


def align_trajectory(T_est: np.ndarray, T_gt: np.ndarray,
                     alignment: str = "se3") -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Align matched estimated poses onto ground truth using their camera centres.

    The aligned poses are ``[[R R_i, s R t_i + t], [0, 1]]`` in the ground-truth world frame.

    Args:
        T_est: [N, 4, 4] float64 estimated camera-to-world poses (estimate's world frame).
        T_gt: [N, 4, 4] float64 matched ground-truth camera-to-world poses.
        alignment: "se3" (rotation and translation), "sim3" (also scale) or "none".

    Returns:
        ``(T_aligned, R, t, s)``: [N, 4, 4] float64 aligned poses, and the [3, 3] rotation,
        [3] translation (metres) and scale mapping estimate world to ground-truth world.

    Raises:
        ValueError: unknown ``alignment``.
    """
    _check_alignment(alignment)
    T_est = np.asarray(T_est, dtype=np.float64)
    if alignment == "none":
        R, t, s = np.eye(3), np.zeros(3), 1.0
    else:
        R, t, s = umeyama_alignment(T_est[:, :3, 3], np.asarray(T_gt)[:, :3, 3],
                                    with_scale=alignment == "sim3")
    T_aligned = T_est.copy()
    T_aligned[:, :3, :3] = R @ T_est[:, :3, :3]
    T_aligned[:, :3, 3] = s * T_est[:, :3, 3] @ R.T + t
    return T_aligned, R, t, s


def match_trajectories(t_est: np.ndarray, T_est: np.ndarray, t_gt: np.ndarray, T_gt: np.ndarray,
                       max_dt: float, min_frames: int,
                       names: tuple[str, str]) -> tuple[np.ndarray, np.ndarray]:
    """Estimated and ground-truth poses at one-to-one nearest timestamps within ``max_dt``.

    Args:
        t_est, T_est: [N] float64 seconds and [N, 4, 4] float64 camera-to-world estimate.
        t_gt, T_gt: [M] float64 seconds and [M, 4, 4] float64 camera-to-world ground truth.
        max_dt: largest accepted timestamp difference, seconds.
        min_frames: fewest matched frames the caller can use.
        names: (estimate, ground truth) labels used in error messages, e.g. file paths.

    Returns:
        ``(T_est_m, T_gt_m)``: [K, 4, 4] float64 matched poses in estimate-time order.

    Raises:
        InputError: no timestamps match, or fewer than ``min_frames`` do.
    """
    idx_est, idx_gt = associate_timestamps(t_est, t_gt, max_dt)
    est_name, gt_name = names
    if len(idx_est) == 0:
        raise InputError(f"{est_name}: no timestamps within {max_dt:g} s of {gt_name}")
    if len(idx_est) < min_frames:
        raise InputError(f"{est_name}: only {len(idx_est)} timestamps within {max_dt:g} s of "
                         f"{gt_name}, at least {min_frames} needed")
    return np.asarray(T_est, np.float64)[idx_est], np.asarray(T_gt, np.float64)[idx_gt]


def gt_to_run_frame(t_gt: np.ndarray, T_gt: np.ndarray, t_run: np.ndarray, T_run: np.ndarray,
                    max_dt: float = 0.02) -> np.ndarray:
    """[4, 4] float64 rigid transform from the ground truth's world into a run's world (frame 0's
    camera): the SE(3) alignment of the matched ground-truth camera centres onto the run's.

    Args:
        t_gt, T_gt: [M] seconds and [M, 4, 4] float64 camera-to-world ground truth.
        t_run, T_run: [N] seconds and [N, 4, 4] float64 camera-to-world estimate of the run.

    Raises:
        InputError: fewer than 3 timestamps match within ``max_dt``.
    """
    gt_m, run_m = match_trajectories(t_gt, T_gt, t_run, T_run, max_dt, 3, ("groundtruth.txt", "trajectory.txt"))
    _, R, t, _ = align_trajectory(gt_m, run_m, "se3")
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = R, t
    return out


def _min_frames(alignment: str) -> int:
    """Fewest matched frames for an alignment: 3 points fix a rigid or similarity transform."""
    return 1 if alignment == "none" else 3


def ate(t_est: np.ndarray, T_est: np.ndarray, t_gt: np.ndarray, T_gt: np.ndarray,
        max_dt: float = 0.02, alignment: str = "se3",
        names: tuple[str, str] = ("estimate", "ground truth")) -> dict:
    """Absolute trajectory error of camera centres over all matched frames.

    Args:
        t_est, T_est: [N] float64 seconds and [N, 4, 4] float64 camera-to-world estimate.
        t_gt, T_gt: [M] float64 seconds and [M, 4, 4] float64 camera-to-world ground truth.
        max_dt: largest accepted timestamp difference, seconds.
        alignment: "se3", "sim3" or "none" (see ``align_trajectory``).
        names: (estimate, ground truth) labels used in error messages.

    Returns:
        Python floats ``ate_rmse_m``, ``ate_mean_m``, ``ate_median_m``, ``ate_max_m``,
        ``ate_std_m`` (metres), ``scale`` (1 unless sim3), int ``frames_matched`` and
        ``alignment``.

    Raises:
        InputError: too few matched timestamps. ValueError: unknown ``alignment``.
    """
    _check_alignment(alignment)
    T_est_m, T_gt_m = match_trajectories(t_est, T_est, t_gt, T_gt, max_dt,
                                         _min_frames(alignment), names)
    T_aligned, _, _, s = align_trajectory(T_est_m, T_gt_m, alignment)
    err = np.linalg.norm(T_aligned[:, :3, 3] - T_gt_m[:, :3, 3], axis=1)
    return {
        "ate_rmse_m": float(np.sqrt(np.mean(err ** 2))),
        "ate_mean_m": float(err.mean()),
        "ate_median_m": float(np.median(err)),
        "ate_max_m": float(err.max()),
        "ate_std_m": float(err.std()),
        "scale": float(s),
        "frames_matched": int(len(err)),
        "alignment": alignment,
    }


def rpe(t_est: np.ndarray, T_est: np.ndarray, t_gt: np.ndarray, T_gt: np.ndarray,
        max_dt: float = 0.02, delta: int = 1, alignment: str = "none",
        names: tuple[str, str] = ("estimate", "ground truth")) -> dict:
    """Relative pose error between matched frames ``delta`` apart in the matched sequence.

    For matched pairs (i, i + delta) the error is ``E = inv(inv(Q_i) Q_j) inv(P_i) P_j`` with
    ground truth Q and estimate P (TUM RGB-D benchmark definition). Rigid alignment does not
    change it; "sim3" alignment rescales the estimate's translations first.

    Args:
        t_est, T_est: [N] float64 seconds and [N, 4, 4] float64 camera-to-world estimate.
        t_gt, T_gt: [M] float64 seconds and [M, 4, 4] float64 camera-to-world ground truth.
        max_dt: largest accepted timestamp difference, seconds.
        delta: step in matched frames (>= 1).
        alignment: "se3", "sim3" or "none" applied before the comparison.
        names: (estimate, ground truth) labels used in error messages.

    Returns:
        Python floats ``rpe_trans_m`` (RMSE of ``|t(E)|``, metres), ``rpe_rot_deg`` (RMSE of the
        rotation angle of E, degrees) and int ``rpe_pairs``.

    Raises:
        InputError: fewer than ``delta + 1`` (or 3 for an alignment) matched timestamps.
        ValueError: unknown ``alignment`` or ``delta < 1``.
    """
    if delta < 1:
        raise ValueError(f"delta must be at least 1, got {delta}")
    _check_alignment(alignment)
    T_est_m, T_gt_m = match_trajectories(t_est, T_est, t_gt, T_gt, max_dt,
                                         max(delta + 1, _min_frames(alignment)), names)
    P = align_trajectory(T_est_m, T_gt_m, alignment)[0]
    rel_est = np.linalg.inv(P[:-delta]) @ P[delta:]
    rel_gt = np.linalg.inv(T_gt_m[:-delta]) @ T_gt_m[delta:]
    E = np.linalg.inv(rel_gt) @ rel_est
    trans = np.linalg.norm(E[:, :3, 3], axis=1)
    angle = torch.linalg.norm(so3_log(torch.from_numpy(np.ascontiguousarray(E[:, :3, :3]))),
                              dim=-1).numpy()
    return {
        "rpe_trans_m": float(np.sqrt(np.mean(trans ** 2))),
        "rpe_rot_deg": float(np.degrees(np.sqrt(np.mean(angle ** 2)))),
        "rpe_pairs": int(len(trans)),
    }


def protocol_sentence(alignment: str, max_dt: float) -> str:
    """The ATE protocol in one sentence, for reports next to the numbers."""
    return (f"ATE = RMSE of translation error over all matched frames {_ALIGNMENT_WORDS[alignment]}"
            f"; association by nearest timestamp within {max_dt:g} s")


def evaluate_files(est_path: str | os.PathLike, gt_path: str | os.PathLike, max_dt: float = 0.02,
                   alignment: str = "se3") -> dict:
    """ATE and RPE of a TUM trajectory file against a ground-truth TUM file.

    Args:
        est_path: estimated trajectory, TUM format, camera-to-world poses.
        gt_path: ground-truth trajectory, TUM format, camera-to-world poses.
        max_dt: largest accepted timestamp difference, seconds.
        alignment: "se3", "sim3" or "none".

    Returns:
        JSON-ready dict: the keys of ``ate`` and ``rpe`` (RPE after the same alignment) plus int
        ``frames_estimated``, ``frames_gt`` and str ``protocol``.

    Raises:
        InputError: a file cannot be read, or too few timestamps match (message names the files).
        ValueError: unknown ``alignment``.
    """
    t_est, T_est = read_tum_trajectory(est_path)
    t_gt, T_gt = read_tum_trajectory(gt_path)
    names = (str(est_path), str(gt_path))
    result = ate(t_est, T_est, t_gt, T_gt, max_dt=max_dt, alignment=alignment, names=names)
    result.update(rpe(t_est, T_est, t_gt, T_gt, max_dt=max_dt, alignment=alignment, names=names))
    result.update({
        "frames_estimated": int(len(t_est)),
        "frames_gt": int(len(t_gt)),
        "protocol": protocol_sentence(alignment, max_dt),
    })
    return result
