"""d2gslam mesh: TSDF fusion of a static map that is a plane recovers the plane, scored against a
ground-truth mesh given in another world frame."""

import json

import numpy as np
import pytest
from test_cli import assert_one_line_error, d2gslam

from d2gslam_warp.data.tum import intrinsics_json
from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.io.ply import write_gaussians_ply
from d2gslam_warp.io.trajectory import write_tum_trajectory

pytestmark = pytest.mark.usefixtures("open3d")

INTR = Intrinsics(fx=40.0, fy=40.0, cx=31.5, cy=23.5, width=64, height=48)
PLANE_Z = 2.0
STAMPS = 1000.0 + 0.1 * np.arange(3)


def run_poses() -> np.ndarray:
    T = np.repeat(np.eye(4)[None], len(STAMPS), axis=0)
    T[:, 0, 3] = [0.0, 0.05, 0.1]
    return T


@pytest.fixture(scope="module")
def plane_run(tmp_path_factory):
    """A run whose static map is a 4 x 3 m plane at z = 2 m of flat, opaque, 2 cm Gaussians."""
    root = tmp_path_factory.mktemp("plane") / "run"
    (root / "map").mkdir(parents=True)
    x, y = np.meshgrid(np.arange(-2.0, 2.0, 0.02), np.arange(-1.5, 1.5, 0.02))
    n = x.size
    means = np.stack([x.ravel(), y.ravel(), np.full(n, PLANE_Z)], axis=1)
    log_scales = np.log(np.tile([0.015, 0.015, 0.001], (n, 1)))
    write_gaussians_ply(root / "map" / "static.ply", means, log_scales, np.tile([1.0, 0, 0, 0], (n, 1)),
                        np.full(n, 6.0), np.full((n, 3), 0.5))
    write_tum_trajectory(root / "trajectory.txt", STAMPS, run_poses())
    (root / "intrinsics.json").write_text(intrinsics_json(INTR))
    return root


def ground_truth_folder(root, T_gt_run: np.ndarray):
    """mesh.ply of the plane (2 triangles) and groundtruth.txt, both in a world frame that
    ``T_gt_run`` [4, 4] maps the run's world into."""
    root.mkdir()
    corners = np.array([[-3.0, -2.0, PLANE_Z], [3.0, -2.0, PLANE_Z], [3.0, 2.0, PLANE_Z], [-3.0, 2.0, PLANE_Z]])
    corners = corners @ T_gt_run[:3, :3].T + T_gt_run[:3, 3]
    lines = ["ply", "format ascii 1.0", "element vertex 4", "property float x", "property float y",
             "property float z", "element face 2", "property list uchar int vertex_indices", "end_header"]
    lines += [" ".join(f"{c:.6f}" for c in v) for v in corners] + ["3 0 1 2", "3 0 2 3"]
    (root / "mesh.ply").write_text("\n".join(lines) + "\n")
    write_tum_trajectory(root / "groundtruth.txt", STAMPS, T_gt_run[None] @ run_poses())
    return root


def test_the_fused_plane_lies_on_the_plane_and_scores_well(plane_run, tmp_path, open3d):
    T = np.eye(4)
    c, s = np.cos(0.4), np.sin(0.4)
    T[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    T[:3, 3] = [0.3, -1.0, 2.0]
    result = d2gslam("mesh", "--run", plane_run, "--data", ground_truth_folder(tmp_path / "gt", T), "--voxel", "0.02",
                     "--samples", "50000", "--quiet")
    assert result.returncode == 0, result.stderr
    mesh = open3d.io.read_triangle_mesh(str(plane_run / "mesh.ply"))
    z = np.asarray(mesh.vertices)[:, 2]
    assert len(z) > 1000 and np.median(np.abs(z - PLANE_Z)) < 0.5 * 0.02
    scores = json.loads((plane_run / "mesh_metrics.json").read_text())
    assert scores["accuracy_m"] < 0.02 and scores["depth_l1_m"] < 0.02
    assert 0.2 < scores["completion_ratio"] < 1.0


@pytest.mark.parametrize("extra, needle", [(["--voxel", "0"], "--voxel"), (["--samples", "0"], "--samples"),
                                           (["--data", "/nonexistent-data"], "mesh.ply")])
def test_bad_mesh_arguments_are_named(plane_run, extra, needle):
    assert_one_line_error(d2gslam("mesh", "--run", plane_run, "--quiet", *extra), needle)


def test_a_missing_run_is_named(tmp_path):
    assert_one_line_error(d2gslam("mesh", "--run", tmp_path / "nope", "--quiet"), "run directory not found")
