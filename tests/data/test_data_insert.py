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
from d2gslam_warp.data.synthetic.insert_cases import SLIDE_M, SLOW_MM_PER_FRAME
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


def camera_matrix(out) -> np.ndarray:
    cam = json.loads((out / "intrinsics.json").read_text())
    return np.array([[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1.0]])


def poses_of(out) -> tuple[np.ndarray, np.ndarray]:
    """The written timestamps [N] and camera-to-world poses [N, 4, 4]."""
    gt = np.loadtxt(out / "groundtruth.txt", comments="#", ndmin=2)
    T_wc = np.tile(np.eye(4), (len(gt), 1, 1))
    T_wc[:, :3, :3], T_wc[:, :3, 3] = Rotation.from_quat(gt[:, 4:8]).as_matrix(), gt[:, 1:4]
    return gt[:, 0], T_wc


def assert_mask_on_objects(out, objects: list[dict]) -> None:
    """Every mask pixel's back-projected point lies on an inserted object's surface."""
    K = camera_matrix(out)
    for k, (stamp, T_wc) in enumerate(zip(*poses_of(out))):
        mask = cv2.imread(str(out / "masks" / f"{stamp:.6f}.png"), cv2.IMREAD_UNCHANGED) > 0
        depth = cv2.imread(str(out / "depth" / f"{stamp:.6f}.png"), cv2.IMREAD_UNCHANGED)
        p_w = world_points(depth, K, T_wc)[mask]
        if len(p_w) == 0:
            continue
        distance = np.min(np.abs(np.stack([object_sdf(o, k, p_w) for o in objects])), axis=0)
        assert distance.max() < SURFACE_TOL, f"frame {k}: a mask pixel is {distance.max() * 1e3:.2f} mm off"


def test_mask_pixels_lie_on_the_inserted_objects(inserted):
    _, out = inserted
    cam = json.loads((out / "intrinsics.json").read_text())
    assert (cam["fx"], cam["fy"], cam["cx"], cam["cy"]) == (517.3, 516.5, 318.6, 255.3)
    objects = json.loads((out / "objects.json").read_text())["objects"]
    assert len(objects) == 2 and {o["shape"] for o in objects} == {"sphere", "box"}
    assert all(all(o["moving"]) for o in objects)
    assert len(poses_of(out)[0]) == FRAMES
    assert_mask_on_objects(out, objects)
    # The written poses are the source's ground truth interpolated at the rgb timestamps.
    source = open_tum_sequence(inserted[0], max_frames=FRAMES)
    poses = source.gt_poses()
    written = poses_of(out)[1]
    np.testing.assert_allclose(written[:, :3, 3], poses[:, :3, 3], atol=1e-8)
    np.testing.assert_allclose(written[:, :3, :3], poses[:, :3, :3], atol=1e-8)


CASE_FRAMES = 6


@pytest.fixture(scope="module")
def insert_case(tmp_path_factory):
    def make(case: str):
        if not (TUM_CLIP / "rgb.txt").is_file():
            pytest.skip(f"real TUM clip not found at {TUM_CLIP} (../shared/data is absent)")
        out = tmp_path_factory.mktemp(f"insert_{case}") / "clip"
        generate_insert(TUM_CLIP, out, seed=3, objects=2, max_frames=CASE_FRAMES, progress=False, case=case)
        return out, json.loads((out / "objects.json").read_text())["objects"]
    return make


def bottom_corners(obj: dict, k: int) -> np.ndarray:
    """[4, 3] world corners of a box's bottom face (its +y face: the box's y axis points down
    into its support)."""
    hx, hy, hz = obj["half_extents"]
    local = np.array([[sx * hx, hy, sz * hz, 1.0] for sx in (-1, 1) for sz in (-1, 1)])
    return (local @ np.asarray(obj["T_wo"][k]).T)[:, :3]


def test_contact_boxes_rest_on_the_real_desk_and_slide(insert_case):
    """Each box's bottom face lies, at every frame, in the desk the real middle frame sees: of the
    real points within 0.3 m of it (the source's depth, desk and clutter, not the generator's
    plane), more lie within 1.5 cm of its plane than of any parallel plane 5 or 10 cm above or
    below, by half again (on the clip: 31-77 % against at most 18 %); and the boxes slide SLIDE_M
    over the clip."""
    out, objects = insert_case("contact")
    assert len(objects) == 2 and all(o["shape"] == "box" and all(o["moving"]) for o in objects)
    assert_mask_on_objects(out, objects)
    source = open_tum_sequence(TUM_CLIP, max_frames=CASE_FRAMES)
    reference = CASE_FRAMES // 2
    K = camera_matrix(out)
    T_wc = source.gt_poses()[reference]
    real = world_points(cv2.imread(str(source.records[reference].depth_path), cv2.IMREAD_UNCHANGED), K, T_wc)
    real = real[source[reference].depth > 0]
    for obj in objects:
        for k in range(CASE_FRAMES):
            corners = bottom_corners(obj, k)
            near = real[np.linalg.norm(real - corners.mean(0), axis=1) < 0.3]
            assert len(near) > 1000, "the box stands where the real frame sees nothing"
            normal = np.cross(corners[1] - corners[0], corners[2] - corners[0])
            distance = (near - corners[0]) @ (normal / np.linalg.norm(normal))
            share = [np.mean(np.abs(distance - offset) < 0.015) for offset in (0.0, -0.1, -0.05, 0.05, 0.1)]
            assert share[0] > 0.25 and share[0] > 1.5 * max(share[1:])
        centres = np.asarray(obj["T_wo"])[:, :3, 3]
        step = np.linalg.norm(np.diff(centres, axis=0), axis=1)
        np.testing.assert_allclose(step, SLIDE_M / (CASE_FRAMES - 1), rtol=1e-9)


def test_slow_boxes_move_millimetres_per_frame(insert_case):
    out, objects = insert_case("slow")
    masks = [cv2.imread(str(p), cv2.IMREAD_UNCHANGED) > 0 for p in sorted((out / "masks").iterdir())]
    assert all(m.any() for m in masks)
    for obj in objects:
        centres = np.asarray(obj["T_wo"])[:, :3, 3]
        np.testing.assert_allclose(np.linalg.norm(np.diff(centres, axis=0), axis=1), SLOW_MM_PER_FRAME * 1e-3,
                                   rtol=1e-9)


def test_border_movers_start_outside_the_middle_view_and_come_in(insert_case):
    """Each mover's centre projects beyond the middle frame's left or right border at the first
    frame and inside the image at the last; its mask grows meanwhile."""
    out, objects = insert_case("border")
    assert_mask_on_objects(out, objects)
    K = camera_matrix(out)
    T_cw = np.linalg.inv(poses_of(out)[1][CASE_FRAMES // 2])
    width = json.loads((out / "intrinsics.json").read_text())["width"]

    def column(obj: dict, k: int) -> float:
        p = T_cw[:3, :3] @ np.asarray(obj["T_wo"][k])[:3, 3] + T_cw[:3, 3]
        return K[0, 0] * p[0] / p[2] + K[0, 2]

    for obj in objects:
        assert not 0 <= column(obj, 0) < width
        assert 0 <= column(obj, CASE_FRAMES - 1) < width
    masks = [cv2.imread(str(p), cv2.IMREAD_UNCHANGED) > 0 for p in sorted((out / "masks").iterdir())]
    assert masks[-1].sum() > masks[0].sum()


def test_an_unknown_insert_case_is_refused(tmp_path):
    with pytest.raises(InputError, match="--case"):
        generate_insert(tmp_path / "missing", tmp_path / "out", case="walls", progress=False)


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
