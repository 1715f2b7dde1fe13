"""Tiny ONNX models with the real models' input/output names and shapes, whose outputs are known.

Each writer exports a small torch module with ``torch.onnx.export(..., dynamo=False, opset_version=17)``.
The exporter drops graph inputs a model never reads, so every model touches every input (at worst
as ``0 * mean(input)``). What each model computes is stated on its writer; tests derive their
expectations from those rules and from the prompts/boxes they put in, not from the code under test.
"""

import warnings
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

YOLOX_SIZE = 416
YOLOX_STRIDES = (8, 16, 32)
YOLOX_ANCHORS = sum((YOLOX_SIZE // s) ** 2 for s in YOLOX_STRIDES)  # 52^2 + 26^2 + 13^2 = 3549
YOLO_WORLD_SIZE = 640
YOLO_WORLD_ANCHORS = 8400


def export(module: nn.Module, args: tuple, path: Path, input_names: list[str], output_names: list[str],
           dynamic_axes: dict | None = None) -> Path:
    """Write ``module`` traced on ``args`` to ``path`` (ONNX opset 17) and return ``path``."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(module.eval(), args, str(path), input_names=input_names, output_names=output_names,
                          dynamic_axes=dynamic_axes, dynamo=False, opset_version=17)
    return Path(path)


def touch(*tensors: torch.Tensor) -> torch.Tensor:
    """0 times the sum of the inputs' means: a scalar 0 that keeps every input in the graph."""
    return 0.0 * sum(t.float().mean() for t in tensors)


# ---------------------------------------------------------------------------------------------- YOLOX


def yolox_anchor(stride: int, gx: int, gy: int) -> int:
    """Row of the YOLOX output of grid cell (gx, gy) at ``stride``: grids of stride 8, 16, 32 in that
    order, each row-major."""
    offset = sum((YOLOX_SIZE // s) ** 2 for s in YOLOX_STRIDES[:YOLOX_STRIDES.index(stride)])
    return offset + gy * (YOLOX_SIZE // stride) + gx


def put_yolox_box(raw: np.ndarray, edges: tuple[float, float, float, float], stride: int, objectness: float,
                  label: int, class_score: float = 1.0) -> int:
    """Write into ``raw`` [3549, 85] the anchor predicting the box with outer edges ``edges``
    (x_min, y_min, x_max, y_max) in 416-input pixels, at the cell of ``stride`` holding its centre:
    offsets (cx / s - gx, cy / s - gy), log sizes log(w / s), log(h / s). Returns the row."""
    x0, y0, x1, y1 = edges
    cx, cy, w, h = (x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0
    gx, gy = int(cx // stride), int(cy // stride)
    row = yolox_anchor(stride, gx, gy)
    assert not raw[row].any(), f"anchor {row} already holds a box"
    raw[row, :4] = (cx / stride - gx, cy / stride - gy, np.log(w / stride), np.log(h / stride))
    raw[row, 4] = objectness
    raw[row, 5 + label] = class_score
    return row


class FixedYolox(nn.Module):
    """output = raw + [objectness of the rows in ``blue_rows``] mean(images[:, 0]) / 255."""

    def __init__(self, raw: np.ndarray, blue_rows: list[int]):
        super().__init__()
        self.register_buffer("raw", torch.as_tensor(raw, dtype=torch.float32)[None])
        gain = torch.zeros_like(self.raw)
        gain[0, blue_rows, 4] = 1.0
        self.register_buffer("gain", gain)

    def forward(self, images):
        return self.raw + self.gain * (images[:, 0].mean() / 255.0)


def write_yolox(path: Path, raw: np.ndarray, blue_rows: tuple[int, ...] = ()) -> Path:
    """A "YOLOX" ``images`` [1, 3, 416, 416] -> ``output`` [1, 3549, 85] returning ``raw``, except that
    the objectness of the rows ``blue_rows`` (0 in ``raw``) is the mean of input channel 0 (blue in
    YOLOX's BGR) over 255."""
    return export(FixedYolox(raw, list(blue_rows)), (torch.zeros(1, 3, YOLOX_SIZE, YOLOX_SIZE),), path,
                  ["images"], ["output"])


# --------------------------------------------------------------------------------------------- selfie


class RedSelfie(nn.Module):
    def forward(self, x):
        return x[..., 0:1]


class CentreSelfie(nn.Module):
    def forward(self, x):
        p = torch.zeros(1, 256, 256, 1)
        p[:, 64:192, 64:192] = 1.0
        return p + touch(x)


def write_selfie_red(path: Path) -> Path:
    """A "selfie" model ``input_1:0`` [1, 256, 256, 3] -> ``activation_10`` [1, 256, 256, 1] whose
    person probability is the input's channel 0 (red, in [0, 1])."""
    return export(RedSelfie(), (torch.zeros(1, 256, 256, 3),), path, ["input_1:0"], ["activation_10"])


def write_selfie_centre(path: Path) -> Path:
    """A "selfie" model whose probability is 1 on the central square [64, 192) x [64, 192) of its
    256 x 256 input and 0 elsewhere, whatever the input."""
    return export(CentreSelfie(), (torch.zeros(1, 256, 256, 3),), path, ["input_1:0"], ["activation_10"])


# ----------------------------------------------------------------------------------------- YOLO-World


class FixedWorldWithNms(nn.Module):
    """Constant official-export outputs; the score of row ``red_row`` is mean(images[:, 0])."""

    def __init__(self, num_dets: int, boxes: np.ndarray, scores: np.ndarray, labels: np.ndarray, red_row: int):
        super().__init__()
        self.register_buffer("num_dets", torch.tensor([[num_dets]], dtype=torch.int64))
        self.register_buffer("boxes", torch.as_tensor(boxes, dtype=torch.float32)[None])
        self.register_buffer("scores", torch.as_tensor(scores, dtype=torch.float32)[None])
        self.register_buffer("labels", torch.as_tensor(labels, dtype=torch.int64)[None])
        gain = torch.zeros_like(self.scores)
        gain[0, red_row] = 1.0
        self.register_buffer("gain", gain)

    def forward(self, images):
        return self.num_dets, self.boxes + touch(images), self.scores + self.gain * images[:, 0].mean(), self.labels


class FixedWorldRaw(nn.Module):
    def __init__(self, output0: np.ndarray):
        super().__init__()
        self.register_buffer("output0", torch.as_tensor(output0, dtype=torch.float32)[None])

    def forward(self, images):
        return self.output0 + touch(images)


def write_yolo_world_nms(path: Path, num_dets: int, boxes: np.ndarray, scores: np.ndarray, labels: np.ndarray,
                         red_row: int) -> Path:
    """An official-layout "YOLO-World": ``images`` [1, 3, 640, 640] -> ``num_dets`` [1, 1] int64,
    ``boxes`` [1, 100, 4], ``scores`` [1, 100], ``labels`` [1, 100] int64, the given arrays, except that
    the score of row ``red_row`` (0 in ``scores``) is the mean of input channel 0 (red)."""
    return export(FixedWorldWithNms(num_dets, boxes, scores, labels, red_row),
                  (torch.zeros(1, 3, YOLO_WORLD_SIZE, YOLO_WORLD_SIZE),), path, ["images"],
                  ["num_dets", "boxes", "scores", "labels"])


def write_yolo_world_raw(path: Path, output0: np.ndarray) -> Path:
    """An Ultralytics-layout "YOLO-World": ``images`` [1, 3, 640, 640] -> ``output0`` [1, 4 + nc, 8400],
    the given [4 + nc, 8400] array."""
    return export(FixedWorldRaw(output0), (torch.zeros(1, 3, YOLO_WORLD_SIZE, YOLO_WORLD_SIZE),), path,
                  ["images"], ["output0"])


# ---------------------------------------------------------------------------------------------- SAM

SAM_IOU = (0.2, 0.9, 0.5)
"""iou_predictions of the tiny decoder's three masks: all inside, the prompt rule, all outside."""


class PoolingEncoder(nn.Module):
    def forward(self, x):
        pooled = F.avg_pool2d(x, 16)
        return pooled.repeat(1, 86, 1, 1)[:, :256]


class RuleDecoder(nn.Module):
    def __init__(self, radius: float):
        super().__init__()
        self.radius = radius

    def forward(self, image_embeddings, point_coords, point_labels, mask_input, has_mask_input, orig_im_size):
        height, width = orig_im_size[0].long(), orig_im_size[1].long()
        xy = point_coords[0] / (1024.0 / orig_im_size.max())
        labels = point_labels[0]
        xs = torch.arange(width, dtype=torch.float32)[None, None, :]
        ys = torch.arange(height, dtype=torch.float32)[None, :, None]
        d2 = (xs - xy[:, 0, None, None]) ** 2 + (ys - xy[:, 1, None, None]) ** 2
        foreground = (labels == 1).float()[:, None, None]
        discs = ((d2 <= self.radius ** 2).float() * foreground).amax(0)
        top_left = ((labels == 2).float()[:, None] * xy).sum(0)
        bottom_right = ((labels == 3).float()[:, None] * xy).sum(0)
        has_box = (labels == 2).float().amax()
        rect = ((xs[0] >= top_left[0] - 0.5) & (xs[0] <= bottom_right[0] + 0.5) &
                (ys[0] >= top_left[1] - 0.5) & (ys[0] <= bottom_right[1] + 0.5)).float() * has_box
        rule = (rect - discs).abs()
        zero = touch(image_embeddings, mask_input, has_mask_input)
        masks = torch.stack([torch.ones_like(rule), 2.0 * rule - 1.0, -torch.ones_like(rule)])[None] + zero
        iou = torch.tensor([SAM_IOU]) + zero
        return masks, iou, torch.zeros(1, 3, 256, 256) + zero


def write_sam_encoder(path: Path) -> Path:
    """An "encoder" ``input_image`` [1, 3, 1024, 1024] -> ``image_embeddings`` [1, 256, 64, 64]: the
    16 x 16 block means of the input, channels repeated."""
    return export(PoolingEncoder(), (torch.zeros(1, 3, 1024, 1024),), path, ["input_image"], ["image_embeddings"])


def write_sam_decoder(path: Path, radius: float = 5.0) -> Path:
    """A "decoder" with segment-anything's ONNX signature (N points, any orig_im_size) whose three
    masks, at orig_im_size (H, W), are: all inside (logit +1), the prompt rule, all outside (-1),
    with iou_predictions ``SAM_IOU``.

    The prompt rule, in frame pixels (point_coords / (1024 / max(H, W))): the rectangle spanned by the
    label-2 and label-3 points (inclusive pixels; none without a label-2 point), exclusive-or the
    union of the discs of ``radius`` pixels around the label-1 points. Labels 0 and -1 add nothing.
    """
    args = (torch.zeros(1, 256, 64, 64), torch.zeros(1, 2, 2), torch.tensor([[1.0, -1.0]]),
            torch.zeros(1, 1, 256, 256), torch.zeros(1), torch.tensor([48.0, 64.0]))
    names = ["image_embeddings", "point_coords", "point_labels", "mask_input", "has_mask_input", "orig_im_size"]
    return export(RuleDecoder(radius), args, path, names, ["masks", "iou_predictions", "low_res_masks"],
                  {"point_coords": {1: "points"}, "point_labels": {1: "points"}, "masks": {2: "height", 3: "width"}})
