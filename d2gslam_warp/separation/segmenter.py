"""The promptable segmenters that turn prompts into object masks, behind one interface.

Three modes (``separation.segmenter``):

* ``geometric`` (default, weight-free, category-agnostic): every point prompt, and every pixel of
  the detector's regions, grows into its object over motion evidence (``refine.grow_prompts``); no
  box detector.
* ``yolox_selfie`` (offline models): YOLOX-nano boxes of movable COCO classes; a person box is
  segmented by MediaPipe selfie segmentation inside it, any other box grows from its centre with
  the geometric refiner, and so do the point prompts (neither model takes points).
* ``yolo_world_sam`` (the paper's pair, user-supplied ONNX files): YOLO-World boxes, MobileSAM
  masks from the point and box prompts together.

Box prompts are the detector's boxes that hold a pixel of a confirmed dynamic region (the same
test as for point prompts); the box detector runs only on frames with moving content. Whatever
the segmenter, its mask regions without motion evidence of their own are dropped afterwards
(``evidence.Evidence.test``, in ``motion_mask``).
"""

from dataclasses import dataclass

import torch
from torch import Tensor

from d2gslam_warp.config import SeparationConfig
from d2gslam_warp.separation.boxes import Boxes
from d2gslam_warp.separation.evidence import Evidence
from d2gslam_warp.separation.mobile_sam import MobileSam
from d2gslam_warp.separation.refine import grow_prompts
from d2gslam_warp.separation.selfie import SelfieSegmenter
from d2gslam_warp.separation.yolo_world import YoloWorldDetector
from d2gslam_warp.separation.yolox import YoloxDetector

PERSON = 0
"""COCO class id of a person (YOLOX)."""


@dataclass
class Prompts:
    """What a segmenter gets for one frame.

    Attributes:
        rgb: [H, W, 3] float32 RGB in [0, 1].
        depth: [H, W] float32 metres, 0 = none.
        points_xy: [P, 2] float point prompts (x, y), pixels.
        boxes: box prompts (may be empty).
        seeds: [H, W] bool the detector's regions (or the held mask) the prompts were confirmed by,
            the coarse regions kept, and the surfaces with evidence on more than sigma_d pixels
            (``Evidence.evident``).
        evidence: the frame's motion evidence (``evidence.py``).
    """

    rgb: Tensor
    depth: Tensor
    points_xy: Tensor
    boxes: Boxes
    seeds: Tensor
    evidence: Evidence


class GeometricSegmenter:
    """Point prompts and the detector's regions grown over motion evidence; no box detector."""

    detector = None

    def __init__(self, cfg: SeparationConfig):
        self.depth_step = cfg.depth_step
        self.evidence_share = cfg.evidence_share

    def grow(self, points_xy: Tensor, p: Prompts) -> Tensor:
        return grow_prompts(points_xy, p.seeds, p.evidence, p.depth, self.depth_step, self.evidence_share)

    def segment(self, p: Prompts) -> Tensor:
        """[H, W] bool object masks of the prompts."""
        return self.grow(p.points_xy, p)


class YoloxSelfieSegmenter(GeometricSegmenter):
    """YOLOX boxes; selfie masks in person boxes; the geometric refiner for points and other boxes."""

    def __init__(self, cfg: SeparationConfig, device: torch.device):
        super().__init__(cfg)
        self.detector = YoloxDetector(cfg.yolox_model, "separation.yolox_model", tuple(cfg.yolox_classes),
                                      cfg.box_score, device=device)
        self.selfie = SelfieSegmenter(cfg.selfie_model, "separation.selfie_model", device=device)

    def segment(self, p: Prompts) -> Tensor:
        person = p.boxes.labels == PERSON
        others = p.boxes.xyxy[~person]
        centres = torch.stack([(others[:, 0] + others[:, 2]) / 2, (others[:, 1] + others[:, 3]) / 2], dim=1)
        points = torch.cat([p.points_xy.to(centres.dtype), centres])
        return self.grow(points, p) | self.selfie.segment(p.rgb, p.boxes.xyxy[person])


class YoloWorldSamSegmenter:
    """YOLO-World boxes; MobileSAM masks from the point and box prompts."""

    def __init__(self, cfg: SeparationConfig, device: torch.device):
        classes = tuple(cfg.yolo_world_classes) or None
        self.detector = YoloWorldDetector(cfg.yolo_world_model, "separation.yolo_world_model", classes, cfg.box_score,
                                          device=device)
        self.sam = MobileSam(cfg.sam_encoder, cfg.sam_decoder, device=device)

    def segment(self, p: Prompts) -> Tensor:
        return self.sam.segment(p.rgb, p.points_xy, p.boxes.xyxy)


Segmenter = GeometricSegmenter | YoloxSelfieSegmenter | YoloWorldSamSegmenter


def make_segmenter(cfg: SeparationConfig, device: torch.device | str) -> Segmenter:
    """The segmenter ``cfg.segmenter`` names, its model files opened and checked.

    Raises:
        InputError: a model file of the chosen mode is not set, missing or not the expected model.
    """
    device = torch.device(device)
    if cfg.segmenter == "yolox_selfie":
        return YoloxSelfieSegmenter(cfg, device)
    if cfg.segmenter == "yolo_world_sam":
        return YoloWorldSamSegmenter(cfg, device)
    return GeometricSegmenter(cfg)
