"""Insert mode: ray-cast movers composited into the real static TUM fr1/xyz clip.

Checked against the source images and with the signed-distance functions of the synthetic tests: outside the
mask every pixel is the source's, inside it the depth is nearer than the source's (or the source
had none) and lies on an inserted object's surface.
"""

import json

import cv2
import numpy as np
import pytest
from conftest import TUM_CLIP
from scipy.spatial.transform import Rotation
from test_data_synthetic import SURFACE_TOL, object_sdf, world_points

from d2gslam_warp.data.synthetic import generate_insert
from d2gslam_warp.data.tum import open_tum_sequence
from d2gslam_warp.errors import InputError

FRAMES = 4


@pytest.fixture(scope="module")
def inserted(tmp_path_factory):
    if not (TUM_CLIP / "rgb.txt").is_file():
        pytest.skip(f"real TUM clip not found at {TUM_CLIP} (../shared/data is absent)")
    out = tmp_path_factory.mktemp("insert") / "fr1_xyz_dynamic"
    generate_insert(TUM_CLIP, out, seed=5, objects=2, max_frames=FRAMES, progress=False)
    return TUM_CLIP, out


def test_outside_the_mask_the_source_is_unchanged_and_inside_it_is_nearer(inserted):
    src, out = inserted
    source = open_tum_sequence(src, max_frames=FRAMES)
    lines = [ln.split() for ln in (out / "rgb.txt").read_text().splitlines() if not ln.startswith("#")]
    assert [float(ln[0]) for ln in lines] == source.timestamps.tolist()
    shares = []
    for rec, (stamp, _) in zip(source.records, lines):
        rgb_src = cv2.imread(str(rec.rgb_path), cv2.IMREAD_UNCHANGED)
        depth_src = cv2.imread(str(rec.depth_path), cv2.IMREAD_UNCHANGED)
        rgb = cv2.imread(str(out / "rgb" / f"{stamp}.png"), cv2.IMREAD_UNCHANGED)
        depth = cv2.imread(str(out / "depth" / f"{stamp}.png"), cv2.IMREAD_UNCHANGED)
        mask = cv2.imread(str(out / "masks" / f"{stamp}.png"), cv2.IMREAD_UNCHANGED) > 0
        assert rgb.dtype == np.uint8 and depth.dtype == np.uint16 and rgb.shape == rgb_src.shape
        np.testing.assert_array_equal(rgb[~mask], rgb_src[~mask])
        np.testing.assert_array_equal(depth[~mask], depth_src[~mask])
        assert np.all((depth[mask] < depth_src[mask]) | (depth_src[mask] == 0))
        assert np.all(depth[mask] > 0)
        shares.append(mask.mean())
    assert min(shares) > 0.01


def test_mask_pixels_lie_on_the_inserted_objects(inserted):
    _, out = inserted
    cam = json.loads((out / "intrinsics.json").read_text())
    assert (cam["fx"], cam["fy"], cam["cx"], cam["cy"]) == (517.3, 516.5, 318.6, 255.3)
    objects = json.loads((out / "objects.json").read_text())["objects"]
    assert len(objects) == 2 and {o["shape"] for o in objects} == {"sphere", "box"}
    assert all(all(o["moving"]) for o in objects)
    gt = np.loadtxt(out / "groundtruth.txt", comments="#", ndmin=2)
    assert len(gt) == FRAMES
    K = np.array([[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1.0]])
    for k, row in enumerate(gt):
        mask = cv2.imread(str(out / "masks" / f"{row[0]:.6f}.png"), cv2.IMREAD_UNCHANGED) > 0
        depth = cv2.imread(str(out / "depth" / f"{row[0]:.6f}.png"), cv2.IMREAD_UNCHANGED)
        T_wc = np.eye(4)
        T_wc[:3, :3], T_wc[:3, 3] = Rotation.from_quat(row[4:8]).as_matrix(), row[1:4]
        p_w = world_points(depth, K, T_wc)[mask]
        distance = np.min(np.abs(np.stack([object_sdf(o, k, p_w) for o in objects])), axis=0)
        assert distance.max() < SURFACE_TOL, f"frame {k}: a mask pixel is {distance.max() * 1e3:.2f} mm off"
    # The written poses are the source's ground truth interpolated at the rgb timestamps.
    source = open_tum_sequence(inserted[0], max_frames=FRAMES)
    poses = source.gt_poses()
    np.testing.assert_allclose(gt[:, 1:4], poses[:, :3, 3], atol=1e-8)
    np.testing.assert_allclose(Rotation.from_quat(gt[:, 4:8]).as_matrix(), poses[:, :3, :3], atol=1e-8)


def test_frames_without_ground_truth_are_refused(make_tum_folder, tmp_path):
    src = make_tum_folder("no_gt", groundtruth=False)
    with pytest.raises(InputError, match="no_gt"):
        generate_insert(src, tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists()


def test_small_folder_and_bad_object_count(make_tum_folder, tmp_path):
    src = make_tum_folder("small", frames=3)
    out = generate_insert(src, tmp_path / "out", objects=1, progress=False)
    masks = [cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in sorted((out / "masks").iterdir())]
    assert len(masks) == 3 and all(m.shape == (48, 64) for m in masks)
    assert all((m > 0).any() for m in masks)
    with pytest.raises(InputError, match="--objects"):
        generate_insert(src, tmp_path / "out2", objects=0, progress=False)
