"""Boxes and NMS: greedy suppression against OpenCV's NMSBoxes, the edge -> inclusive pixel rule."""

import cv2
import numpy as np
import pytest
import torch

from d2gslam_warp.separation.boxes import Boxes, edges_to_pixels, nms, nms_per_class


def random_boxes(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """[n, 4] float xyxy boxes clustered so that many overlap, and [n] distinct scores in (0.01, 1)."""
    centres = rng.uniform(0, 100, (n, 2))
    sizes = rng.uniform(5, 40, (n, 2))
    xyxy = np.concatenate([centres - sizes / 2, centres + sizes / 2], axis=1)
    return xyxy, rng.uniform(0.01, 1.0, n)


def xywh(xyxy: np.ndarray) -> list[tuple[float, float, float, float]]:
    return [(float(a), float(b), float(c - a), float(d - b)) for a, b, c, d in xyxy]


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("iou", [0.1, 0.45, 0.7])
def test_nms_matches_opencv(seed, iou):
    xyxy, scores = random_boxes(np.random.default_rng(seed), 200)
    expected = cv2.dnn.NMSBoxes(xywh(xyxy), scores.tolist(), 0.0, iou)
    kept = nms(xyxy, scores, iou)
    assert kept.dtype == np.int64
    assert 5 < len(kept) < 200  # the boxes overlap enough for suppression to matter
    assert kept.tolist() == np.asarray(expected).reshape(-1).tolist()


@pytest.mark.parametrize("seed", range(3))
def test_nms_per_class_matches_opencv_batched(seed):
    rng = np.random.default_rng(100 + seed)
    xyxy, scores = random_boxes(rng, 150)
    labels = rng.integers(0, 3, 150)
    expected = cv2.dnn.NMSBoxesBatched(xywh(xyxy), scores.tolist(), labels.tolist(), 0.0, 0.45)
    kept = nms_per_class(xyxy, scores, labels, 0.45)
    assert sorted(kept.tolist()) == sorted(np.asarray(expected).reshape(-1).tolist())
    assert np.all(np.diff(scores[kept]) <= 0)  # highest score first


def test_nms_small_cases():
    assert nms(np.zeros((0, 4)), np.zeros(0), 0.5).tolist() == []
    same = np.array([[0, 0, 10, 10], [0, 0, 10, 10], [20, 20, 30, 30]], dtype=float)
    assert nms(same, np.array([0.5, 0.9, 0.1]), 0.5).tolist() == [1, 2]
    # IoU of these two is 50 / 150 = 1/3: kept at a threshold above it, suppressed below it
    pair = np.array([[0, 0, 10, 10], [5, 0, 15, 10]], dtype=float)
    assert nms(pair, np.array([0.9, 0.8]), 0.34).tolist() == [0, 1]
    assert nms(pair, np.array([0.9, 0.8]), 0.33).tolist() == [0]
    # IoU exactly 1/2 at a threshold of 1/2: not above it, so kept (as OpenCV does)
    half = np.array([[0, 0, 10, 10], [0, 0, 10, 5]], dtype=float)
    assert nms(half, np.array([0.9, 0.8]), 0.5).tolist() == [0, 1]
    # same boxes, different classes: both survive per-class NMS
    assert sorted(nms_per_class(same[:2], np.array([0.5, 0.9]), np.array([0, 1]), 0.5).tolist()) == [0, 1]


def test_edges_to_pixels_inclusive_and_clipped():
    edges = np.array([[10, 5, 20, 15], [-5, -3, 70, 50], [3.2, 4.0, 3.6, 4.4]], dtype=float)
    pixels = edges_to_pixels(edges, height=48, width=64)
    assert pixels.dtype == np.float32
    np.testing.assert_allclose(pixels, [[10, 5, 19, 14], [0, 0, 63, 47], [3.2, 4.0, 3.2, 4.0]], atol=1e-6)


def test_empty_boxes():
    boxes = Boxes.empty("cpu")
    assert len(boxes) == 0
    assert boxes.xyxy.shape == (0, 4) and boxes.xyxy.dtype == torch.float32
    assert boxes.scores.shape == (0,) and boxes.scores.dtype == torch.float32
    assert boxes.labels.shape == (0,) and boxes.labels.dtype == torch.int64
    assert len(Boxes(torch.zeros(3, 4), torch.zeros(3), torch.zeros(3, dtype=torch.int64))) == 3
