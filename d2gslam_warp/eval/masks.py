"""Motion-mask quality against ground-truth masks: IoU, precision and recall."""

import statistics

import numpy as np


def mask_scores(predicted: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    """IoU, precision and recall of one [H, W] bool prediction against a non-empty [H, W] truth.
    An empty prediction has precision 0."""
    hits = float((predicted & truth).sum())
    union = float((predicted | truth).sum())
    return {"iou": hits / union, "precision": hits / max(float(predicted.sum()), 1.0),
            "recall": hits / float(truth.sum())}


def mean_mask_scores(scores: list[dict[str, float]]) -> dict:
    """Means of per-frame scores, under the keys ``mask_iou``, ``mask_precision``, ``mask_recall``,
    and ``mask_frames`` (how many frames with a visible mover were scored)."""
    if not scores:
        return {"mask_frames": 0}
    out = {f"mask_{k}": statistics.fmean(s[k] for s in scores) for k in ("iou", "precision", "recall")}
    out["mask_frames"] = len(scores)
    return out
