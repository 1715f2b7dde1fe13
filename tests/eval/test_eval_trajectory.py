"""ATE / RPE against known transforms, known perturbations and the evo package."""

import json
import re

import numpy as np
import pytest
from evo.core import metrics, sync
from evo.core.metrics import PoseRelation, StatisticsType, Unit
from evo.tools import file_interface
from scipy.spatial.transform import Rotation

from d2gslam_warp.errors import InputError
from d2gslam_warp.eval.trajectory import ate, evaluate_files, rpe, umeyama_alignment
from d2gslam_warp.io.trajectory import write_tum_trajectory


def random_trajectory(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """30 Hz timestamps and a smooth random camera-to-world trajectory."""
    rng = np.random.default_rng(seed)
    t = 100.0 + np.arange(n) / 30.0
    T = np.tile(np.eye(4), (n, 1, 1))
    rotvecs = np.cumsum(rng.normal(scale=0.05, size=(n, 3)), 0)
    T[:, :3, :3] = Rotation.from_rotvec(rotvecs).as_matrix()
    T[:, :3, 3] = np.cumsum(rng.normal(scale=0.03, size=(n, 3)), 0)
    return t, T


def known_similarity(seed: int, scale: float) -> tuple[np.ndarray, np.ndarray, float]:
    """A fixed rotation, translation (metres) and scale."""
    R = Rotation.random(random_state=seed).as_matrix()
    return R, np.array([1.5, -0.7, 2.2]), scale


def apply_similarity(T: np.ndarray, R: np.ndarray, t: np.ndarray, s: float) -> np.ndarray:
    """Poses moved into another world frame: [[R R_i, s R t_i + t], [0, 1]]."""
    out = T.copy()
    out[:, :3, :3] = R @ T[:, :3, :3]
    out[:, :3, 3] = s * T[:, :3, 3] @ R.T + t
    return out


@pytest.mark.parametrize("with_scale", [False, True])
def test_umeyama_recovers_known_transform(with_scale):
    src = np.random.default_rng(0).normal(size=(40, 3))
    R, t, s = known_similarity(1, 2.5 if with_scale else 1.0)
    dst = s * src @ R.T + t
    R_est, t_est, s_est = umeyama_alignment(src, dst, with_scale)
    np.testing.assert_allclose(R_est, R, atol=1e-12)
    np.testing.assert_allclose(t_est, t, atol=1e-12)
    assert s_est == pytest.approx(s, abs=1e-12)


def test_umeyama_never_returns_a_reflection():
    src = np.random.default_rng(2).normal(size=(30, 3))
    dst = src * np.array([-1.0, 1.0, 1.0])  # a mirror image: best orthogonal fit is a reflection
    R, _, _ = umeyama_alignment(src, dst, with_scale=False)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)


def test_ate_zero_after_known_rigid_and_similarity_transforms():
    t, T = random_trajectory(60, seed=3)
    R, tr, _ = known_similarity(4, 1.0)
    res = ate(t, apply_similarity(T, R, tr, 1.0), t, T)
    assert res["ate_rmse_m"] < 1e-12 and res["frames_matched"] == 60
    assert rpe(t, apply_similarity(T, R, tr, 1.0), t, T)["rpe_trans_m"] < 1e-12
    scaled = apply_similarity(T, R, tr, 0.4)
    res_sim = ate(t, scaled, t, T, alignment="sim3")
    assert res_sim["ate_rmse_m"] < 1e-12
    assert res_sim["scale"] == pytest.approx(1 / 0.4, rel=1e-12)
    assert ate(t, scaled, t, T, alignment="se3")["ate_rmse_m"] > 1e-3


def test_ate_of_known_translation_noise_without_alignment():
    t, T = random_trajectory(50, seed=5)
    rng = np.random.default_rng(6)
    directions = rng.normal(size=(50, 3))
    radii = rng.uniform(0.01, 0.05, size=50)
    noisy = T.copy()
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    noisy[:, :3, 3] += directions * radii[:, None]
    res = ate(t, noisy, t, T, alignment="none")
    assert res["ate_rmse_m"] == pytest.approx(np.sqrt(np.mean(radii ** 2)), abs=1e-15)
    assert res["ate_mean_m"] == pytest.approx(radii.mean(), abs=1e-15)
    assert res["ate_median_m"] == pytest.approx(np.median(radii), abs=1e-15)
    assert res["ate_max_m"] == pytest.approx(radii.max(), abs=1e-15)


def write_pair(tmp_path, seed: int):
    """Ground truth at 30 Hz and a noisy, time-jittered estimate of a subset, as TUM files."""
    t_gt, T_gt = random_trajectory(120, seed)
    rng = np.random.default_rng(seed + 1)
    keep = np.sort(rng.choice(120, size=90, replace=False))
    R, tr, _ = known_similarity(seed + 2, 1.0)
    T_est = apply_similarity(T_gt[keep], R, tr, 1.0)
    T_est[:, :3, 3] += rng.normal(scale=0.02, size=(90, 3))
    R_noise = Rotation.from_rotvec(rng.normal(scale=0.01, size=(90, 3))).as_matrix()
    T_est[:, :3, :3] = R_noise @ T_est[:, :3, :3]
    t_est = t_gt[keep] + rng.uniform(-0.005, 0.005, size=90)
    gt_path, est_path = tmp_path / "gt.txt", tmp_path / "est.txt"
    write_tum_trajectory(gt_path, t_gt, T_gt)
    write_tum_trajectory(est_path, t_est, T_est)
    return est_path, gt_path


@pytest.mark.parametrize("alignment", ["se3", "sim3"])
def test_agrees_with_evo(tmp_path, alignment):
    est_path, gt_path = write_pair(tmp_path, seed=7)
    res = evaluate_files(est_path, gt_path, max_dt=0.02, alignment=alignment)

    traj_ref = file_interface.read_tum_trajectory_file(str(gt_path))
    traj_est = file_interface.read_tum_trajectory_file(str(est_path))
    traj_ref, traj_est = sync.associate_trajectories(traj_ref, traj_est, max_diff=0.02)
    traj_est.align(traj_ref, correct_scale=alignment == "sim3")
    ape = metrics.APE(PoseRelation.translation_part)
    ape.process_data((traj_ref, traj_est))
    assert res["frames_matched"] == traj_est.num_poses == 90
    assert res["ate_rmse_m"] == pytest.approx(ape.get_statistic(StatisticsType.rmse), abs=1e-6)
    assert res["ate_mean_m"] == pytest.approx(ape.get_statistic(StatisticsType.mean), abs=1e-6)
    assert res["ate_median_m"] == pytest.approx(ape.get_statistic(StatisticsType.median), abs=1e-6)
    assert res["ate_max_m"] == pytest.approx(ape.get_statistic(StatisticsType.max), abs=1e-6)
    for relation, key, tol in [(PoseRelation.translation_part, "rpe_trans_m", 1e-6),
                               (PoseRelation.rotation_angle_deg, "rpe_rot_deg", 1e-5)]:
        evo_rpe = metrics.RPE(relation, delta=1, delta_unit=Unit.frames, all_pairs=False)
        evo_rpe.process_data((traj_ref, traj_est))
        assert res[key] == pytest.approx(evo_rpe.get_statistic(StatisticsType.rmse), abs=tol)


def test_evaluate_files_report(tmp_path):
    est_path, gt_path = write_pair(tmp_path, seed=8)
    res = evaluate_files(est_path, gt_path)
    json.dumps(res)
    required = {"ate_rmse_m", "ate_mean_m", "ate_median_m", "ate_max_m", "rpe_trans_m",
                "rpe_rot_deg", "frames_matched", "frames_estimated", "frames_gt", "alignment",
                "protocol"}
    assert required <= res.keys()
    assert (res["frames_estimated"], res["frames_gt"], res["alignment"]) == (90, 120, "se3")
    assert res["protocol"] == ("ATE = RMSE of translation error over all matched frames after "
                               "SE(3) Umeyama alignment of estimate to ground truth (no scale); "
                               "association by nearest timestamp within 0.02 s")


def test_unmatched_timestamps_raise_input_error_naming_files(tmp_path):
    t, T = random_trajectory(10, seed=9)
    gt_path, est_path = tmp_path / "gt.txt", tmp_path / "est.txt"
    write_tum_trajectory(gt_path, t, T)
    write_tum_trajectory(est_path, t + 5.0, T)
    with pytest.raises(InputError) as err:
        evaluate_files(est_path, gt_path)
    assert str(err.value) == f"{est_path}: no timestamps within 0.02 s of {gt_path}"
    write_tum_trajectory(est_path, t[:2], T[:2])
    with pytest.raises(InputError, match=re.escape(str(est_path))):
        evaluate_files(est_path, gt_path)
    with pytest.raises(ValueError):
        ate(t, T, t, T, alignment="affine")
