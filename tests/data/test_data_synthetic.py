"""Synthetic dynamic generator: file layout, determinism, options, and geometric invariants.

The invariants are checked from the written files only (depth, intrinsics.json, groundtruth.txt,
objects.json), with signed-distance functions and projections written here, never with the
generator's ray caster.
"""

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from d2gslam_warp.data.synthetic import generate_synthetic
from d2gslam_warp.data.synthetic import writer as writer_module
from d2gslam_warp.data.tum import open_tum_sequence
from d2gslam_warp.errors import InputError

SURFACE_TOL = 5e-4
"""A back-projected point is on a surface when |sdf| < 0.5 mm. The 16-bit depth has 0.2 mm steps,
so a point is off by at most 0.1 mm * |ray| < 0.15 mm along its ray, and an sdf changes no faster
than the distance; every other surface is at least 5 cm away (the generator's clearance)."""
W, H, FRAMES, SEED = 80, 60, 16, 3


def load(folder: Path) -> dict:
    """Everything written, decoded independently of the package's readers."""
    def stamps(name):
        rows = [line.split() for line in (folder / name).read_text().splitlines() if not line.startswith("#")]
        return [float(r[0]) for r in rows], [r[1] for r in rows]

    rgb_t, rgb_f = stamps("rgb.txt")
    depth_t, depth_f = stamps("depth.txt")
    mask_t, mask_f = stamps("masks.txt")
    gt = np.loadtxt(folder / "groundtruth.txt", comments="#", ndmin=2)
    T_wc = np.tile(np.eye(4), (len(gt), 1, 1))
    T_wc[:, :3, :3] = Rotation.from_quat(gt[:, 4:8]).as_matrix()
    T_wc[:, :3, 3] = gt[:, 1:4]
    cam = json.loads((folder / "intrinsics.json").read_text())
    K = np.array([[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1.0]])
    return {
        "rgb_t": rgb_t, "depth_t": depth_t, "mask_t": mask_t, "gt_t": gt[:, 0].tolist(),
        "rgb_f": rgb_f, "depth_f": depth_f, "mask_f": mask_f,
        "rgb": [cv2.imread(str(folder / f), cv2.IMREAD_UNCHANGED) for f in rgb_f],
        "depth": [cv2.imread(str(folder / f), cv2.IMREAD_UNCHANGED) for f in depth_f],
        "mask": [cv2.imread(str(folder / f), cv2.IMREAD_UNCHANGED) for f in mask_f],
        "T_wc": T_wc, "K": K, "camera": cam,
        "objects": json.loads((folder / "objects.json").read_text()),
        "generator": json.loads((folder / "generator.json").read_text()),
    }


def world_points(depth_units: np.ndarray, K: np.ndarray, T_wc: np.ndarray) -> np.ndarray:
    """[H, W, 3] world points of a 16-bit depth image (metres = units / 5000)."""
    h, w = depth_units.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    z = depth_units / 5000.0
    p_c = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], axis=-1)
    return p_c @ T_wc[:3, :3].T + T_wc[:3, 3]


def object_sdf(obj: dict, k: int, p_w: np.ndarray) -> np.ndarray:
    """Signed distance of world points [..., 3] to object ``obj`` at frame ``k``."""
    T = np.asarray(obj["T_wo"][k])
    p = (p_w - T[:3, 3]) @ T[:3, :3]
    if obj["shape"] == "sphere":
        return np.linalg.norm(p, axis=-1) - obj["radius"]
    q = np.abs(p) - np.asarray(obj["half_extents"])
    return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(axis=-1), 0.0)


def wall_label(p_w: np.ndarray, room: dict) -> np.ndarray:
    """[...] index 0-5 of the room wall a point lies on (-x, +x, -y, +y, -z, +z), -1 if none."""
    lo, hi = np.asarray(room["min"]), np.asarray(room["max"])
    dist = np.concatenate([np.abs(p_w - lo), np.abs(p_w - hi)], axis=-1)[..., [0, 3, 1, 4, 2, 5]]
    label = np.argmin(dist, axis=-1)
    return np.where(np.min(dist, axis=-1) < SURFACE_TOL, label, -1)


def pose_changes(T_wo: np.ndarray) -> np.ndarray:
    """[N] bool: pose k differs from pose k-1 or k+1 (the documented 'moving' definition)."""
    diff = np.abs(np.diff(T_wo, axis=0)).max(axis=(1, 2)) > 0
    return np.concatenate([diff, [False]]) | np.concatenate([[False], diff])


def on_objects(data: dict, k: int) -> np.ndarray:
    """[M, H, W] bool: the pixel's back-projected point lies on object m's surface."""
    p_w = world_points(data["depth"][k], data["K"], data["T_wc"][k])
    return np.stack([np.abs(object_sdf(o, k, p_w)) < SURFACE_TOL for o in data["objects"]["objects"]])


@pytest.fixture(scope="module")
def seq(tmp_path_factory) -> dict:
    folder = tmp_path_factory.mktemp("synthetic") / "seq"
    generate_synthetic(folder, width=W, height=H, frames=FRAMES, seed=SEED, progress=False)
    data = load(folder)
    data["folder"] = folder
    data["on"] = [on_objects(data, k) for k in range(FRAMES)]
    return data


def test_files_decode_with_the_right_sizes_and_lists_agree(seq):
    assert len(seq["rgb"]) == len(seq["depth"]) == len(seq["mask"]) == FRAMES
    for rgb, depth, mask in zip(seq["rgb"], seq["depth"], seq["mask"]):
        assert rgb.shape == (H, W, 3) and rgb.dtype == np.uint8
        assert depth.shape == (H, W) and depth.dtype == np.uint16
        assert mask.shape == (H, W) and mask.dtype == np.uint8
        assert set(np.unique(mask).tolist()) <= {0, 255}
        assert depth.min() > 0  # exact depth: every pixel-centre ray hits a surface
    assert seq["rgb_t"] == seq["depth_t"] == seq["mask_t"] == seq["gt_t"]
    np.testing.assert_allclose(np.diff(seq["rgb_t"]), 1 / 30, atol=2e-6)
    for t, f in zip(seq["rgb_t"], seq["rgb_f"]):
        assert f == f"rgb/{t:.6f}.png"
    cam = seq["camera"]
    assert (cam["fx"], cam["fy"], cam["cx"], cam["cy"]) == (0.8 * W, 0.8 * W, (W - 1) / 2, (H - 1) / 2)
    assert (cam["width"], cam["height"], cam["distortion"]) == (W, H, [])
    gen = seq["generator"]
    assert (gen["seed"], gen["width"], gen["height"], gen["frames"]) == (SEED, W, H, FRAMES)
    objects = seq["objects"]["objects"]
    assert [o["motion"] for o in objects] == ["moving", "static_then_moving", "entering"]
    for o in objects:
        assert np.asarray(o["T_wo"]).shape == (FRAMES, 4, 4) and len(o["moving"]) == FRAMES


def test_the_package_reader_serves_the_layout(seq):
    sequence = open_tum_sequence(seq["folder"])
    assert len(sequence) == FRAMES
    assert sequence.intrinsics.fx == 0.8 * W
    frame = sequence[FRAMES - 1]
    np.testing.assert_array_equal(frame.motion_mask_gt, seq["mask"][-1] > 0)
    np.testing.assert_allclose(frame.T_wc_gt, seq["T_wc"][-1], atol=1e-8)


def test_mask_is_exactly_the_pixels_on_a_moving_object(seq):
    objects = seq["objects"]["objects"]
    for o in objects:
        assert o["moving"] == pose_changes(np.asarray(o["T_wo"])).tolist()
    for k in range(FRAMES):
        on = seq["on"][k]
        p_w = world_points(seq["depth"][k], seq["K"], seq["T_wc"][k])
        on_room = wall_label(p_w, seq["objects"]["room"]) >= 0
        # Every pixel sees exactly one surface: a wall or one object.
        np.testing.assert_array_equal(on_room.astype(int) + on.sum(axis=0), np.ones((H, W), int))
        moving = np.array([o["moving"][k] for o in objects])
        expected = on[moving].any(axis=0)
        np.testing.assert_array_equal(seq["mask"][k] > 0, expected, err_msg=f"frame {k}")


def test_each_mover_shows_its_motion_pattern(seq):
    objects = seq["objects"]["objects"]
    share = np.array([[seq["on"][k][m].mean() for k in range(FRAMES)] for m in range(3)])  # [M, N]
    in_mask = np.array([[(seq["on"][k][m] & (seq["mask"][k] > 0)).any() for k in range(FRAMES)]
                        for m in range(3)])
    # Orbiter: moving and visible (> 1 % of the image) in every frame.
    assert in_mask[0].all() and share[0].min() > 0.01
    # Sleeper: visible throughout; at rest while s = k / (N - 1) <= 1/3, so frames k with
    # 3 (k + 1) <= N - 1 (and their successor) share its first pose; out of the mask there, in later.
    rest = sum(1 for k in range(FRAMES) if 3 * (k + 1) <= FRAMES - 1)
    assert rest == 5 and share[1].min() > 0.01
    assert not np.any(objects[1]["moving"][:rest]) and all(objects[1]["moving"][rest:])
    assert not in_mask[1, :rest].any() and in_mask[1, rest:].all()
    # Entrant: not in view in frame 0, in the mask and > 1 % of the image in the last third.
    assert share[2, 0] == 0 and not in_mask[2, 0]
    assert in_mask[2, -FRAMES // 3:].all() and share[2, -FRAMES // 3:].min() > 0.01


def bilinear(image: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Bilinear interpolation of [H, W] ``image`` at float pixel coordinates (inside the image)."""
    u0, v0 = np.floor(u).astype(int), np.floor(v).astype(int)
    a, b = u - u0, v - v0
    return ((1 - a) * (1 - b) * image[v0, u0] + a * (1 - b) * image[v0, u0 + 1]
            + (1 - a) * b * image[v0 + 1, u0] + a * b * image[v0 + 1, u0 + 1])


def test_static_pixels_reproject_with_gt_poses_and_depths_to_below_a_millimetre(seq):
    """Static wall pixels of frame i, moved into frame j = i + 3 with gt depth and poses, land where j's
    depth agrees. j's depth is interpolated bilinearly in inverse depth (exact on a plane) over
    2x2 neighbourhoods that are static, valid and on one wall; occluded points (j's depth > 1 cm
    nearer) are left out. More than half of all static pixels must be tested."""
    K, room = seq["K"], seq["objects"]["room"]
    for i in range(0, FRAMES - 3, 4):
        j = i + 3
        static_i = (seq["mask"][i] == 0) & (seq["depth"][i] > 0)
        p_w = world_points(seq["depth"][i], K, seq["T_wc"][i])
        # An object at rest in frame i may have moved by frame j: sources are wall points.
        p_w = p_w[static_i & (wall_label(p_w, room) >= 0)]
        T_cw = np.linalg.inv(seq["T_wc"][j])
        p_j = p_w @ T_cw[:3, :3].T + T_cw[:3, 3]
        u = K[0, 0] * p_j[:, 0] / p_j[:, 2] + K[0, 2]
        v = K[1, 1] * p_j[:, 1] / p_j[:, 2] + K[1, 2]
        inside = (u >= 0) & (u < W - 1) & (v >= 0) & (v < H - 1) & (p_j[:, 2] > 0)
        u, v, z_pred = u[inside], v[inside], p_j[inside, 2]
        label = wall_label(world_points(seq["depth"][j], K, seq["T_wc"][j]), room)
        label[(seq["mask"][j] > 0) | (seq["depth"][j] == 0)] = -1
        u0, v0 = np.floor(u).astype(int), np.floor(v).astype(int)
        corners = np.stack([label[v0, u0], label[v0, u0 + 1], label[v0 + 1, u0], label[v0 + 1, u0 + 1]])
        planar = (corners[0] >= 0) & (corners == corners[0]).all(axis=0)
        inv_depth = 5000.0 / np.maximum(seq["depth"][j].astype(np.float64), 1)
        z_j = 1.0 / bilinear(inv_depth, u[planar], v[planar])
        visible = z_j > z_pred[planar] - 0.01
        error = np.abs(z_j - z_pred[planar])[visible]
        assert len(error) > 0.5 * static_i.sum(), f"only {len(error)} of {static_i.sum()} static pixels tested"
        print(f"frames {i}->{j}: {len(error)} of {static_i.sum()} static pixels tested, "
              f"max error {error.max() * 1e3:.3f} mm")
        assert error.max() < 1e-3, f"frames {i}->{j}: max reprojection depth error {error.max() * 1e3:.3f} mm"


def test_movers_keep_clear_of_each_other_the_walls_and_the_camera(tmp_path):
    """Bounding spheres (radius = |size|) stay apart, inside the room and off the camera, for
    several seeds."""
    for seed in range(4):
        data = load(generate_synthetic(tmp_path / f"s{seed}", width=64, height=48, frames=24, seed=seed,
                                       progress=False))
        objects, room = data["objects"]["objects"], data["objects"]["room"]
        centres = [np.asarray(o["T_wo"])[:, :3, 3] for o in objects]
        radii = [np.linalg.norm(o.get("half_extents", [o.get("radius", 0.0)])) for o in objects]
        for a in range(3):
            inner = np.minimum(centres[a] - room["min"], np.asarray(room["max"]) - centres[a]).min()
            assert inner > radii[a]
            assert np.linalg.norm(centres[a] - data["T_wc"][:, :3, 3], axis=1).min() > radii[a] + 0.1
            for b in range(a + 1, 3):
                assert np.linalg.norm(centres[a] - centres[b], axis=1).min() > radii[a] + radii[b]


def read_all(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_same_seed_gives_identical_bytes_and_another_seed_differs(tmp_path):
    def make(name, seed):
        return read_all(generate_synthetic(tmp_path / name, width=64, height=48, frames=6, seed=seed,
                                           progress=False))

    a, b, c = make("a", 7), make("b", 7), make("c", 8)
    assert a == b
    assert a.keys() == c.keys()
    changed = [name for name in a if name.startswith("rgb/") and a[name] != c[name]]
    assert len(changed) == 6


def test_depth_noise_and_holes(tmp_path):
    frames = 6

    def depths(name, **options):
        folder = generate_synthetic(tmp_path / name, width=64, height=48, frames=frames, seed=1, progress=False,
                                    **options)
        return np.stack([d.astype(np.float64) / 5000.0 for d in load(folder)["depth"]])

    clean = depths("clean")
    holes = depths("holes", hole_fraction=0.2)
    noisy = depths("noisy", depth_noise=0.01)
    assert clean.min() > 0
    invalid = holes == 0
    assert abs(invalid.mean() - 0.2) < 0.015
    np.testing.assert_array_equal(holes[~invalid], clean[~invalid])
    # std at depth z is 0.01 * z^2: the normalised residual has unit std and zero mean.
    r = (noisy - clean) / (0.01 * clean ** 2)
    assert abs(r.std() - 1.0) < 0.05
    assert abs(r.mean()) < 4.0 / np.sqrt(r.size)


@pytest.mark.parametrize("size", [(63, 48), (64, 47), (641, 480), (640, 481), (32, 24)])
def test_sizes_outside_the_range_are_rejected(tmp_path, size):
    with pytest.raises(InputError, match="--size"):
        generate_synthetic(tmp_path / "out", width=size[0], height=size[1], frames=2, progress=False)
    assert not (tmp_path / "out").exists()


def test_largest_size(tmp_path):
    data = load(generate_synthetic(tmp_path / "big", width=640, height=480, frames=2, seed=0, progress=False))
    assert data["rgb"][0].shape == (480, 640, 3) and data["depth"][1].shape == (480, 640)
    assert data["camera"]["fx"] == 512.0 and data["camera"]["cx"] == 319.5
    objects = data["objects"]["objects"]
    for k in range(2):
        on = on_objects(data, k)
        expected = on[[o["moving"][k] for o in objects]].any(axis=0)
        np.testing.assert_array_equal(data["mask"][k] > 0, expected)


def test_non_empty_output_folder_is_refused_and_untouched(tmp_path):
    out = tmp_path / "taken"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    with pytest.raises(InputError, match="output folder exists and is not empty"):
        generate_synthetic(out, width=64, height=48, frames=2, progress=False)
    assert [p.name for p in out.iterdir()] == ["keep.txt"] and (out / "keep.txt").read_text() == "mine"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["taken"]


def test_an_empty_output_folder_is_filled(tmp_path):
    out = tmp_path / "empty"
    out.mkdir()
    generate_synthetic(out, width=64, height=48, frames=2, progress=False)
    assert (out / "rgb.txt").is_file() and sorted(p.name for p in tmp_path.iterdir()) == ["empty"]


def test_a_failure_while_writing_leaves_nothing_behind(tmp_path, monkeypatch):
    calls = []

    def failing_write(path, image):
        calls.append(path)
        if len(calls) == 4:
            raise OSError(f"{path}: disk full")
        cv2.imwrite(str(path), image)

    monkeypatch.setattr(writer_module, "write_image", failing_write)
    with pytest.raises(OSError, match="disk full"):
        generate_synthetic(tmp_path / "new" / "deeper" / "out", width=64, height=48, frames=3, progress=False)
    assert list(tmp_path.iterdir()) == []
