"""The intrinsics record, pinhole projection against OpenCV, and back-projection round trips."""

import cv2
import numpy as np
import pytest
import torch

from d2gslam_warp.errors import InputError
from d2gslam_warp.geometry.camera import Intrinsics, backproject, pixel_grid, project

K_NP = np.array([[525.0, 0.0, 319.5], [0.0, 521.0, 239.5], [0.0, 0.0, 1.0]])


def test_project_matches_opencv():
    rng = np.random.default_rng(0)
    xy, z = rng.uniform(-2, 2, size=(50, 2)), rng.uniform(0.3, 6, size=(50, 1))
    points = np.concatenate([xy, z], 1)
    uv_cv, _ = cv2.projectPoints(points, np.zeros(3), np.zeros(3), K_NP, None)
    uv, z = project(torch.from_numpy(points), torch.from_numpy(K_NP))
    np.testing.assert_allclose(uv.numpy(), uv_cv[:, 0, :], atol=1e-9)
    np.testing.assert_array_equal(z.numpy(), points[:, 2])


def test_project_batched_float32():
    points = torch.rand(2, 4, 3) + torch.tensor([0.0, 0.0, 1.0])
    uv, z = project(points, torch.from_numpy(K_NP).float())
    assert uv.shape == (2, 4, 2) and z.shape == (2, 4) and uv.dtype == torch.float32


def test_pixel_grid_is_column_row():
    grid = pixel_grid(3, 4, torch.float64, "cpu")
    assert grid.shape == (3, 4, 2)
    assert grid[2, 1].tolist() == [1.0, 2.0]  # row 2, column 1 -> (u, v) = (1, 2)
    assert grid[0, 0].tolist() == [0.0, 0.0]


def test_backproject_inverts_projection():
    rng = np.random.default_rng(1)
    depth = torch.from_numpy(rng.uniform(0.5, 4.0, size=(6, 8)))
    K = torch.tensor([[300.0, 1.5, 4.2], [0.0, 310.0, 2.7], [0.0, 0.0, 1.0]], dtype=torch.float64)
    points = backproject(depth, K)
    assert points.shape == (6, 8, 3)
    assert torch.equal(points[..., 2], depth)
    uv, z = project(points, K)
    assert torch.allclose(uv, pixel_grid(6, 8, torch.float64, "cpu"), atol=1e-10)
    assert torch.allclose(z, depth)


def test_backproject_principal_point_and_zero_depth():
    depth = torch.zeros(3, 3, dtype=torch.float64)
    depth[1, 2] = 2.0
    K = torch.tensor([[100.0, 0, 2.0], [0, 100.0, 1.0], [0, 0, 1.0]], dtype=torch.float64)
    points = backproject(depth, K)
    assert points[1, 2].tolist() == [0.0, 0.0, 2.0]  # the principal point (u, v) = (2, 1)
    assert torch.count_nonzero(points[0]) == 0


def test_intrinsics_name_the_bad_value_in_one_line():
    for kwargs, needle in ((dict(fx=0.0), "fx=0.0"), (dict(height=0), "64x0"), (dict(near=-0.1), "near=-0.1"),
                           (dict(fx=float("inf")), "fx must be a finite number, got inf"),
                           (dict(cy=float("nan")), "cy must be a finite number, got nan"),
                           (dict(distortion=(0.1, float("-inf"))), r"distortion\[1\] must be a finite number")):
        values = dict(fx=50.0, fy=50.0, cx=31.5, cy=23.5, width=64, height=48) | kwargs
        with pytest.raises(InputError, match=needle) as error:
            Intrinsics(**values)
        assert "\n" not in str(error.value)


def test_intrinsics_resize_keeps_pixel_edges_and_the_near_plane():
    k = Intrinsics(50.0, 52.0, 31.5, 23.5, 64, 48, near=0.2).resized(32, 24)
    assert (k.fx, k.fy, k.cx, k.cy, k.width, k.height, k.near) == (25.0, 26.0, 15.5, 11.5, 32, 24, 0.2)
    np.testing.assert_array_equal(k.K, [[25.0, 0.0, 15.5], [0.0, 26.0, 11.5], [0.0, 0.0, 1.0]])
    assert Intrinsics(1.0, 1.0, 0.0, 0.0, 2, 2).near == 0.01
