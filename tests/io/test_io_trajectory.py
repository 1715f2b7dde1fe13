"""TUM trajectory files: values against scipy's quaternion convention, errors name the line."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from d2gslam_warp.errors import InputError
from d2gslam_warp.io.trajectory import read_tum_trajectory, write_tum_trajectory


def test_read_matches_scipy(tmp_path):
    rng = np.random.default_rng(0)
    q = Rotation.random(8, random_state=2).as_quat()  # x y z w
    t = rng.normal(size=(8, 3))
    stamps = 10 + np.arange(8) * 0.033
    path = tmp_path / "traj.txt"
    path.write_text("# a comment\n\n" + "".join(
        f"{s:.6f} {' '.join(map(str, ti))} {' '.join(map(str, qi))}\n" for s, ti, qi in zip(stamps, t, q)))
    read_stamps, T = read_tum_trajectory(path)
    np.testing.assert_allclose(read_stamps, stamps, atol=1e-9)
    np.testing.assert_allclose(T[:, :3, :3], Rotation.from_quat(q).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(T[:, :3, 3], t, atol=1e-12)


def test_write_read_round_trip_and_positive_qw(tmp_path):
    T = np.tile(np.eye(4), (5, 1, 1))
    T[:, :3, :3] = Rotation.random(5, random_state=4).as_matrix()
    T[:, :3, 3] = np.arange(15).reshape(5, 3) * 0.1
    path = tmp_path / "out.txt"
    write_tum_trajectory(path, np.arange(5) * 0.5, T, header="test")
    stamps, back = read_tum_trajectory(path)
    np.testing.assert_allclose(back, T, atol=1e-8)
    rows = np.loadtxt(path)
    assert (rows[:, 7] >= 0).all()
    np.testing.assert_allclose(Rotation.from_quat(rows[:, 4:8]).as_matrix(), T[:, :3, :3], atol=1e-8)


def test_unsorted_input_is_sorted(tmp_path):
    path = tmp_path / "t.txt"
    path.write_text("2.0 1 0 0 0 0 0 1\n1.0 0 0 0 0 0 0 1\n")
    stamps, T = read_tum_trajectory(path)
    assert stamps.tolist() == [1.0, 2.0]
    assert T[1, 0, 3] == 1.0


@pytest.mark.parametrize("text, where", [("1 2 3\n", ":1"), ("1 0 0 0 0 0 0 1\n2 a 0 0 0 0 0 1\n", ":2"),
                                         ("1 0 0 0 0 0 0 0\n", ":1"), ("# only comments\n", "no poses")])
def test_bad_files(tmp_path, text, where):
    path = tmp_path / "bad.txt"
    path.write_text(text)
    with pytest.raises(InputError, match=f"bad.txt{where}" if where.startswith(":") else where):
        read_tum_trajectory(path)


def test_lost_poses_are_left_out_and_counted_never_written_as_nan(tmp_path):
    T = np.tile(np.eye(4), (4, 1, 1))
    T[:, 0, 3] = [0.0, 0.1, 0.2, 0.3]
    T[1, 1, 3] = np.nan
    T[3, :3, :3] = np.inf
    path = tmp_path / "trajectory.txt"
    write_tum_trajectory(path, np.array([1.0, 1.5, 2.0, 2.5]), T, header="T_wc")
    text = path.read_text()
    assert "nan" not in text.lower() and "inf" not in text.lower()
    assert text.splitlines()[:2] == ["# T_wc", "# 2 frames without a finite pose left out, the first at 1.500000"]
    t, back = read_tum_trajectory(path)
    np.testing.assert_array_equal(t, [1.0, 2.0])
    np.testing.assert_allclose(back[:, 0, 3], [0.0, 0.2])
