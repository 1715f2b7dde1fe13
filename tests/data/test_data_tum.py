"""TUM reader: association, ground-truth interpolation and depth units on the real fr1/xyz clip."""

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from d2gslam_warp.data.association import associate_timestamps
from d2gslam_warp.data.tum import TUM_CAMERAS, open_tum_sequence, read_file_list, read_intrinsics_json
from d2gslam_warp.errors import InputError


def brute_force_association(t_a, t_b, max_dt):
    """Reference: all pairs sorted by |dt|, accepted greedily, each index once."""
    pairs = sorted((abs(a - b), i, j) for i, a in enumerate(t_a) for j, b in enumerate(t_b) if abs(a - b) <= max_dt)
    used_a, used_b, out = set(), set(), []
    for _, i, j in pairs:
        if i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
            out.append((i, j))
    return sorted(out)


def test_association_matches_brute_force_on_random_stamps():
    rng = np.random.default_rng(3)
    for _ in range(20):
        t_a = np.sort(rng.uniform(0, 2, 40))
        t_b = np.sort(rng.uniform(0, 2, 35))
        ia, ib = associate_timestamps(t_a, t_b, 0.03)
        assert list(zip(ia.tolist(), ib.tolist())) == brute_force_association(t_a, t_b, 0.03)


def test_real_clip_association(tum_clip):
    seq = open_tum_sequence(tum_clip)
    rgb_t, rgb_files = read_file_list(tum_clip / "rgb.txt")
    depth_t, depth_files = read_file_list(tum_clip / "depth.txt")
    expected = brute_force_association(rgb_t, depth_t, 0.02)
    assert len(seq) == len(expected) > 30
    for rec, (i, j) in zip(seq.records, expected):
        assert rec.timestamp == rgb_t[i]
        assert rec.rgb_path == rgb_files[i]
        assert rec.depth_path == depth_files[j]
    # The first pair of fr1/xyz as listed by the benchmark's associate.py.
    assert seq.records[0].rgb_path.name == "1305031102.175304.png"
    assert seq.records[0].depth_path.name == "1305031102.160407.png"


def test_real_clip_groundtruth_interpolation_matches_scipy(tum_clip):
    seq = open_tum_sequence(tum_clip)
    gt = np.loadtxt(tum_clip / "groundtruth.txt", comments="#")
    slerp = Slerp(gt[:, 0], Rotation.from_quat(gt[:, 4:8]))
    stamps = seq.timestamps
    R_ref = slerp(stamps).as_matrix()
    t_ref = np.stack([np.interp(stamps, gt[:, 0], gt[:, c]) for c in (1, 2, 3)], axis=1)
    poses = seq.gt_poses()
    assert poses is not None
    np.testing.assert_allclose(poses[:, :3, :3], R_ref, atol=1e-9)
    np.testing.assert_allclose(poses[:, :3, 3], t_ref, atol=1e-9)
    np.testing.assert_allclose(poses[:, 3], np.tile([0, 0, 0, 1.0], (len(seq), 1)))


def test_real_clip_frame_content(tum_clip):
    seq = open_tum_sequence(tum_clip)
    assert seq.intrinsics == TUM_CAMERAS["freiburg1"]
    frame = seq[5]
    raw_depth = cv2.imread(str(seq.records[5].depth_path), cv2.IMREAD_UNCHANGED)
    raw_rgb = cv2.imread(str(seq.records[5].rgb_path), cv2.IMREAD_COLOR)
    assert frame.rgb.shape == (480, 640, 3) and frame.rgb.dtype == np.uint8
    assert frame.depth.dtype == np.float32
    np.testing.assert_array_equal(frame.depth, raw_depth.astype(np.float32) / 5000)
    np.testing.assert_array_equal(frame.rgb, raw_rgb[..., ::-1])
    assert 0.3 < np.median(frame.depth[frame.depth > 0]) < 3.0
    assert frame.motion_mask_gt is None


def test_real_clip_stride_max_frames_scale(tum_clip):
    full = open_tum_sequence(tum_clip)
    seq = open_tum_sequence(tum_clip, stride=3, max_frames=5, scale=0.25)
    assert len(seq) == 5
    np.testing.assert_array_equal(seq.timestamps, full.timestamps[::3][:5])
    frame = seq[4]
    assert frame.rgb.shape == (120, 160, 3) and frame.depth.shape == (120, 160)
    k = seq.intrinsics
    assert (k.width, k.height) == (160, 120)
    assert k.fx == pytest.approx(517.3 / 4) and k.cx == pytest.approx((318.6 + 0.5) / 4 - 0.5)
    # Nearest sampling: small pixel i takes the source pixel under its centre, 4 i + 1.5 -> 4 i + 2.
    big = full[12].depth
    np.testing.assert_array_equal(frame.depth, big[2::4, 2::4])


def test_intrinsics_inferred_or_error(make_tum_folder):
    plain = make_tum_folder("plain_sequence", intrinsics=False)
    with pytest.raises(InputError, match="camera.fx"):
        open_tum_sequence(plain)


def test_rgb_depth_tolerance(make_tum_folder):
    folder = make_tum_folder()
    assert len(open_tum_sequence(folder, max_dt=0.01)) == 4
    assert open_tum_sequence(folder, max_dt=0.01).rgb_without_depth == 0
    with pytest.raises(InputError, match="no depth timestamp"):
        open_tum_sequence(folder, max_dt=0.001)


def test_rgb_images_without_depth_are_counted(make_tum_folder):
    folder = make_tum_folder(frames=5)
    lines = (folder / "depth.txt").read_text().splitlines()
    (folder / "depth.txt").write_text("\n".join(lines[:2] + lines[3:]) + "\n")  # frame 1 loses its depth
    seq = open_tum_sequence(folder, max_dt=0.01)
    assert len(seq) == 4 and seq.rgb_without_depth == 1
    assert [round(t, 6) for t in seq.timestamps] == [round(1.0 + k / 30.0, 6) for k in (0, 2, 3, 4)]


def test_hand_made_folder_values(make_tum_folder):
    seq = open_tum_sequence(make_tum_folder(frames=5))
    for k, frame in enumerate(seq):
        assert frame.rgb[0, 0].tolist() == [10 * k, 20, 30]
        np.testing.assert_allclose(frame.depth, 1.0 + 0.1 * k, atol=1e-4)
        # gt: x = 0.0025 * (120 (t - 1)) = 0.01 k at t = 1 + k/30
        np.testing.assert_allclose(frame.T_wc_gt[:3, 3], [0.01 * k, 0, 0], atol=1e-6)


def test_float_depth_is_metres_with_nan_inf_and_negatives_invalid(tmp_path):
    from d2gslam_warp.data.frame import read_depth

    depth = np.full((6, 8), 1.25, np.float32)
    depth[0, 0], depth[1, 1], depth[2, 2], depth[3, 3], depth[4, 4] = np.nan, np.inf, -np.inf, -0.5, 0.0
    path = tmp_path / "d.tiff"
    assert cv2.imwrite(str(path), depth)
    got = read_depth(path, depth_scale=5000.0)
    assert got.dtype == np.float32
    invalid = np.zeros(depth.shape, bool)
    invalid[[0, 1, 2, 3, 4], [0, 1, 2, 3, 4]] = True
    np.testing.assert_array_equal(got[invalid], 0.0)
    np.testing.assert_array_equal(got[~invalid], 1.25)


def test_other_depth_types_are_named(tmp_path):
    from d2gslam_warp.data.frame import read_depth

    path = tmp_path / "d.png"
    cv2.imwrite(str(path), np.zeros((6, 8), np.uint8))
    with pytest.raises(InputError, match="16-bit .*uint8"):
        read_depth(path, 5000.0)


@pytest.mark.parametrize("second", ["1.000000", "1.0000004", "0.99999951"])
def test_two_frames_with_one_timestamp_are_refused_naming_both_lines(tmp_path, second):
    """Timestamps equal to the microsecond name the same per-frame files: refused, both lines named."""
    listing = tmp_path / "rgb.txt"
    listing.write_text(f"# rgb\n1.000000 rgb/a.png\n1.033333 rgb/b.png\n{second} rgb/c.png\n")
    with pytest.raises(InputError, match=r"rgb.txt:2 and line 4: the same timestamp 1.000000"):
        read_file_list(listing)
    listing.write_text("1.000000 rgb/a.png\n1.000001 rgb/b.png\n")
    assert read_file_list(listing)[0].tolist() == [1.0, 1.000001]


def test_a_list_that_is_not_utf8_is_named(tmp_path):
    listing = tmp_path / "depth.txt"
    listing.write_bytes(b"# depth\n1.0 depth/\xff\xfe.png\n")
    with pytest.raises(InputError, match=r"depth.txt: not UTF-8 text \(byte 18\)"):
        read_file_list(listing)


@pytest.mark.parametrize("text, needle", [
    ('{"fx": -5, "fy": 5, "cx": 1, "cy": 1, "width": 4, "height": 4}', "fx and fy must be positive"),
    ('{"fx": Infinity, "fy": 5, "cx": 1, "cy": 1, "width": 4, "height": 4}', "fx must be a finite number"),
    ('{"fx": 5, "fy": 5, "cx": NaN, "cy": 1, "width": 4, "height": 4}', "cx must be a finite number"),
    ('{"fx": 5, "fy": 5, "cx": 1, "cy": 1, "width": Infinity, "height": 4}', "invalid intrinsics file"),
    ('{"fx": 5}', "invalid intrinsics file"),
])
def test_bad_intrinsics_files_are_named(tmp_path, text, needle):
    path = tmp_path / "intrinsics.json"
    path.write_text(text)
    with pytest.raises(InputError) as error:
        read_intrinsics_json(path)
    assert str(error.value).startswith(f"{path}: ") and needle in str(error.value), error.value
