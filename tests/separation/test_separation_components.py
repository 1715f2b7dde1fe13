"""Connected components against OpenCV's connectedComponentsWithStats, on random and adversarial masks."""

import cv2
import numpy as np
import pytest
import torch
from conftest import DEVICES

from d2gslam_warp.separation.components import connected_components


def spiral(height: int, width: int) -> np.ndarray:
    """A one-pixel-wide rectangular spiral walked inwards from the top-left corner: one long
    component whose pixel indices jump back and forth across the image."""
    mask = np.zeros((height, width), bool)

    def free(y: int, x: int) -> bool:
        return 0 <= y < height and 0 <= x < width and not mask[y, x]

    y, x, d = 0, 0, 0
    steps = [(0, 1), (1, 0), (0, -1), (-1, 0)]
    mask[0, 0] = True
    for _ in range(height * width):
        for turn in range(2):
            dy, dx = steps[(d + turn) % 4]
            beyond_free = free(y + 2 * dy, x + 2 * dx) or not (0 <= y + 2 * dy < height and 0 <= x + 2 * dx < width)
            if free(y + dy, x + dx) and beyond_free:
                d = (d + turn) % 4
                y, x = y + dy, x + dx
                mask[y, x] = True
                break
        else:
            return mask
    return mask


def masks() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    cases = {f"random_{p}": rng.random((48, 64)) < p for p in (0.1, 0.4, 0.5, 0.6, 0.9)}
    cases["random_odd_size"] = rng.random((61, 97)) < 0.45
    cases["blobs"] = cv2.GaussianBlur(rng.random((48, 64)), (0, 0), 3) > 0.52
    cases["spiral"] = spiral(48, 64)
    yy, xx = np.mgrid[0:48, 0:64]
    cases["checkerboard"] = (yy + xx) % 2 == 0
    cases["stripes"] = xx % 2 == 0
    cases["diagonals"] = (xx - yy) % 3 == 0
    single = np.zeros((48, 64), bool)
    single[17, 33] = True
    cases["single_pixel"] = single
    corners = np.zeros((48, 64), bool)
    corners[0, 0] = corners[0, -1] = corners[-1, 0] = corners[-1, -1] = True
    cases["corners"] = corners
    cases["full"] = np.ones((48, 64), bool)
    cases["empty"] = np.zeros((48, 64), bool)
    cases["one_row"] = rng.random((1, 64)) < 0.5
    cases["one_column"] = rng.random((48, 1)) < 0.5
    return cases


CASES = masks()


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("connectivity", [4, 8])
@pytest.mark.parametrize("name", sorted(CASES))
def test_matches_opencv(name, connectivity, device):
    mask = CASES[name]
    count, cv_labels, stats, cv_centroids = cv2.connectedComponentsWithStats(mask.astype(np.uint8),
                                                                             connectivity=connectivity)
    out = connected_components(torch.from_numpy(mask).to(device), connectivity)
    labels = out.labels.cpu().numpy()
    assert out.count == count - 1
    assert ((labels > 0) == mask).all()
    # the same partition: the pairs (ours, OpenCV's) over foreground pixels form a bijection
    pairs = np.unique(np.stack([labels[mask], cv_labels[mask]], axis=1), axis=0)
    assert len(pairs) == out.count
    assert len(np.unique(pairs[:, 0])) == len(np.unique(pairs[:, 1])) == out.count
    ours, theirs = pairs[:, 0] - 1, pairs[:, 1]
    np.testing.assert_array_equal(out.area.cpu().numpy()[ours], stats[theirs, cv2.CC_STAT_AREA])
    np.testing.assert_allclose(out.centroid.cpu().numpy()[ours], cv_centroids[theirs], atol=1e-9)
    box = out.box.cpu().numpy()[ours]
    np.testing.assert_array_equal(box[:, 0], stats[theirs, cv2.CC_STAT_LEFT])
    np.testing.assert_array_equal(box[:, 1], stats[theirs, cv2.CC_STAT_TOP])
    np.testing.assert_array_equal(box[:, 2] - box[:, 0] + 1, stats[theirs, cv2.CC_STAT_WIDTH])
    np.testing.assert_array_equal(box[:, 3] - box[:, 1] + 1, stats[theirs, cv2.CC_STAT_HEIGHT])
    # documented numbering: in raster order of each component's first pixel
    first = [np.flatnonzero(labels.ravel() == k)[0] for k in range(1, out.count + 1)]
    assert first == sorted(first)


def test_spiral_is_one_long_component():
    mask = spiral(48, 64)
    out = connected_components(torch.from_numpy(mask), 4)
    assert out.count == 1 and int(out.area[0]) == int(mask.sum()) > 1000


@pytest.mark.parametrize("bad, connectivity, message", [
    (torch.zeros(2, 3, 4, dtype=torch.bool), 8, "mask"),
    (torch.zeros(3, 4), 8, "mask"),
    (torch.zeros(3, 4, dtype=torch.bool), 6, "connectivity"),
])
def test_rejects_bad_input(bad, connectivity, message):
    with pytest.raises(ValueError, match=message):
        connected_components(bad, connectivity)
