"""Selfie segmentation inside boxes: tiny models with a known colour rule and a known crop pattern, and
the real MediaPipe model on a TUM frame inside the boxes YOLOX finds there."""

import numpy as np
import pytest
import tiny_onnx
import torch
import torch.nn.functional as F
from conftest import DEVICES, SHARED
from test_separation_yolox import YOLOX_NANO, real_frame

from d2gslam_warp.separation.selfie import SelfieSegmenter
from d2gslam_warp.separation.yolox import YoloxDetector

SELFIE = SHARED / "models" / "selfie_segmentation.onnx"
WIDTH, HEIGHT = 64, 48


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    folder = tmp_path_factory.mktemp("selfie")
    return {"red": tiny_onnx.write_selfie_red(folder / "red.onnx"),
            "centre": tiny_onnx.write_selfie_centre(folder / "centre.onnx")}


def two_colour_frame() -> tuple[torch.Tensor, np.ndarray]:
    """A 64x48 frame, red 0.8 / blue 0.2 on a block and a disc, red 0.2 / blue 0.8 elsewhere (a model fed
    BGR, or 0-255, would see the opposite, or everything, as a person), and its [H, W] red > 0.5 map."""
    ys, xs = np.mgrid[0:HEIGHT, 0:WIDTH]
    red = ((ys >= 10) & (ys <= 35) & (xs >= 5) & (xs <= 40)) | ((xs - 50) ** 2 + (ys - 35) ** 2 <= 64)
    rgb = np.zeros((HEIGHT, WIDTH, 3), np.float32)
    rgb[..., 0] = np.where(red, 0.8, 0.2)
    rgb[..., 1] = 0.5
    rgb[..., 2] = np.where(red, 0.2, 0.8)
    return torch.from_numpy(rgb), red


def colour_edges(red: np.ndarray) -> np.ndarray:
    """[H, W] bool pixels within one pixel of a change of colour (where resampling may go either way)."""
    r = torch.from_numpy(red)[None, None].float()
    grown = F.max_pool2d(r, 3, 1, 1)
    shrunk = -F.max_pool2d(-r, 3, 1, 1)
    return (grown != shrunk)[0, 0].numpy()


def inside(boxes, height=HEIGHT, width=WIDTH) -> np.ndarray:
    ys, xs = np.mgrid[0:height, 0:width]
    hit = np.zeros((height, width), bool)
    for x0, y0, x1, y1 in boxes:
        hit |= (xs >= x0) & (xs <= x1) & (ys >= y0) & (ys <= y1)
    return hit


@pytest.mark.parametrize("device", DEVICES)
def test_colour_rule_inside_boxes_only(models, device):
    rgb, red = two_colour_frame()
    boxes = [(2, 2, 30, 20), (35, 25, 60, 45), (-5, 40, 10, 60)]  # the last one leaves the frame
    segmenter = SelfieSegmenter(models["red"], device=device)
    mask = segmenter.segment(rgb.to(device), torch.tensor(boxes, dtype=torch.float32, device=device))
    assert mask.shape == (HEIGHT, WIDTH) and mask.dtype == torch.bool and mask.device == torch.device(device)
    mask = mask.cpu().numpy()
    in_boxes = inside(boxes)
    assert not mask[~in_boxes].any()  # red outside every box stays False
    certain = in_boxes & ~colour_edges(red)
    np.testing.assert_array_equal(mask[certain], red[certain])
    assert mask[certain].sum() > 200 and (~mask[certain]).sum() > 200


def test_crop_is_the_box_grown_by_a_tenth(models):
    # the "centre" model marks the central half of its input; the crop is the box grown by 10 % a side:
    # box x 10..29 (20 px) -> crop 8..31 (24 px) -> central half 14..25; box x 40..49 -> crop 39..50 -> 42..47
    boxes = torch.tensor([[10, 10, 29, 29], [40, 20, 49, 39]], dtype=torch.float32)
    mask = SelfieSegmenter(models["centre"]).segment(torch.rand(HEIGHT, WIDTH, 3), boxes).numpy()
    expected = inside([(14, 14, 25, 25), (42, 24, 47, 35)])
    np.testing.assert_array_equal(mask, expected)


def test_no_boxes_or_boxes_off_the_frame(models):
    segmenter = SelfieSegmenter(models["red"])
    rgb, _ = two_colour_frame()
    assert not segmenter.segment(rgb, torch.zeros(0, 4)).any()
    assert not segmenter.segment(rgb, torch.tensor([[70.0, 10, 90, 20], [10, -20, 20, -5], [30, 30, 20, 40]])).any()


def box_share(mask: torch.Tensor, box: torch.Tensor) -> float:
    x0, y0, x1, y1 = box.round().long().tolist()
    return float(mask[y0:y1 + 1, x0:x1 + 1].float().mean())


@pytest.mark.skipif(not (SELFIE.is_file() and YOLOX_NANO.is_file()),
                    reason=f"real models not found at {SELFIE} and {YOLOX_NANO}")
def test_real_selfie_in_yolox_boxes(tum_clip):
    # The frame has one person behind the desk (top centre, white shirt, the lower right of their box
    # hidden by the rear monitor) and no other. Measured: person share 0.62 of their box, shirt 0.99,
    # the rear monitor inside that box 0.00; keyboard 0.000 and front monitor 0.002 of their boxes.
    # The model does mark 0.80 of the small mouse box and 0.21 of one book box as person: small
    # bright crops fool it, so those boxes are not asserted on.
    rgb = real_frame(tum_clip)
    boxes = YoloxDetector(YOLOX_NANO, classes=tuple(range(80))).detect(rgb)
    segmenter = SelfieSegmenter(SELFIE)
    by_label = {int(label): box for box, label in zip(boxes.xyxy.flip(0), boxes.labels.flip(0))}  # best kept
    person = segmenter.segment(rgb, by_label[0][None])
    assert box_share(person, by_label[0]) > 0.4
    assert person[10:51, 240:341].float().mean() > 0.9  # the shirt
    assert person[65:120, 295:352].float().mean() < 0.05  # the rear monitor in front of them
    for label in (62, 66):  # tv (front monitor), keyboard: large, plainly not people
        assert box_share(segmenter.segment(rgb, by_label[label][None]), by_label[label]) < 0.05
    union = segmenter.segment(rgb, boxes.xyxy)
    assert torch.equal(union & person, person)  # the union over all boxes holds the person's mask
