"""Detector boxes in one frame, and greedy non-maximum suppression.

Convention: a box is (x_min, y_min, x_max, y_max) in pixels of the input frame, inclusive (the pixel
at (x_max, y_max) belongs to the box), pixel centres at integers, clipped to the image. Detectors
predict the box's outer edges in continuous coordinates (a box over pixels 10..19 has edges 10 and
20); ``edges_to_pixels`` turns those into the inclusive pixel convention. NMS measures overlap on
the continuous rectangles (area = (x_max - x_min) (y_max - y_min)), as OpenCV's ``NMSBoxes`` does.
"""

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor


@dataclass
class Boxes:
    """The detections of one frame.

    Attributes:
        xyxy: [B, 4] float32 (x_min, y_min, x_max, y_max), pixels of the input frame, inclusive,
            clipped to the image.
        scores: [B] float32 detection confidence in [0, 1].
        labels: [B] int64 model class ids (COCO ids for YOLOX: 0 = person).
    """

    xyxy: Tensor
    scores: Tensor
    labels: Tensor

    @classmethod
    def empty(cls, device: torch.device | str) -> "Boxes":
        """No detections, on ``device``."""
        return cls(torch.zeros((0, 4), dtype=torch.float32, device=device),
                   torch.zeros(0, dtype=torch.float32, device=device),
                   torch.zeros(0, dtype=torch.int64, device=device))

    def __len__(self) -> int:
        return int(self.xyxy.shape[0])

    def select(self, keep: Tensor) -> "Boxes":
        """The boxes where ``keep`` [B] bool is True."""
        return Boxes(self.xyxy[keep], self.scores[keep], self.labels[keep])


def box_area(xyxy: np.ndarray) -> np.ndarray:
    """[N] area of the continuous rectangles [N, 4] xyxy (0 for empty ones)."""
    return np.clip(xyxy[:, 2] - xyxy[:, 0], 0, None) * np.clip(xyxy[:, 3] - xyxy[:, 1], 0, None)


def iou_one_to_many(box: np.ndarray, others: np.ndarray) -> np.ndarray:
    """[N] intersection over union of one box [4] with boxes [N, 4], continuous xyxy."""
    lo = np.maximum(box[:2], others[:, :2])
    hi = np.minimum(box[2:], others[:, 2:])
    inter = np.prod(np.clip(hi - lo, 0, None), axis=1)
    union = box_area(box[None])[0] + box_area(others) - inter
    return np.divide(inter, union, out=np.zeros_like(inter), where=union > 0)


def nms(xyxy: np.ndarray, scores: np.ndarray, iou: float) -> np.ndarray:
    """Greedy non-maximum suppression.

    Visits the boxes from the highest score down; a box is kept unless its IoU with an already kept
    box is above ``iou``.

    Args:
        xyxy: [N, 4] float boxes (x_min, y_min, x_max, y_max), continuous coordinates.
        scores: [N] float scores.
        iou: overlap above which the lower-scored box is dropped, in [0, 1].

    Returns:
        [K] int64 indices into the inputs of the kept boxes, highest score first.
    """
    xyxy = np.asarray(xyxy, dtype=np.float64).reshape(-1, 4)
    order = np.argsort(-np.asarray(scores, dtype=np.float64), kind="stable")
    kept = []
    while order.size:
        best, order = order[0], order[1:]
        kept.append(best)
        order = order[iou_one_to_many(xyxy[best], xyxy[order]) <= iou]
    return np.asarray(kept, dtype=np.int64)


def nms_per_class(xyxy: np.ndarray, scores: np.ndarray, labels: np.ndarray, iou: float) -> np.ndarray:
    """``nms`` run separately on the boxes of each label.

    Args:
        xyxy: [N, 4] float continuous boxes.
        scores: [N] float scores.
        labels: [N] int class ids.
        iou: as for ``nms``.

    Returns:
        [K] int64 indices of the kept boxes over all classes, highest score first.
    """
    kept = [np.flatnonzero(labels == c)[nms(xyxy[labels == c], scores[labels == c], iou)] for c in np.unique(labels)]
    kept = np.concatenate(kept) if kept else np.zeros(0, dtype=np.int64)
    return kept[np.argsort(-scores[kept], kind="stable")]


def centre_size_to_edges(cxcywh: np.ndarray) -> np.ndarray:
    """[N, 4] continuous xyxy edges of boxes [N, 4] (centre x, centre y, width, height)."""
    half = cxcywh[:, 2:4] / 2
    return np.concatenate([cxcywh[:, :2] - half, cxcywh[:, :2] + half], axis=1)


def overlaps_image(edges: np.ndarray, height: int, width: int) -> np.ndarray:
    """[N] bool boxes [N, 4] (continuous outer edges) that cover part of a ``height`` x ``width`` image."""
    return (edges[:, 2] > 0) & (edges[:, 3] > 0) & (edges[:, 0] < width) & (edges[:, 1] < height)


def edges_to_pixels(edges: np.ndarray, height: int, width: int) -> np.ndarray:
    """[N, 4] float32 inclusive pixel boxes, clipped to a ``height`` x ``width`` image, of boxes
    [N, 4] given by their continuous outer edges (x_min, y_min, x_max, y_max) in the same frame:
    the last pixel inside is one less than the far edge (never before the first pixel)."""
    lo = np.clip(edges[:, :2], 0, [width - 1, height - 1])
    hi = np.clip(edges[:, 2:] - 1, 0, [width - 1, height - 1])
    return np.concatenate([lo, np.maximum(hi, lo)], axis=1).astype(np.float32)


def select_detections(edges: np.ndarray, scores: np.ndarray, labels: np.ndarray, classes: tuple[int, ...] | None,
                      score_threshold: float, nms_iou: float | None, r: float, height: int,
                      width: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The detections to report, highest score first, as (xyxy [B, 4] float32 inclusive frame pixels,
    scores [B], labels [B] int64): those of the wanted classes scoring at least the threshold that
    cover part of the frame, after NMS, mapped from the letterboxed model input back to the frame.

    Args:
        edges: [N, 4] continuous xyxy edges in model-input pixels.
        scores: [N] float scores.
        labels: [N] int class ids.
        classes: class ids to keep, None for all.
        score_threshold: lowest score kept.
        nms_iou: per-class NMS overlap threshold; None when the model has already suppressed duplicates.
        r: letterbox resize factor (frame pixels * r = input pixels).
        height, width: frame size, pixels.
    """
    frame_edges = edges / r
    keep = (scores >= score_threshold) & overlaps_image(frame_edges, height, width)
    if classes is not None:
        keep &= np.isin(labels, np.asarray(classes, dtype=np.int64))
    frame_edges, scores, labels = frame_edges[keep], scores[keep], labels[keep]
    if nms_iou is None:
        kept = np.argsort(-scores, kind="stable")
    else:
        kept = nms_per_class(frame_edges, scores, labels, nms_iou)
    return edges_to_pixels(frame_edges[kept], height, width), scores[kept], labels[kept]


def boxes_on(xyxy: np.ndarray, scores: np.ndarray, labels: np.ndarray, device: torch.device) -> Boxes:
    """``Boxes`` on ``device`` from numpy xyxy [B, 4] inclusive pixels, scores [B] and labels [B]."""
    return Boxes(torch.as_tensor(np.asarray(xyxy, np.float32).reshape(-1, 4), device=device),
                 torch.as_tensor(np.asarray(scores, np.float32).reshape(-1), device=device),
                 torch.as_tensor(np.asarray(labels, np.int64).reshape(-1), device=device))
