"""Box detection with a YOLO-World ONNX export (open vocabulary, classes fixed at export time).

Both exports take ``images`` f32 [1, 3, 640, 640], RGB / 255, here letterboxed at the top-left
with pad value 114 / 255. The layout of the outputs is read from their names:

- official export with NMS: ``num_dets`` [1, 1], ``boxes`` [1, 100, 4] xyxy edges in input pixels,
  ``scores`` [1, 100], ``labels`` [1, 100]; the first ``num_dets`` rows are the detections, already
  suppressed.
- Ultralytics-style export: ``output0`` [1, 4 + nc, 8400], per anchor (cx, cy, w, h) in input
  pixels then nc class scores (probabilities); each anchor takes its best class, then per-class NMS.

Either way detections of the wanted classes scoring at least the threshold are mapped back to
inclusive frame pixels (``d2gslam_warp.separation.boxes``).
"""

from pathlib import Path

import numpy as np
import onnxruntime
import torch
from torch import Tensor

from d2gslam_warp.errors import InputError
from d2gslam_warp.separation.boxes import Boxes, boxes_on, centre_size_to_edges, select_detections
from d2gslam_warp.separation.onnx_model import frame_to_numpy, letterbox, open_onnx, wants_cuda

INPUT_SIZE = 640
PAD_VALUE = 114.0 / 255.0
WITH_NMS = ("num_dets", "boxes", "scores", "labels")
RAW = ("output0",)


def export_layout(session: onnxruntime.InferenceSession, path: str | Path, key: str) -> tuple[str, ...]:
    """The output names of the export layout the graph has (``WITH_NMS`` or ``RAW``)."""
    names = {o.name for o in session.get_outputs()}
    for layout in (WITH_NMS, RAW):
        if names.issuperset(layout):
            return layout
    raise InputError(f"{key}: ONNX model {path} has neither the outputs {', '.join(WITH_NMS)} nor {RAW[0]} "
                     f"(its outputs: {', '.join(sorted(names)) or 'none'})")


def with_nms_detections(num_dets: np.ndarray, boxes: np.ndarray, scores: np.ndarray,
                        labels: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The first ``num_dets`` rows of the official export's outputs: ([D, 4] float xyxy edges in input
    pixels, [D] scores, [D] int64 labels).

    Args:
        num_dets: [1, 1] number of detections.
        boxes: [1, M, 4] xyxy edges, input pixels.
        scores: [1, M] scores.
        labels: [1, M] class ids.
    """
    count = int(np.clip(np.asarray(num_dets).reshape(-1)[0], 0, boxes.shape[1]))
    return (boxes[0, :count].astype(np.float64), scores[0, :count].astype(np.float64),
            labels[0, :count].astype(np.int64))


def raw_detections(output0: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every anchor of the Ultralytics-style output [1, 4 + nc, A]: ([A, 4] xyxy edges in input pixels,
    [A] best class score, [A] int64 best class)."""
    anchors = output0[0].T
    class_scores = anchors[:, 4:]
    labels = class_scores.argmax(axis=1)
    return centre_size_to_edges(anchors[:, :4]), class_scores[np.arange(anchors.shape[0]), labels], labels


def model_input(rgb: np.ndarray) -> tuple[np.ndarray, float]:
    """([1, 3, 640, 640] float32 RGB [0, 1] letterboxed input, r) of a [H, W, 3] float32 RGB [0, 1] frame."""
    square, r = letterbox(rgb, INPUT_SIZE, PAD_VALUE)
    return np.ascontiguousarray(square.transpose(2, 0, 1)[None]), r


class YoloWorldDetector:
    """A YOLO-World ONNX detector (either export layout).

    Args:
        path: the ONNX file.
        key: the config key that gave ``path``, for error messages.
        classes: class ids (indices into the export's vocabulary) to report; None for all.
        score_threshold: lowest score reported.
        nms_iou: IoU above which the lower-scored of two same-class boxes is dropped (Ultralytics
            layout; the official export has done its own NMS).
        device: where the frames will live; "cuda" asks onnxruntime for its CUDA provider.
    """

    def __init__(self, path: str | Path | None, key: str = "separation.yolo_world_model",
                 classes: tuple[int, ...] | None = None, score_threshold: float = 0.3, nms_iou: float = 0.45,
                 device: torch.device | str = "cpu"):
        self.session = open_onnx(path, key, {"images": (1, 3, INPUT_SIZE, INPUT_SIZE)}, (), cuda=wants_cuda(device))
        self.layout = export_layout(self.session, path, key)
        self.classes = None if classes is None else tuple(int(c) for c in classes)
        self.score_threshold = float(score_threshold)
        self.nms_iou = float(nms_iou)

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
        outputs = self.session.run(list(self.layout), {"images": x})
        if self.layout == WITH_NMS:
            edges, scores, labels = with_nms_detections(*outputs)
            nms_iou = None
        else:
            edges, scores, labels = raw_detections(outputs[0])
            nms_iou = self.nms_iou
        xyxy, scores, labels = select_detections(edges, scores, labels, self.classes, self.score_threshold, nms_iou,
                                                 r, height, width)
        return boxes_on(xyxy, scores, labels, rgb.device)
