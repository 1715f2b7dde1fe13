"""Person masks inside detector boxes with the MediaPipe selfie segmentation ONNX model.

Model signature: input ``input_1:0`` f32 [1, 256, 256, 3] RGB in [0, 1]; output ``activation_10``
[1, 256, 256, 1] person probability (the export ends in a sigmoid). The model is trained on
upper-body views filling the picture, so it is run on each box's crop (the box grown by 10 % of its
size on each side for context, clipped to the frame) rather than on the whole frame; the
probability is resized back to the crop, thresholded, and kept only inside the box itself. Boxes
are inclusive pixel boxes (x_min, y_min, x_max, y_max), as ``d2gslam_warp.separation.boxes`` states.
"""

import math
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import Tensor

from d2gslam_warp.separation.onnx_model import frame_to_numpy, open_onnx, wants_cuda

INPUT_NAME = "input_1:0"
OUTPUT_NAME = "activation_10"
INPUT_SIZE = 256
CONTEXT = 0.1


def pixel_box(box: np.ndarray, height: int, width: int) -> tuple[int, int, int, int] | None:
    """Integer inclusive (x0, y0, x1, y1) of a box [4] (pixel xyxy) rounded and clipped to the image,
    None when nothing of it is left."""
    x0, y0 = max(0, round(float(box[0]))), max(0, round(float(box[1])))
    x1, y1 = min(width - 1, round(float(box[2]))), min(height - 1, round(float(box[3])))
    return (x0, y0, x1, y1) if x1 >= x0 and y1 >= y0 else None


def context_box(box: tuple[int, int, int, int], height: int, width: int, share: float) -> tuple[int, int, int, int]:
    """The inclusive pixel ``box`` grown by ``share`` of its width (height) on the left and right
    (top and bottom), rounded outwards and clipped to the image."""
    x0, y0, x1, y1 = box
    grow_x, grow_y = share * (x1 - x0 + 1), share * (y1 - y0 + 1)
    return (max(0, math.floor(x0 - grow_x)), max(0, math.floor(y0 - grow_y)),
            min(width - 1, math.ceil(x1 + grow_x)), min(height - 1, math.ceil(y1 + grow_y)))


class SelfieSegmenter:
    """Person masks inside boxes.

    Args:
        path: the ONNX file.
        key: the config key that gave ``path``, for error messages.
        threshold: a pixel is a person where the probability is above this.
        device: where the frames will live; "cuda" asks onnxruntime for its CUDA provider.
    """

    def __init__(self, path: str | Path | None, key: str = "separation.selfie_model", threshold: float = 0.5,
                 device: torch.device | str = "cpu"):
        self.session = open_onnx(path, key, {INPUT_NAME: (1, INPUT_SIZE, INPUT_SIZE, 3)}, (OUTPUT_NAME,),
                                 cuda=wants_cuda(device))
        self.threshold = float(threshold)

    def probability(self, crop: np.ndarray) -> np.ndarray:
        """[h, w] float32 person probability of a [h, w, 3] float32 RGB [0, 1] crop."""
        height, width = crop.shape[:2]
        x = cv2.resize(crop, (INPUT_SIZE, INPUT_SIZE), interpolation=cv2.INTER_LINEAR)[None]
        p = self.session.run([OUTPUT_NAME], {INPUT_NAME: np.ascontiguousarray(x, dtype=np.float32)})[0][0, :, :, 0]
        return cv2.resize(p, (width, height), interpolation=cv2.INTER_LINEAR).reshape(height, width)

    def segment(self, rgb: Tensor, boxes: Tensor) -> Tensor:
        """The union of the person masks inside each box.

        Args:
            rgb: [H, W, 3] float32 RGB in [0, 1], any device.
            boxes: [B, 4] (x_min, y_min, x_max, y_max) inclusive pixels; parts off the image are ignored.

        Returns:
            [H, W] bool on ``rgb.device``, True where a box holds a person; all False without boxes.
        """
        image = frame_to_numpy(rgb)
        height, width = image.shape[:2]
        mask = np.zeros((height, width), dtype=bool)
        for box in boxes.detach().to("cpu", torch.float64).reshape(-1, 4).numpy():
            inner = pixel_box(box, height, width)
            if inner is None:
                continue
            cx0, cy0, cx1, cy1 = context_box(inner, height, width, CONTEXT)
            person = self.probability(image[cy0:cy1 + 1, cx0:cx1 + 1]) > self.threshold
            x0, y0, x1, y1 = inner
            mask[y0:y1 + 1, x0:x1 + 1] |= person[y0 - cy0:y1 - cy0 + 1, x0 - cx0:x1 - cx0 + 1]
        return torch.from_numpy(mask).to(rgb.device)
