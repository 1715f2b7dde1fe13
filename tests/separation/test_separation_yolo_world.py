"""YOLO-World: both export layouts against the boxes put into tiny models; the layout is read from the
output names."""

import numpy as np
import pytest
import tiny_onnx
import torch
from conftest import DEVICES

from d2gslam_warp.errors import InputError
from d2gslam_warp.separation.yolo_world import YoloWorldDetector, model_input

WIDTH, HEIGHT = 64, 48
R = 640 / 64  # the 64x48 frame fills 640 x 480 at the top-left of the 640 square
COLOUR = (0.9, 0.5, 0.1)  # RGB of the test frame
# mean of input channel 0 (red, [0, 1]) over the square: 3/4 frame, 1/4 pad of 114 / 255
RED_SCORE = 0.75 * 0.9 + 0.25 * 114 / 255


def input_edges(pixels) -> list[float]:
    """Outer edges in 640-input pixels of an inclusive frame-pixel box."""
    x0, y0, x1, y1 = pixels
    return [R * v for v in (x0, y0, x1 + 1, y1 + 1)]


def frame(device="cpu") -> torch.Tensor:
    return torch.tensor(COLOUR, dtype=torch.float32, device=device).expand(HEIGHT, WIDTH, 3).contiguous()


def assert_detections(boxes, expected):
    """``expected``: (inclusive frame pixels, label, score) in the order reported."""
    assert len(boxes) == len(expected)
    torch.testing.assert_close(boxes.xyxy.cpu(), torch.tensor([e[0] for e in expected], dtype=torch.float32),
                               atol=1e-3, rtol=0)
    torch.testing.assert_close(boxes.scores.cpu(), torch.tensor([e[2] for e in expected], dtype=torch.float32),
                               atol=1e-3, rtol=0)  # onnxruntime's float32 mean of the input is good to ~4e-4
    assert boxes.labels.tolist() == [e[1] for e in expected] and boxes.labels.dtype == torch.int64


# official layout rows: (inclusive frame pixels or raw input edges, label, score); rows past num_dets are junk
PERSON = ((10, 5, 29, 24), 0, 0.9)
RED = ((40, 20, 59, 45), 2, None)  # score computed by the model: RED_SCORE
FAINT = ((30, 30, 40, 40), 1, 0.2)
CLIPPED = ((0, 30, 19, 47), 2, 0.6)  # from input edges (-50, 300)-(200, 600): leaves the frame
IN_PADDING = ((10, 50, 29, 59), 0, 0.95)  # below the frame: dropped
NUM_DETS = 5


@pytest.fixture(scope="module")
def with_nms(tmp_path_factory):
    boxes, scores, labels = np.zeros((100, 4)), np.zeros(100), np.zeros(100)
    rows = [(input_edges(PERSON[0]), 0, 0.9), (input_edges(RED[0]), 2, 0.0), (input_edges(FAINT[0]), 1, 0.2),
            ([-50, 300, 200, 600], 2, 0.6), (input_edges(IN_PADDING[0]), 0, 0.95),
            (input_edges((0, 0, 63, 47)), 0, 0.99)]  # row 5: past num_dets
    for i, (edges, label, score) in enumerate(rows):
        boxes[i], labels[i], scores[i] = edges, label, score
    return tiny_onnx.write_yolo_world_nms(tmp_path_factory.mktemp("world") / "nms.onnx", NUM_DETS, boxes, scores,
                                          labels, red_row=1)


@pytest.mark.parametrize("device", DEVICES)
def test_official_layout(with_nms, device):
    detector = YoloWorldDetector(with_nms, device=device)
    assert detector.layout == ("num_dets", "boxes", "scores", "labels")
    boxes = detector.detect(frame(device))
    assert_detections(boxes, [PERSON, (RED[0], 2, RED_SCORE), CLIPPED])
    assert boxes.xyxy.device == torch.device(device)


def test_official_layout_classes(with_nms):
    assert_detections(YoloWorldDetector(with_nms, classes=(0,)).detect(frame()), [PERSON])
    assert_detections(YoloWorldDetector(with_nms, classes=(1, 2), score_threshold=0.1).detect(frame()),
                      [(RED[0], 2, RED_SCORE), CLIPPED, FAINT])


def raw_output(anchors: list[tuple[list[float], list[float]]], classes: int) -> np.ndarray:
    """[4 + nc, 8400] Ultralytics output with the given (cx, cy, w, h input pixels, class scores) anchors."""
    out = np.zeros((4 + classes, tiny_onnx.YOLO_WORLD_ANCHORS), np.float32)
    for i, (cxcywh, scores) in enumerate(anchors):
        out[:4, 100 * i + 7] = cxcywh
        out[4:, 100 * i + 7] = scores
    return out


def cxcywh(pixels) -> list[float]:
    x0, y0, x1, y1 = input_edges(pixels)
    return [(x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0]


@pytest.fixture(scope="module")
def ultralytics(tmp_path_factory):
    anchors = [
        (cxcywh((10, 5, 29, 24)), [0.9, 0.1, 0.0]),  # person
        (cxcywh((11, 6, 30, 25)), [0.6, 0.0, 0.0]),  # shifted person, IoU 0.82: suppressed
        (cxcywh((10, 5, 29, 24)), [0.3, 0.8, 0.0]),  # same place, best class 1: kept
        (cxcywh((40, 20, 59, 45)), [0.0, 0.0, 0.7]),
        (cxcywh((30, 30, 40, 40)), [0.2, 0.0, 0.1]),  # below the threshold
        (cxcywh((10, 50, 29, 59)), [0.95, 0.0, 0.0]),  # in the padding below the frame
    ]
    return tiny_onnx.write_yolo_world_raw(tmp_path_factory.mktemp("world") / "raw.onnx", raw_output(anchors, 3))


def test_ultralytics_layout(ultralytics):
    detector = YoloWorldDetector(ultralytics)
    assert detector.layout == ("output0",)
    assert_detections(detector.detect(frame()),
                      [((10, 5, 29, 24), 0, 0.9), ((10, 5, 29, 24), 1, 0.8), ((40, 20, 59, 45), 2, 0.7)])
    assert_detections(YoloWorldDetector(ultralytics, classes=(1,)).detect(frame()), [((10, 5, 29, 24), 1, 0.8)])


def test_input_is_rgb_01_with_pad():
    x, r = model_input(frame().numpy())
    assert x.shape == (1, 3, 640, 640) and x.dtype == np.float32 and r == pytest.approx(R)
    for channel, value in enumerate(COLOUR):
        np.testing.assert_allclose(x[0, channel, :480], value, rtol=1e-6)
        np.testing.assert_allclose(x[0, channel, 480:], 114 / 255, rtol=1e-6)


def test_unknown_layout(tmp_path):
    path = tiny_onnx.export(tiny_onnx.FixedWorldRaw(np.zeros((7, 8400))), (torch.zeros(1, 3, 640, 640),),
                            tmp_path / "odd.onnx", ["images"], ["detections"])
    with pytest.raises(InputError) as info:
        YoloWorldDetector(path)
    assert "separation.yolo_world_model" in str(info.value) and str(path) in str(info.value)
    assert "output0" in str(info.value) and "detections" in str(info.value)
