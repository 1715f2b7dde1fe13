"""YOLOX: decode, per-class NMS and the letterbox inverse against boxes put into a tiny model; the
real YOLOX-nano on a TUM frame against hand-labelled boxes."""

import cv2
import numpy as np
import pytest
import tiny_onnx
import torch
from conftest import DEVICES, SHARED

from d2gslam_warp.separation.yolox import YoloxDetector, model_input

YOLOX_NANO = SHARED / "models" / "yolox_nano.onnx"
WIDTH, HEIGHT = 64, 48
R = 416 / 64  # letterbox factor of a 64x48 frame: 416 x 312 at the top-left of the 416 square
COLOUR = (0.1, 0.5, 0.9)  # RGB of the test frame
# mean of YOLOX's input channel 0 (blue, 0-255) over the square: 3/4 frame, 1/4 pad of 114, then / 255
BLUE_OBJECTNESS = (0.75 * 0.9 * 255 + 0.25 * 114) / 255

# (inclusive frame pixels, label, score, stride of the anchor that predicts it)
PERSON = ((10, 5, 29, 24), 0, 0.9, 16)
PERSON_SHIFTED = ((11, 6, 30, 25), 0, 0.6, 8)  # IoU 0.82 with PERSON: suppressed
TV_ON_PERSON = ((10, 5, 29, 24), 62, 0.8, 32)  # same place, other class: kept
TV = ((40, 20, 59, 45), 62, 0.7, 8)
FAINT = ((30, 30, 40, 40), 0, 0.2, 8)  # below the 0.3 threshold
BUS = ((10, 30, 20, 40), 5, 0.95, 8)  # class not asked for by default
BLUE = ((45, 2, 60, 12), 0, BLUE_OBJECTNESS, 8)  # objectness computed by the model from its input
PADDING_ONLY = ((10, 50, 29, 59), 0, 0.85, 16)  # below the frame, in the letterbox padding: dropped
# leaves the frame at the left and bottom: frame edges (-5, 30)-(20, 60) are clipped to (0, 30)-(19, 47)
TV_NOT_PERSON = ((2, 35, 8, 45), 62, 0.85, 8)  # best class tv, second best person
OFF_FRAME_EDGES, OFF_FRAME = (-5.0, 30.0, 20.0, 60.0), ((0, 30, 19, 47), 0, 0.5, 16)


def input_edges(pixels: tuple[int, int, int, int]) -> tuple[float, ...]:
    """Outer edges in 416-input pixels of an inclusive frame-pixel box (edges x0, y0, x1 + 1, y1 + 1 times R)."""
    x0, y0, x1, y1 = pixels
    return tuple(R * v for v in (x0, y0, x1 + 1, y1 + 1))


@pytest.fixture(scope="module")
def tiny_yolox(tmp_path_factory):
    raw = np.zeros((tiny_onnx.YOLOX_ANCHORS, 85), np.float32)
    for pixels, label, score, stride in (PERSON, PERSON_SHIFTED, TV_ON_PERSON, TV, FAINT, BUS, PADDING_ONLY):
        tiny_onnx.put_yolox_box(raw, input_edges(pixels), stride, score, label)
    tiny_onnx.put_yolox_box(raw, tuple(R * v for v in OFF_FRAME_EDGES), 16, 0.5, 0)
    blue_row = tiny_onnx.put_yolox_box(raw, input_edges(BLUE[0]), 8, 0.0, 0)
    # an anchor whose best class is the tv (0.85) with a weaker person score (0.5): a tv, never a person
    row = tiny_onnx.put_yolox_box(raw, input_edges(TV_NOT_PERSON[0]), 8, 1.0, 62, class_score=0.85)
    raw[row, 5 + 0] = 0.5
    return tiny_onnx.write_yolox(tmp_path_factory.mktemp("yolox") / "yolox.onnx", raw, (blue_row,))


@pytest.fixture(scope="module")
def empty_yolox(tmp_path_factory):
    return tiny_onnx.write_yolox(tmp_path_factory.mktemp("yolox") / "empty.onnx",
                                 np.zeros((tiny_onnx.YOLOX_ANCHORS, 85), np.float32))


def frame(device="cpu") -> torch.Tensor:
    return torch.tensor(COLOUR, dtype=torch.float32, device=device).expand(HEIGHT, WIDTH, 3).contiguous()


def assert_detections(boxes, expected):
    assert len(boxes) == len(expected)
    torch.testing.assert_close(boxes.xyxy.cpu(), torch.tensor([e[0] for e in expected], dtype=torch.float32),
                               atol=1e-3, rtol=0)
    torch.testing.assert_close(boxes.scores.cpu(), torch.tensor([e[2] for e in expected], dtype=torch.float32),
                               atol=1e-3, rtol=0)  # onnxruntime's float32 mean of the input is good to ~4e-4
    assert boxes.labels.tolist() == [e[1] for e in expected]
    assert boxes.labels.dtype == torch.int64


@pytest.mark.parametrize("device", DEVICES)
def test_decode_nms_and_letterbox_inverse(tiny_yolox, device):
    boxes = YoloxDetector(tiny_yolox, classes=(0, 62), device=device).detect(frame(device))
    assert_detections(boxes, [PERSON, TV_NOT_PERSON, TV_ON_PERSON, BLUE, TV, OFF_FRAME])
    assert boxes.xyxy.device == torch.device(device)


def test_person_only_by_default(tiny_yolox):
    assert_detections(YoloxDetector(tiny_yolox).detect(frame()), [PERSON, BLUE, OFF_FRAME])


def test_all_classes_and_threshold(tiny_yolox):
    boxes = YoloxDetector(tiny_yolox, classes=tuple(range(80)), score_threshold=0.86).detect(frame())
    assert_detections(boxes, [BUS, PERSON])


def test_input_is_bgr_255_with_pad_114():
    x, r = model_input(frame().numpy())
    assert x.shape == (1, 3, 416, 416) and x.dtype == np.float32 and r == pytest.approx(R)
    for channel, value in enumerate((0.9 * 255, 0.5 * 255, 0.1 * 255)):  # B, G, R
        np.testing.assert_allclose(x[0, channel, :312], value, rtol=1e-6)
        np.testing.assert_array_equal(x[0, channel, 312:], 114.0)


def test_tall_frame(tmp_path):
    # a 48 wide, 64 high frame: r = 6.5 again, the frame fills 312 x 416 at the left
    raw = np.zeros((tiny_onnx.YOLOX_ANCHORS, 85), np.float32)
    tiny_onnx.put_yolox_box(raw, input_edges((30, 40, 47, 63)), 16, 0.9, 0)
    tiny_onnx.put_yolox_box(raw, input_edges((50, 10, 60, 20)), 16, 0.9, 0)  # right of the frame: padding
    boxes = YoloxDetector(tiny_onnx.write_yolox(tmp_path / "tall.onnx", raw)).detect(torch.rand(64, 48, 3))
    assert_detections(boxes, [((30, 40, 47, 63), 0, 0.9)])


def test_nothing_detected(empty_yolox):
    boxes = YoloxDetector(empty_yolox).detect(frame())
    assert len(boxes) == 0 and boxes.xyxy.shape == (0, 4) and boxes.labels.dtype == torch.int64


def iou(a, b) -> float:
    lo, hi = np.maximum(a[:2], b[:2]), np.minimum(a[2:], b[2:])
    inter = np.prod(np.clip(hi - lo, 0, None))
    return float(inter / (np.prod(np.subtract(a[2:], a[:2])) + np.prod(np.subtract(b[2:], b[:2])) - inter))


# TUM fr1/xyz frame 1305031102.175304 (640x480), labelled by eye on a 20-pixel grid: a person sits behind
# the desk at the top centre (white shirt, lower body hidden by the desk and the rear monitor), the
# front monitor fills the centre right, the keyboard lies in front of it.
HAND_LABELS = {0: (230, 0, 352, 120), 62: (298, 108, 602, 292), 66: (332, 340, 585, 472)}


def real_frame(tum_clip) -> torch.Tensor:
    name = next(line.split()[1] for line in (tum_clip / "rgb.txt").read_text().splitlines()
                if line and not line.startswith("#"))
    bgr = cv2.imread(str(tum_clip / name))
    return torch.from_numpy(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)).float() / 255


@pytest.mark.skipif(not YOLOX_NANO.is_file(), reason=f"real YOLOX-nano model not found at {YOLOX_NANO}")
def test_real_yolox_on_tum_frame(tum_clip):
    # measured: person 0.88 (IoU 0.97), keyboard 0.85 (0.97), tv 0.72 (0.92), plus chair, mouse, cup, 2 books
    boxes = YoloxDetector(YOLOX_NANO, classes=tuple(range(80))).detect(real_frame(tum_clip))
    labels = boxes.labels.tolist()
    assert labels.count(0) == 1  # one person, no person box elsewhere
    for label, hand in HAND_LABELS.items():
        best = max((iou(box, hand) for box, lab in zip(boxes.xyxy.numpy(), labels) if lab == label), default=0.0)
        assert best > 0.8, f"class {label}: best IoU {best:.2f} with the hand-labelled {hand}"
    person_only = YoloxDetector(YOLOX_NANO).detect(real_frame(tum_clip))
    assert person_only.labels.tolist() == [0] and iou(person_only.xyxy[0].numpy(), HAND_LABELS[0]) > 0.8
