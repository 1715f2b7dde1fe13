"""Mesh metrics against analytic cases, and the ray caster against the synthetic generator's own depth."""

import cv2
import numpy as np
import pytest

from d2gslam_warp.data.synthetic import generate_synthetic
from d2gslam_warp.eval.mesh import depth_l1, raycast_depth, sample_points, surface_metrics
from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.io.trajectory import read_tum_trajectory
from d2gslam_warp.tsdf import read_mesh_arrays

pytestmark = pytest.mark.usefixtures("open3d")

SQUARE = (np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]]),
          np.array([[0, 1, 2], [0, 2, 3]]))


def shifted(mesh, dz):
    return mesh[0] + [0.0, 0.0, dz], mesh[1]


def test_samples_are_uniform_on_the_surface():
    p = sample_points(*SQUARE, 40000)
    assert np.abs(p[:, 2]).max() == 0.0 and p[:, :2].min() >= 0.0 and p[:, :2].max() <= 1.0
    counts = np.histogram2d(p[:, 0], p[:, 1], bins=4, range=[[0, 1], [0, 1]])[0]
    assert counts.min() > 0.9 * 2500 and counts.max() < 1.1 * 2500


@pytest.mark.parametrize("dz", [0.005, 0.02])
def test_a_parallel_offset_surface(dz):
    """200k samples on 1 m^2 (nearest sample about 1 mm away on average): a copy offset by dz is
    about dz away everywhere."""
    m = surface_metrics(sample_points(*shifted(SQUARE, dz), 200000, seed=1), sample_points(*SQUARE, 200000, seed=2))
    assert dz <= m["accuracy_m"] < dz + 0.001 and dz <= m["completion_m"] < dz + 0.001
    assert m["completion_ratio"] == 1.0
    assert m["fscore"] == (1.0 if dz < 0.01 else 0.0)


def test_half_a_surface_halves_completion_ratio_but_not_accuracy():
    half = (np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [0.5, 1.0, 0.0], [0.0, 1.0, 0.0]]), SQUARE[1])
    m = surface_metrics(sample_points(*half, 100000), sample_points(*SQUARE, 200000, seed=3))
    assert m["accuracy_m"] < 0.0015 and m["precision"] == 1.0
    assert m["completion_ratio"] == pytest.approx(0.5 + 0.05, abs=0.02)


def test_depth_l1_of_an_offset_plane_seen_head_on():
    intr = Intrinsics(fx=40.0, fy=40.0, cx=15.5, cy=11.5, width=32, height=24)
    T_wc = np.eye(4)
    T_wc[:3, 3] = [0.5, 0.5, -2.0]
    z = raycast_depth(*SQUARE, T_wc, intr)
    assert np.isfinite(z).mean() > 0.5 and np.allclose(z[np.isfinite(z)], 2.0, atol=1e-5)
    assert depth_l1(shifted(SQUARE, 0.03), SQUARE, T_wc[None], intr) == pytest.approx(0.03, abs=1e-5)


def test_the_generators_room_mesh_reproduces_its_depth(tmp_path):
    """The room mesh ray-cast by Open3D at a frame's ground-truth pose equals the generator's own
    analytic depth on the room's pixels (to the 16-bit depth quantisation)."""
    seq = generate_synthetic(tmp_path / "seq", width=64, height=48, frames=4, seed=1, movers=False, progress=False)
    vertices, triangles = read_mesh_arrays(seq / "mesh.ply")
    assert len(vertices) == 8 and len(triangles) == 12
    stamps, T_wc = read_tum_trajectory(seq / "groundtruth.txt")
    from d2gslam_warp.data.tum import read_intrinsics_json

    intr = read_intrinsics_json(seq / "intrinsics.json")
    for k in (0, 3):
        depth = cv2.imread(str(seq / "depth" / f"{stamps[k]:.6f}.png"), cv2.IMREAD_UNCHANGED) / 5000.0
        z = raycast_depth(vertices, triangles, T_wc[k], intr)
        np.testing.assert_allclose(z, depth, atol=2e-4)
