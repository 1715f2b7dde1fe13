"""Mask scores on hand-counted cases."""

import numpy as np
import pytest

from d2gslam_warp.eval.masks import mask_scores, mean_mask_scores


def test_scores_of_overlapping_squares():
    truth = np.zeros((10, 10), bool)
    truth[0:4, 0:4] = True  # 16 px
    predicted = np.zeros((10, 10), bool)
    predicted[2:6, 0:4] = True  # 16 px, 8 shared
    scores = mask_scores(predicted, truth)
    assert scores == pytest.approx({"iou": 8 / 24, "precision": 0.5, "recall": 0.5})


def test_empty_prediction_and_means():
    truth = np.ones((4, 4), bool)
    assert mask_scores(np.zeros((4, 4), bool), truth) == {"iou": 0.0, "precision": 0.0, "recall": 0.0}
    means = mean_mask_scores([mask_scores(truth, truth), mask_scores(np.zeros((4, 4), bool), truth)])
    assert means == {"mask_iou": 0.5, "mask_precision": 0.5, "mask_recall": 0.5, "mask_frames": 2}
    assert mean_mask_scores([]) == {"mask_frames": 0}
