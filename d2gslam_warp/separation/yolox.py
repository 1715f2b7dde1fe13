"""Box detection with a YOLOX ONNX model (COCO classes; class 0 = person).

Model signature (the standard YOLOX export, e.g. YOLOX-nano): input ``images`` f32 [1, 3, 416, 416],
BGR 0-255, the frame letterboxed at the top-left with pad value 114; output ``output`` [1, A, 85]
with A = 52^2 + 26^2 + 13^2 = 3549 anchors: one grid cell per anchor, the stride-8 grid first, each
grid in row-major order. Per anchor: (ox, oy, ow, oh), objectness, 80 class scores; objectness and
class scores are probabilities (the export ends in a sigmoid). Decoding: centre ((gx + ox) s,
(gy + oy) s) and size (exp(ow) s, exp(oh) s) in input pixels, for the cell (gx, gy) of stride s.
Each anchor takes its best class over all 80, with score objectness * class score; anchors of the
wanted classes scoring at least the threshold go through per-class NMS.
"""

from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from d2gslam_warp.separation.boxes import Boxes, boxes_on, centre_size_to_edges, select_detections
from d2gslam_warp.separation.onnx_model import frame_to_numpy, letterbox, open_onnx, wants_cuda

INPUT_SIZE = 416
STRIDES = (8, 16, 32)
PAD_VALUE = 114.0


def anchor_grid(size: int, strides: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """The anchors of a ``size`` x ``size`` input: ([A, 2] float32 cell (gx, gy), [A, 1] float32 stride),
    the grids in the order of ``strides``, each row-major."""
    cells, steps = [], []
    for stride in strides:
        n = size // stride
        gy, gx = np.mgrid[0:n, 0:n]
        cells.append(np.stack([gx.ravel(), gy.ravel()], axis=1))
        steps.append(np.full((n * n, 1), stride))
    return np.concatenate(cells).astype(np.float32), np.concatenate(steps).astype(np.float32)


def decode(raw: np.ndarray, cells: np.ndarray, strides: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Boxes, scores and labels of every anchor.

    Args:
        raw: [A, 5 + C] float32 model output (ox, oy, ow, oh, objectness, C class scores).
        cells: [A, 2] grid cell (gx, gy) of each anchor.
        strides: [A, 1] stride of each anchor, input pixels.

    Returns:
        ([A, 4] float32 continuous xyxy edges in input pixels, [A] float32 scores, [A] int64 labels).
    """
    if raw.shape[0] != cells.shape[0]:
        raise ValueError(f"YOLOX output has {raw.shape[0]} anchors, expected {cells.shape[0]}")
    centre = (cells + raw[:, 0:2]) * strides
    size = np.exp(raw[:, 2:4]) * strides
    class_scores = raw[:, 5:]
    labels = class_scores.argmax(axis=1)
    scores = raw[:, 4] * class_scores[np.arange(raw.shape[0]), labels]
    return centre_size_to_edges(np.concatenate([centre, size], axis=1)), scores, labels.astype(np.int64)


def model_input(rgb: np.ndarray) -> tuple[np.ndarray, float]:
    """([1, 3, 416, 416] float32 BGR 0-255 letterboxed input, r) of a [H, W, 3] float32 RGB [0, 1] frame."""
    square, r = letterbox(np.ascontiguousarray(rgb[:, :, ::-1]) * 255.0, INPUT_SIZE, PAD_VALUE)
    return np.ascontiguousarray(square.transpose(2, 0, 1)[None]), r


class YoloxDetector:
    """A YOLOX ONNX detector.

    Args:
        path: the ONNX file.
        key: the config key that gave ``path``, for error messages.
        classes: COCO class ids to report (default: person only).
        score_threshold: lowest objectness * class score reported.
        nms_iou: IoU above which the lower-scored of two same-class boxes is dropped.
        device: where the frames will live; "cuda" asks onnxruntime for its CUDA provider.
    """

    def __init__(self, path: str | Path | None, key: str = "separation.yolox_model", classes: tuple[int, ...] = (0,),
                 score_threshold: float = 0.3, nms_iou: float = 0.45, device: torch.device | str = "cpu"):
        self.session = open_onnx(path, key, {"images": (1, 3, INPUT_SIZE, INPUT_SIZE)}, ("output",),
                                 cuda=wants_cuda(device))
        self.classes = tuple(int(c) for c in classes)
        self.score_threshold = float(score_threshold)
        self.nms_iou = float(nms_iou)
        self.cells, self.strides = anchor_grid(INPUT_SIZE, STRIDES)

    def detect(self, rgb: Tensor) -> Boxes:
        """The boxes of the wanted classes in a frame.

        Args:
            rgb: [H, W, 3] float32 RGB in [0, 1], any device.

        Returns:
            ``Boxes`` on ``rgb.device``, pixels of the frame, highest score first.
        """
        image = frame_to_numpy(rgb)
        height, width = image.shape[:2]
        x, r = model_input(image)
        raw = self.session.run(["output"], {"images": x})[0][0]
        edges, scores, labels = decode(raw, self.cells, self.strides)
        xyxy, scores, labels = select_detections(edges, scores, labels, self.classes, self.score_threshold,
                                                 self.nms_iou, r, height, width)
        return boxes_on(xyxy, scores, labels, rgb.device)
