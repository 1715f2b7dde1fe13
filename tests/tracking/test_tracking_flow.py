"""Flow correspondences against the projection of exact synthetic geometry through ground-truth poses."""

import cv2
import numpy as np

from d2gslam_warp.config import load_config
from d2gslam_warp.data.open import open_sequence
from d2gslam_warp.tracking.flow import edge_pixels, grey, grid, pair_flows, widen

CONFIG = load_config(None, ["data.format=tum"])


def gt_projection(frame_i, frame_j, intr, pixels, depth) -> np.ndarray:
    """[P, 2] where the surface seen at ``pixels`` (depth ``depth``) of frame i appears in frame j."""
    x = np.stack([(pixels[:, 0] - intr.cx) / intr.fx * depth, (pixels[:, 1] - intr.cy) / intr.fy * depth, depth,
                  np.ones_like(depth)], axis=1)
    xj = x @ (np.linalg.inv(frame_j.T_wc_gt) @ frame_i.T_wc_gt).T
    return np.stack([intr.fx * xj[:, 0] / xj[:, 2] + intr.cx, intr.fy * xj[:, 1] / xj[:, 2] + intr.cy], axis=1)


def test_flow_targets_follow_the_true_motion(static_synthetic):
    seq = open_sequence(static_synthetic, CONFIG.data, CONFIG.camera)
    fi, fj = seq[0], seq[3]
    got = edge_pixels(*pair_flows(grey(fi.rgb), grey(fj.rgb), "medium"), fi.depth, None, None, stride=2,
                      max_fb_error=1.0, fb_scale=0.5)
    truth = gt_projection(fi, fj, seq.intrinsics, got.pixels.astype(np.float64), got.depth.astype(np.float64))
    error = np.linalg.norm(got.target - truth, axis=1)
    motion = np.linalg.norm(truth - got.pixels, axis=1)
    assert len(error) > 0.5 * len(grid(48, 64, 2)[0])
    assert np.median(motion) > 2.0, "the frames must move for the check to mean anything"
    assert np.median(error) < 0.25, (np.median(error), np.median(motion))
    assert np.all((got.confidence > 0) & (got.confidence <= 1))


def test_moving_pixels_and_pixels_without_depth_are_left_out(mover_synthetic):
    seq = open_sequence(mover_synthetic, CONFIG.data, CONFIG.camera)
    fi, fj = seq[10], seq[12]
    depth = fi.depth.copy()
    depth[:, :16] = 0.0
    got = edge_pixels(*pair_flows(grey(fi.rgb), grey(fj.rgb), "medium"), depth, fi.motion_mask_gt,
                      fj.motion_mask_gt, stride=2, max_fb_error=1.0, fb_scale=0.5)
    u, v = got.pixels[:, 0].astype(int), got.pixels[:, 1].astype(int)
    assert fi.motion_mask_gt.any() and len(u) > 0
    assert not fi.motion_mask_gt[v, u].any()
    q = np.rint(got.target).astype(int)
    assert not fj.motion_mask_gt[q[:, 1], q[:, 0]].any()
    assert (u >= 16).all()


def test_widened_mask_holds_the_pixels_within_the_margin():
    """Against OpenCV's exact Euclidean distance transform: a pixel is in the widened mask exactly
    when its distance to the nearest masked pixel is at most the margin."""
    rng = np.random.default_rng(0)
    mask = rng.random((40, 50)) < 0.01
    distance = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    for margin in (1, 3, 6):
        np.testing.assert_array_equal(widen(mask, margin), distance <= margin + 1e-4)
    assert widen(None, 3) is None
    np.testing.assert_array_equal(widen(mask, 0), mask)
