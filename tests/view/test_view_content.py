"""The viewer's content: splats against independent numpy / pure-torch references, the mask tint,
the ground truth brought into the run's frame."""

import numpy as np
import pytest
from run_dir import FRAMES, INTR, dynamic_gaussians, poses, write_inputs, write_run

from d2gslam_warp.errors import InputError
from d2gslam_warp.render import _torch_impl
from d2gslam_warp.replay import load_run
from d2gslam_warp.view.content import (MASK_TINT, dynamic_splats, first_frame_viewpoint, gt_in_run_frame,
                                       path_segments, read_run_view, static_splats, tinted, visible)


def quat_matrix_np(q: np.ndarray) -> np.ndarray:
    """Rotation matrices of (w, x, y, z) quaternions, normalised first."""
    w, x, y, z = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
    return np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
                     np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
                     np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], 1)


def test_static_splats_are_the_activated_gaussians(tmp_path):
    maps = load_run(write_run(tmp_path / "run"), "cpu")
    s = static_splats(maps.static)
    g = {k: getattr(maps.static, k).double().numpy() for k in ("means", "log_scales", "quats", "opacity_logits",
                                                                "colors")}
    R = quat_matrix_np(g["quats"])
    cov = R @ (np.exp(2 * g["log_scales"])[:, :, None] * R.transpose(0, 2, 1))
    np.testing.assert_allclose(s.covariances, cov, rtol=1e-4, atol=1e-8)
    np.testing.assert_allclose(s.opacities[:, 0], 1 / (1 + np.exp(-g["opacity_logits"])), rtol=1e-5)
    np.testing.assert_allclose(s.centers, g["means"], rtol=1e-6)
    assert s.rgbs.min() >= 0.0 and s.rgbs.max() <= 1.0 and s.opacities.shape == (len(s), 1)


@pytest.mark.parametrize("time", [0.0, 0.23, 0.5])
def test_dynamic_splats_are_the_4d_gaussians_sliced_at_the_time(time):
    dyn = dynamic_gaussians()
    s = dynamic_splats(dyn, time)
    means, covs, opacities = _torch_impl.slice_dynamic(
        type(dyn)(**{k: v.double() for k, v in vars(dyn).items() if v is not None}), time)
    np.testing.assert_allclose(s.centers, means.numpy(), rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(s.covariances, covs.numpy(), rtol=1e-3, atol=1e-7)
    np.testing.assert_allclose(s.opacities[:, 0], opacities.numpy(), rtol=1e-4, atol=1e-7)
    kept = visible(s, 0.3)
    assert len(kept) == int((opacities >= 0.3).sum()) and kept.opacities.min(initial=1.0) >= 0.3


def test_tint_blends_the_mask_colour_over_moving_pixels_only():
    image = np.full((4, 5, 3), 100, np.uint8)
    mask = np.zeros((4, 5), bool)
    mask[1, 2] = True
    out = tinted(image, mask)
    np.testing.assert_array_equal(out[~mask], image[~mask])
    np.testing.assert_array_equal(out[1, 2], np.round(0.5 * 100 + 0.5 * MASK_TINT).astype(np.uint8))


def test_ground_truth_is_brought_into_the_run_frame(tmp_path):
    angle = 0.7
    T = np.eye(4)
    T[:3, :3] = [[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]]
    T[:3, 3] = [1.0, -2.0, 0.5]
    run = write_run(tmp_path / "run")
    view = read_run_view(load_run(run, "cpu"), run, write_inputs(tmp_path / "data", T))
    np.testing.assert_allclose(view.gt_wc, poses(), atol=1e-6)
    assert all(m is not None and m.shape == (INTR.height, INTR.width) for m in view.masks)
    assert [int(im[0, 0, 0]) for im in view.images] == [40 * k for k in range(FRAMES)]
    segments = path_segments(view.maps.poses_wc)
    assert segments.shape == (FRAMES - 1, 2, 3)
    np.testing.assert_allclose(segments[:, 1] - segments[:, 0], np.tile([0.05, 0, 0], (FRAMES - 1, 1)), atol=1e-6)


def test_ground_truth_alignment_needs_matching_timestamps():
    with pytest.raises(InputError, match="groundtruth.txt"):
        gt_in_run_frame(np.array([0.0, 1.0, 2.0]), poses(3), np.array([10.0, 11.0, 12.0]), poses(3))


def test_an_input_folder_without_rgb_txt_is_named(tmp_path):
    run = write_run(tmp_path / "run")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="rgb.txt"):
        read_run_view(load_run(run, "cpu"), run, tmp_path / "empty")


def test_the_browser_starts_over_the_first_cameras_shoulder():
    """A camera turned 90 degrees about world y and moved: the view looks along its optical axis at
    the median depth of the points in front of it (the one behind is ignored), from half that depth
    behind and a tenth above, with its image-up as up."""
    T = np.eye(4)
    T[:3, :3] = [[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]  # optical axis +z_c -> world +x
    T[:3, 3] = [1.0, 2.0, 3.0]
    points = np.array([[3.0, 2.0, 3.0], [5.0, 2.5, 3.0], [4.0, 1.0, 4.0], [-1.0, 2.0, 3.0]])
    view = first_frame_viewpoint(T, points)
    np.testing.assert_allclose(view.look_at, [4.0, 2.0, 3.0])
    np.testing.assert_allclose(view.up, [0.0, -1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(view.position, [1.0 - 1.5, 2.0 - 0.3, 3.0])
    empty = first_frame_viewpoint(np.eye(4), np.empty((0, 3)))
    np.testing.assert_allclose(empty.look_at, [0.0, 0.0, 1.0])
