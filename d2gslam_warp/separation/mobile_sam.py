"""Promptable masks with a MobileSAM (or SAM) ONNX encoder/decoder pair.

Encoder (common community export): ``input_image`` f32 [1, 3, 1024, 1024], the frame resized so its
long side is 1024 (aspect kept, bilinear), ImageNet-normalised on 0-255 RGB and zero-padded at the
bottom-right -> ``image_embeddings`` [1, 256, 64, 64].

Decoder (segment-anything's ONNX export): ``image_embeddings``; ``point_coords`` f32 [1, N, 2] in the
resized frame (frame pixels times 1024 / max(H, W)); ``point_labels`` f32 [1, N] (1 foreground,
0 background, 2 and 3 a box's top-left and bottom-right corners, -1 padding); ``mask_input`` f32
[1, 1, 256, 256] and ``has_mask_input`` f32 [1] (no previous mask: zeros); ``orig_im_size`` f32 [2]
(H, W) -> ``masks`` [1, K, H, W] logits (> 0 inside), ``iou_predictions`` [1, K], ``low_res_masks``.

Prompts: points are (x, y) frame pixels (pixel centres at integers); boxes are inclusive pixel boxes
(x_min, y_min, x_max, y_max) whose corner pixels are given to the decoder as its two corner points.
Each box makes one decoder call with its corners and the points that lie inside it (as foreground);
each point inside no box makes one call on its own, with a padding point, as SAM does without a box.
Every call keeps its mask of highest predicted IoU; the result is the union.
"""

from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from d2gslam_warp.separation.onnx_model import frame_to_numpy, letterbox, open_onnx, wants_cuda

ENCODER_SIZE = 1024
EMBEDDING_SHAPE = (1, 256, 64, 64)
LOW_RES_SIZE = 256
PIXEL_MEAN = np.array([123.675, 116.28, 103.53], dtype=np.float32)
PIXEL_STD = np.array([58.395, 57.12, 57.375], dtype=np.float32)
FOREGROUND, BOX_TOP_LEFT, BOX_BOTTOM_RIGHT, PADDING = 1.0, 2.0, 3.0, -1.0


def encoder_input(rgb: np.ndarray) -> np.ndarray:
    """[1, 3, 1024, 1024] float32 encoder input of a [H, W, 3] RGB [0, 1] frame: resized to a long
    side of 1024, normalised ((255 rgb - mean) / std), zero at the bottom-right padding."""
    normalised = (rgb * 255.0 - PIXEL_MEAN) / PIXEL_STD
    square, _ = letterbox(np.ascontiguousarray(normalised, dtype=np.float32), ENCODER_SIZE, 0.0)
    return np.ascontiguousarray(square.transpose(2, 0, 1)[None])


def points_in_box(points_xy: np.ndarray, box: np.ndarray) -> np.ndarray:
    """[P] bool points [P, 2] (x, y) inside the inclusive box [4] (x_min, y_min, x_max, y_max)."""
    return ((points_xy[:, 0] >= box[0]) & (points_xy[:, 0] <= box[2]) &
            (points_xy[:, 1] >= box[1]) & (points_xy[:, 1] <= box[3]))


def prompt_sets(points_xy: np.ndarray, boxes: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """The decoder calls of a prompt set, as (coords [N, 2] frame pixels, labels [N]) per call.

    Args:
        points_xy: [P, 2] foreground points (x, y), frame pixels.
        boxes: [B, 4] inclusive boxes, frame pixels.
    """
    calls = []
    covered = np.zeros(points_xy.shape[0], dtype=bool)
    for box in boxes:
        inside = points_in_box(points_xy, box)
        covered |= inside
        coords = np.concatenate([points_xy[inside], box.reshape(2, 2)])
        labels = np.concatenate([np.full(int(inside.sum()), FOREGROUND), [BOX_TOP_LEFT, BOX_BOTTOM_RIGHT]])
        calls.append((coords, labels))
    for point in points_xy[~covered]:
        calls.append((np.stack([point, np.zeros(2)]), np.array([FOREGROUND, PADDING])))
    return calls


class MobileSam:
    """MobileSAM masks from point and box prompts.

    Args:
        encoder_path, decoder_path: the ONNX files.
        encoder_key, decoder_key: the config keys that gave them, for error messages.
        device: where the frames will live; "cuda" asks onnxruntime for its CUDA provider.
    """

    def __init__(self, encoder_path: str | Path | None, decoder_path: str | Path | None,
                 encoder_key: str = "separation.sam_encoder", decoder_key: str = "separation.sam_decoder",
                 device: torch.device | str = "cpu"):
        cuda = wants_cuda(device)
        self.encoder = open_onnx(encoder_path, encoder_key, {"input_image": (1, 3, ENCODER_SIZE, ENCODER_SIZE)},
                                 ("image_embeddings",), cuda=cuda)
        self.decoder = open_onnx(decoder_path, decoder_key, {
            "image_embeddings": EMBEDDING_SHAPE,
            "point_coords": (1, -1, 2),
            "point_labels": (1, -1),
            "mask_input": (1, 1, LOW_RES_SIZE, LOW_RES_SIZE),
            "has_mask_input": (1,),
            "orig_im_size": (2,),
        }, ("masks", "iou_predictions"), cuda=cuda)

    def embed(self, rgb: np.ndarray) -> np.ndarray:
        """[1, 256, 64, 64] float32 image embeddings of a [H, W, 3] RGB [0, 1] frame."""
        return self.encoder.run(["image_embeddings"], {"input_image": encoder_input(rgb)})[0]

    def best_mask(self, embeddings: np.ndarray, coords: np.ndarray, labels: np.ndarray, height: int,
                  width: int) -> np.ndarray:
        """[H, W] bool mask of highest predicted IoU for one prompt set.

        Args:
            embeddings: [1, 256, 64, 64] encoder output.
            coords: [N, 2] prompt points (x, y), frame pixels.
            labels: [N] SAM point labels.
            height, width: frame size, pixels.
        """
        scale = ENCODER_SIZE / max(height, width)
        masks, iou = self.decoder.run(["masks", "iou_predictions"], {
            "image_embeddings": embeddings,
            "point_coords": (coords * scale).astype(np.float32)[None],
            "point_labels": labels.astype(np.float32)[None],
            "mask_input": np.zeros((1, 1, LOW_RES_SIZE, LOW_RES_SIZE), dtype=np.float32),
            "has_mask_input": np.zeros(1, dtype=np.float32),
            "orig_im_size": np.array([height, width], dtype=np.float32),
        })
        return masks[0, int(np.argmax(iou[0]))] > 0

    def segment(self, rgb: Tensor, points_xy: Tensor, boxes: Tensor) -> Tensor:
        """The union of the masks of every prompt.

        Args:
            rgb: [H, W, 3] float32 RGB in [0, 1], any device.
            points_xy: [P, 2] foreground points (x, y), frame pixels (pixel centres at integers).
            boxes: [B, 4] (x_min, y_min, x_max, y_max) inclusive pixel boxes.

        Returns:
            [H, W] bool on ``rgb.device``; all False, with no model run, when there is no prompt.
        """
        image = frame_to_numpy(rgb)
        height, width = image.shape[:2]
        mask = np.zeros((height, width), dtype=bool)
        points = points_xy.detach().to("cpu", torch.float64).reshape(-1, 2).numpy()
        box_array = boxes.detach().to("cpu", torch.float64).reshape(-1, 4).numpy()
        calls = prompt_sets(points, box_array)
        if calls:
            embeddings = self.embed(image)
            for coords, labels in calls:
                mask |= self.best_mask(embeddings, coords, labels, height, width)
        return torch.from_numpy(mask).to(rgb.device)
