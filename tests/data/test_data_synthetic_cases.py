"""The harder synthetic scenes (``--case``): exact contacts, occlusion, clutter without movers, and
masks that are exactly the pixels on moving objects, checked on the decoded files."""

import numpy as np
import pytest
from test_data_synthetic import SURFACE_TOL, load, object_sdf, wall_label, world_points

from d2gslam_warp.data.synthetic import generate_synthetic
from d2gslam_warp.errors import InputError

W, H, FRAMES, SEED = 64, 48, 12, 2


CASES = ("contact", "occlusion", "clutter")


@pytest.fixture(scope="module")
def generated(tmp_path_factory) -> dict:
    """Each case's sequence, decoded, by name."""
    out = {}
    for name in CASES:
        folder = tmp_path_factory.mktemp(name) / "seq"
        generate_synthetic(folder, width=W, height=H, frames=FRAMES, seed=SEED, progress=False, case=name)
        out[name] = load(folder) | {"folder": folder}
    return out


def objects_named(data: dict) -> dict:
    return {o["name"]: o for o in data["objects"]["objects"]}


def bottom_y(obj: dict) -> np.ndarray:
    """[N] world y of the bottom face of an axis-aligned box (y points down)."""
    return np.asarray(obj["T_wo"])[:, 1, 3] + obj["half_extents"][1]


def surfaces(data: dict, k: int) -> tuple[np.ndarray, np.ndarray]:
    """[H, W] bool: the pixel's point lies on a moving object; on a static surface (room or box)."""
    p_w = world_points(data["depth"][k], data["K"], data["T_wc"][k])
    on_static = wall_label(p_w, data["objects"]["room"]) >= 0
    on_moving = np.zeros((H, W), bool)
    for o in data["objects"]["objects"]:
        on = np.abs(object_sdf(o, k, p_w)) < SURFACE_TOL
        if o["moving"][k]:
            on_moving |= on
        else:
            on_static |= on
    return on_moving, on_static


@pytest.mark.parametrize("name", CASES)
def test_every_pixel_is_on_a_surface_and_the_mask_is_the_moving_ones(generated, name):
    """Mask pixels lie on a moving object; pixels on a moving object and on no static surface are
    masked (where a mover touches a static surface a point can lie on both)."""
    case = generated[name]
    for k in range(FRAMES):
        on_moving, on_static = surfaces(case, k)
        mask = case["mask"][k] > 0
        assert (on_moving | on_static).all(), f"frame {k}: a pixel on no surface"
        assert not (mask & ~on_moving).any(), f"frame {k}"
        assert not (on_moving & ~on_static & ~mask).any(), f"frame {k}"


@pytest.mark.parametrize("name", CASES)
def test_static_objects_never_move_and_are_in_the_ground_truth_mesh(generated, name):
    case = generated[name]
    statics = [o for o in case["objects"]["objects"] if o["motion"] == "static"]
    assert statics
    for o in statics:
        assert not any(o["moving"]) and np.allclose(np.asarray(o["T_wo"])[:, :3, :3], np.eye(3))
    header = (case["folder"] / "mesh.ply").read_text().split("end_header")[0]
    assert f"element vertex {8 * (1 + len(statics))}" in header and f"element face {12 * (1 + len(statics))}" in header


def test_contact_movers_touch_their_supports_and_move_from_the_first_frame(generated):
    case = generated["contact"]
    o = objects_named(case)
    floor, back_wall = case["objects"]["room"]["max"][1], case["objects"]["room"]["max"][2]
    table_top = np.asarray(o["table"]["T_wo"])[0, 1, 3] - o["table"]["half_extents"][1]
    np.testing.assert_allclose(bottom_y(o["walker"]), floor, atol=1e-12)
    np.testing.assert_allclose(bottom_y(o["slider"]), table_top, atol=1e-12)
    np.testing.assert_allclose(bottom_y(o["table"]), floor, atol=1e-12)
    np.testing.assert_allclose(np.asarray(o["leaner"]["T_wo"])[:, 2, 3] + o["leaner"]["half_extents"][2], back_wall,
                               atol=1e-12)
    slider_x = np.asarray(o["slider"]["T_wo"])[:, 0, 3]
    table_x, table_half = o["table"]["T_wo"][0][0][3], o["table"]["half_extents"][0]
    assert (np.abs(slider_x - table_x) + o["slider"]["half_extents"][0] <= table_half).all(), "slides off the table"
    for name in ("walker", "slider", "leaner"):
        assert all(o[name]["moving"]), name
    assert (case["mask"][0] > 0).sum() > 0.05 * W * H, "movers are in view and moving at frame 0"


def test_occlusion_hides_the_passer_and_the_entrant_comes_in_from_the_border(generated):
    case = generated["occlusion"]
    o = objects_named(case)
    visible = {name: [] for name in ("passer", "entrant")}
    for k in range(FRAMES):
        p_w = world_points(case["depth"][k], case["K"], case["T_wc"][k])
        for name in visible:
            visible[name].append(int((np.abs(object_sdf(o[name], k, p_w)) < SURFACE_TOL).sum()))
    passer = np.array(visible["passer"])
    assert passer.min() < 0.5 * passer.max(), passer
    assert visible["entrant"][0] == 0 < visible["entrant"][-1], visible["entrant"]
    assert all(o["entrant"]["moving"]) and all(o["passer"]["moving"])


def test_clutter_has_no_mover_and_strong_depth_edges(generated):
    """No mask pixel, and depth jumps of more than 30 cm between neighbours in a quarter of the
    rows (the room alone, seen from inside, has continuous depth)."""
    case = generated["clutter"]
    assert all(o["motion"] == "static" for o in case["objects"]["objects"])
    assert all(not (m > 0).any() for m in case["mask"])
    depth = case["depth"][0] / 5000.0
    jumps = np.abs(np.diff(depth, axis=1)) > 0.3
    assert jumps.any(axis=1).sum() >= H // 4, jumps.any(axis=1).sum()


def test_an_unknown_case_is_refused(tmp_path):
    with pytest.raises(InputError, match="--case: 'stairs' is not one of default, contact, occlusion, clutter"):
        generate_synthetic(tmp_path / "x", width=W, height=H, frames=2, case="stairs")
    assert not (tmp_path / "x").exists()
