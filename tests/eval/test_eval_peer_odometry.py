"""The Open3D RGB-D odometry peer: pose convention on a rendered second view, accuracy on real TUM frames."""

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from d2gslam_warp.data.frame import Frame
from d2gslam_warp.data.tum import open_tum_sequence
from d2gslam_warp.eval.peer_odometry import open3d_rgbd_odometry, pyramid_iterations
from d2gslam_warp.eval.trajectory import ate
from d2gslam_warp.geometry.camera import Intrinsics

REPO = Path(__file__).resolve().parents[2]
APP = REPO / "apps" / "peer_open3d_odometry.py"


class FrameList(list):
    """A list of frames with the ``.intrinsics`` that ``open3d_rgbd_odometry`` reads."""

    def __init__(self, frames: list[Frame], intrinsics: Intrinsics):
        super().__init__(frames)
        self.intrinsics = intrinsics


def rigid(rotvec_deg: list[float], t_m: list[float]) -> np.ndarray:
    """[4, 4] float64 transform from a rotation vector in degrees and a translation in metres."""
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.radians(np.asarray(rotvec_deg, np.float64)))[0]
    T[:3, 3] = t_m
    return T


def render_moved_view(frame: Frame, K: Intrinsics, T_c0c1: np.ndarray) -> Frame:
    """The view of ``frame``'s surface points from a camera at ``T_c0c1`` (pose of camera 1 in camera 0).

    Every pixel with valid depth is back-projected, moved into camera 1, and splatted to its nearest
    pixel there, the nearest point winning. Pixels nothing lands on get depth 0 (invalid) and a
    colour inpainted from their neighbours, so image gradients stay those of the scene.
    """
    h, w = frame.depth.shape
    v, u = np.nonzero(frame.depth > 0)
    z = frame.depth[v, u].astype(np.float64)
    points_c0 = np.stack([(u - K.cx) / K.fx * z, (v - K.cy) / K.fy * z, z], axis=1)
    T_c1c0 = np.linalg.inv(T_c0c1)
    points_c1 = points_c0 @ T_c1c0[:3, :3].T + T_c1c0[:3, 3]
    z1 = points_c1[:, 2]
    u1 = np.rint(K.fx * points_c1[:, 0] / z1 + K.cx).astype(np.int64)
    v1 = np.rint(K.fy * points_c1[:, 1] / z1 + K.cy).astype(np.int64)
    inside = np.nonzero((z1 > 0) & (u1 >= 0) & (u1 < w) & (v1 >= 0) & (v1 < h))[0]
    far_to_near = inside[np.argsort(-z1[inside])]
    depth = np.zeros((h, w), np.float32)
    rgb = np.zeros((h, w, 3), np.uint8)
    depth[v1[far_to_near], u1[far_to_near]] = z1[far_to_near]
    rgb[v1[far_to_near], u1[far_to_near]] = frame.rgb[v[far_to_near], u[far_to_near]]
    rgb = cv2.inpaint(rgb, (depth == 0).astype(np.uint8), 2, cv2.INPAINT_TELEA)
    return Frame(index=1, timestamp=frame.timestamp + 1.0 / 30.0, rgb=rgb, depth=depth)


def rotation_angle_deg(R: np.ndarray) -> float:
    """Rotation angle of a [3, 3] rotation matrix, degrees."""
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))))


def test_pyramid_keeps_the_coarsest_level_near_120_rows():
    assert pyramid_iterations(480) == [20, 10, 5]
    assert pyramid_iterations(240) == [20, 10]
    assert pyramid_iterations(120) == [20]
    assert pyramid_iterations(30) == [20]
    assert pyramid_iterations(960) == [20, 10, 5, 5]


def test_module_imports_without_loading_open3d():
    code = "import sys, d2gslam_warp.eval.peer_odometry; sys.exit('open3d' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


# Motions like fr1/xyz's between frames (about 1-2 cm, under 1 degree). Reversing the convention
# would give an error of twice the translation (about 35 mm), far beyond the 2 mm tolerance.
@pytest.mark.parametrize("rotvec_deg, t_m", [([0.2, 0.5, -0.1], [0.012, -0.008, 0.010]),
                                              ([-0.4, 0.1, 0.3], [-0.010, 0.006, -0.012])])
def test_recovers_known_motion_of_a_rendered_view(open3d, tum_clip, rotvec_deg, t_m):
    # Scale 0.5: at 160x120 the nearest-pixel splatting alone shifts the answer by up to ~2.5 mm.
    seq = open_tum_sequence(tum_clip, scale=0.5, max_frames=1)
    T_c0c1 = rigid(rotvec_deg, t_m)
    view0 = seq[0]
    view1 = render_moved_view(view0, seq.intrinsics, T_c0c1)
    result = open3d_rgbd_odometry(FrameList([view0, view1], seq.intrinsics))
    assert result.failures == 0
    np.testing.assert_allclose(result.T_wc[0], np.eye(4), atol=0)
    error = np.linalg.inv(T_c0c1) @ result.T_wc[1]
    assert np.linalg.norm(error[:3, 3]) < 0.002
    assert rotation_angle_deg(error[:3, :3]) < 0.2


def test_a_frame_without_depth_fails_and_repeats_the_previous_motion(open3d, tum_clip):
    # Open3D itself reports success (with identity) for a pair without correspondences.
    seq = open_tum_sequence(tum_clip, scale=0.25, max_frames=3)
    blank = Frame(index=2, timestamp=seq[2].timestamp, rgb=seq[2].rgb, depth=np.zeros_like(seq[2].depth))
    result = open3d_rgbd_odometry(FrameList([seq[0], seq[1], blank, seq[2]], seq.intrinsics))
    assert result.failures == 2
    step = result.T_wc[1]
    assert np.linalg.norm(step[:3, 3]) > 0.005
    np.testing.assert_allclose(result.T_wc[2], step @ step, atol=1e-12)
    np.testing.assert_allclose(result.T_wc[3], step @ step @ step, atol=1e-12)


def test_chained_odometry_on_real_frames(open3d, tum_clip):
    seq = open_tum_sequence(tum_clip, scale=0.25, max_frames=10)
    result = open3d_rgbd_odometry(seq)
    T = result.T_wc
    assert T.shape == (10, 4, 4) and T.dtype == np.float64
    assert result.failures == 0
    np.testing.assert_allclose(T[0], np.eye(4), atol=0)
    R = T[:, :3, :3]
    np.testing.assert_allclose(np.swapaxes(R, 1, 2) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-9)
    np.testing.assert_allclose(T[:, 3], np.broadcast_to([0, 0, 0, 1], (10, 4)), atol=0)
    # fr1/xyz moves the camera by hand at about 0.24 m/s: 1.1-2.3 cm between these frames in the
    # ground truth. A step outside 2 mm .. 5 cm means a lost or frozen track.
    steps = np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1)
    assert np.all((steps > 0.002) & (steps < 0.05)), steps
    # Measured 0.74 cm here (0.84 cm over the whole clip); 2 cm leaves room for Open3D versions
    # and thread-order noise while a wrong scale, intrinsics or convention lands well above it.
    gt = seq.gt_poses()
    assert ate(seq.timestamps, T, seq.timestamps, gt)["ate_rmse_m"] < 0.02


def test_app_writes_json_and_trajectory(open3d, tum_clip, tmp_path):
    out = tmp_path / "peer.json"
    cmd = [sys.executable, str(APP), "--data", str(tum_clip), "--scale", "0.25", "--max-frames", "5",
           "--out", str(out), "--traj-dir", str(tmp_path / "traj")]
    result = subprocess.run(cmd, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    rows = json.loads(out.read_text())["rows"]
    assert [(r["scale"], r["width"], r["height"], r["frames"]) for r in rows] == [(0.25, 160, 120, 5)]
    assert rows[0]["ate"]["frames_matched"] == 5
    assert len((tmp_path / "traj" / "open3d_odometry_scale0.25.txt").read_text().splitlines()) == 6


def test_app_missing_folder_is_one_line_exit_2(tmp_path):
    result = subprocess.run([sys.executable, str(APP), "--data", str(tmp_path / "absent"),
                             "--out", str(tmp_path / "x.json")], capture_output=True, text=True)
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [f"peer_open3d_odometry: error: {tmp_path / 'absent'}: "
                                                  "data folder not found"]
    assert not (tmp_path / "x.json").exists()
