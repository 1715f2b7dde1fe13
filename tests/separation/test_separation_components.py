"""Connected components against OpenCV's connectedComponentsWithStats, on random and adversarial masks."""

import cv2
import numpy as np
import pytest
import torch
from conftest import DEVICES

from d2gslam_warp.separation.components import Surfaces, connected_components, label_counts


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
    # without measuring: the same labels, areas from the label histogram, no centroids or boxes
    quick = connected_components(torch.from_numpy(mask).to(device), connectivity, measure=False)
    assert torch.equal(quick.labels, out.labels) and torch.equal(quick.area, out.area)
    assert quick.centroid is None and quick.box is None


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


def graph_reference(mask: np.ndarray, depth: np.ndarray, step: float, connectivity: int, joins=None) -> np.ndarray:
    """Component index per pixel from scipy's graph components over the edges the docstring allows
    (and, with ``joins``, over those for which ``joins(a, b)`` of the two pixel slices is True)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components as graph_components

    h, w = mask.shape
    index = np.arange(h * w).reshape(h, w)
    offsets = [(0, 1), (1, 0)] + ([(1, 1), (1, -1)] if connectivity == 8 else [])
    rows, cols = [], []
    for dy, dx in offsets:
        y0, y1 = 0, h - dy
        x0, x1 = max(0, -dx), w - max(0, dx)
        a = (slice(y0, y1), slice(x0, x1))
        b = (slice(y0 + dy, y1 + dy), slice(x0 + dx, x1 + dx))
        ok = mask[a] & mask[b] & (np.abs(depth[a] - depth[b]) <= step * np.minimum(depth[a], depth[b]))
        if joins is not None:
            ok &= joins(a, b)
        rows.append(index[a][ok])
        cols.append(index[b][ok])
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    graph = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(h * w, h * w))
    return graph_components(graph, directed=False)[1].reshape(h, w)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("connectivity", [4, 8])
def test_depth_edges_split_components(connectivity, device):
    """With a depth image, neighbours join only across small relative depth steps (scipy reference)."""
    rng = np.random.default_rng(5)
    yy, xx = np.mgrid[0:48, 0:64]
    depth = np.where(xx + 0.5 * yy < 40, 1.0, 1.3) + 0.004 * rng.standard_normal((48, 64))
    depth = np.where((xx - 45) ** 2 + (yy - 12) ** 2 < 60, 0.8, depth).astype(np.float32)
    mask = rng.random((48, 64)) < 0.8
    out = connected_components(torch.from_numpy(mask).to(device), connectivity,
                               torch.from_numpy(depth).to(device), 0.02)
    labels = out.labels.cpu().numpy()
    reference = graph_reference(mask, depth.astype(np.float64), 0.02, connectivity)
    pairs = np.unique(np.stack([labels[mask], reference[mask]], axis=1), axis=0)
    assert len(pairs) == out.count == len(np.unique(reference[mask]))
    assert out.count > connected_components(torch.from_numpy(mask), connectivity).count


@pytest.mark.parametrize("device", DEVICES)
def test_surface_test_splits_components(device):
    """With normals and points, neighbours join only where the normals' cosine is at least min_cos
    and each point is within max_offset of its depth from the other's tangent plane (scipy
    reference of that rule, on noisy normals and points; pixels without a normal join nothing)."""
    rng = np.random.default_rng(7)
    h, w = 48, 64
    yy, xx = np.mgrid[0:h, 0:w]
    depth = (2.0 + 0.002 * rng.standard_normal((h, w))).astype(np.float32)
    points = np.stack([(xx - 32) / 50 * depth, (yy - 24) / 50 * depth, depth], -1).astype(np.float32)
    points[..., 2] += np.where(xx > 40, 0.05, 0.0).astype(np.float32)
    tilt = np.where((yy > 30)[..., None], [0.0, 0.6, 0.8], [0.0, 0.0, 1.0]) + 0.1 * rng.standard_normal((h, w, 3))
    normals = (tilt / np.linalg.norm(tilt, axis=-1, keepdims=True)).astype(np.float32)
    normals[rng.random((h, w)) < 0.05] = 0.0
    mask = rng.random((h, w)) < 0.9
    min_cos, max_offset = 0.9, 0.01

    def joins(a, b):
        na, nb, gap = normals[a], normals[b], points[b] - points[a]
        has = (np.abs(na).sum(-1) > 0) & (np.abs(nb).sum(-1) > 0)
        return (has & ((na * nb).sum(-1) >= min_cos) & (np.abs((na * gap).sum(-1)) <= max_offset * points[b][..., 2])
                & (np.abs((nb * gap).sum(-1)) <= max_offset * points[a][..., 2]))

    surfaces = Surfaces(torch.from_numpy(points).to(device), torch.from_numpy(normals).to(device), min_cos, max_offset)
    out = connected_components(torch.from_numpy(mask).to(device), 4, torch.from_numpy(depth).to(device), 0.05,
                               measure=False, surfaces=surfaces)
    labels = out.labels.cpu().numpy()
    reference = graph_reference(mask, depth.astype(np.float64), 0.05, 4, joins)
    pairs = np.unique(np.stack([labels[mask], reference[mask]], axis=1), axis=0)
    assert len(pairs) == out.count == len(np.unique(reference[mask]))
    plain = connected_components(torch.from_numpy(mask), 4, torch.from_numpy(depth), 0.05).count
    assert out.count > plain + 100


@pytest.mark.parametrize("device", DEVICES)
def test_label_counts_match_numpy_bincount_of_the_selected_labels(device):
    """Each label's pixels within a random selection, background included, as numpy's bincount of
    the labels at the selected pixels (OpenCV's labelling of a random mask as the labels)."""
    rng = np.random.default_rng(3)
    mask = rng.random((48, 64)) < 0.45
    count, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=4)
    where = rng.random((48, 64)) < 0.3
    components = connected_components(torch.from_numpy(mask).to(device), 4)
    assert components.count == count - 1
    got = label_counts(components, torch.from_numpy(where).to(device)).cpu().numpy()
    ours = components.labels.cpu().numpy()
    assert np.array_equal(got, np.bincount(ours[where], minlength=count))
    assert got.sum() == where.sum() and got.dtype == np.int64
