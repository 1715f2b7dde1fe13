"""MobileSAM: prompts grouped per box, coordinates scaled to the 1024 frame, the best-IoU mask of each
call, against a tiny decoder whose masks follow a known rule of the prompts (tiny_onnx.write_sam_decoder)."""

import numpy as np
import pytest
import tiny_onnx
import torch
from conftest import DEVICES

from d2gslam_warp.separation.mobile_sam import MobileSam, encoder_input

WIDTH, HEIGHT = 64, 48
SCALE = 1024 / 64  # frame pixels -> the decoder's 1024-long-side frame
RADIUS = 5.0


@pytest.fixture(scope="module")
def model_paths(tmp_path_factory):
    folder = tmp_path_factory.mktemp("sam")
    return tiny_onnx.write_sam_encoder(folder / "encoder.onnx"), tiny_onnx.write_sam_decoder(folder / "decoder.onnx",
                                                                                             RADIUS)


class Recorder:
    """Wraps an onnxruntime session and keeps the feeds of every run."""

    def __init__(self, session):
        self.session, self.feeds = session, []

    def run(self, names, feed):
        self.feeds.append({k: np.array(v) for k, v in feed.items()})
        return self.session.run(names, feed)


@pytest.fixture
def sam(model_paths):
    model = MobileSam(*model_paths)
    model.encoder, model.decoder = Recorder(model.encoder), Recorder(model.decoder)
    return model


def disc(x: float, y: float) -> np.ndarray:
    ys, xs = np.mgrid[0:HEIGHT, 0:WIDTH]
    return (xs - x) ** 2 + (ys - y) ** 2 <= RADIUS ** 2


def rect(x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
    ys, xs = np.mgrid[0:HEIGHT, 0:WIDTH]
    return (xs >= x0) & (xs <= x1) & (ys >= y0) & (ys <= y1)


def segment(sam, points, boxes, device="cpu") -> np.ndarray:
    mask = sam.segment(torch.rand(HEIGHT, WIDTH, 3, device=device),
                       torch.tensor(points, dtype=torch.float32, device=device).reshape(-1, 2),
                       torch.tensor(boxes, dtype=torch.float32, device=device).reshape(-1, 4))
    assert mask.shape == (HEIGHT, WIDTH) and mask.dtype == torch.bool and mask.device == torch.device(device)
    return mask.cpu().numpy()


def test_no_prompt_runs_nothing(sam):
    assert not segment(sam, [], []).any()
    assert sam.encoder.feeds == [] and sam.decoder.feeds == []


@pytest.mark.parametrize("device", DEVICES)
def test_points_alone(sam, device):
    mask = segment(sam, [[12, 20], [50, 30]], [], device)
    np.testing.assert_array_equal(mask, disc(12, 20) | disc(50, 30))
    assert len(sam.encoder.feeds) == 1 and len(sam.decoder.feeds) == 2
    first = sam.decoder.feeds[0]
    # the point scaled by 1024 / max(H, W), then SAM's padding point (0, 0) labelled -1
    np.testing.assert_allclose(first["point_coords"], [[[12 * SCALE, 20 * SCALE], [0, 0]]])
    np.testing.assert_array_equal(first["point_labels"], [[1, -1]])
    np.testing.assert_array_equal(first["orig_im_size"], [HEIGHT, WIDTH])
    np.testing.assert_array_equal(first["has_mask_input"], [0])
    assert first["mask_input"].shape == (1, 1, 256, 256) and not first["mask_input"].any()
    assert first["image_embeddings"].shape == (1, 256, 64, 64)


def test_boxes_take_the_points_inside_them(sam):
    boxes = [[5, 5, 30, 40], [40, 10, 60, 25]]
    points = [[20, 30], [50, 40]]  # the first lies in box 0, the second in no box
    mask = segment(sam, points, boxes)
    # the decoder rule per call: box rectangle XOR discs of its foreground points; a point alone: its disc
    expected = (rect(5, 5, 30, 40) ^ disc(20, 30)) | rect(40, 10, 60, 25) | disc(50, 40)
    np.testing.assert_array_equal(mask, expected)
    assert len(sam.encoder.feeds) == 1 and len(sam.decoder.feeds) == 3
    box_call = sam.decoder.feeds[0]
    assert sorted(box_call["point_labels"][0].tolist()) == [1, 2, 3]
    coords = {label: tuple(xy) for label, xy in zip(box_call["point_labels"][0], box_call["point_coords"][0] / SCALE)}
    assert coords == {1: (20, 30), 2: (5, 5), 3: (30, 40)}


def test_point_in_two_boxes_prompts_both(sam):
    boxes = [[5, 5, 30, 40], [25, 10, 60, 45]]
    mask = segment(sam, [[28, 20]], boxes)
    expected = (rect(5, 5, 30, 40) ^ disc(28, 20)) | (rect(25, 10, 60, 45) ^ disc(28, 20))
    np.testing.assert_array_equal(mask, expected)
    assert len(sam.decoder.feeds) == 2


def test_encoder_input_resize_normalise_pad():
    colour = np.array([0.2, 0.4, 0.6], np.float32)
    mean, std = np.array([123.675, 116.28, 103.53]), np.array([58.395, 57.12, 57.375])
    wide = encoder_input(np.broadcast_to(colour, (48, 64, 3)).copy())  # long side 64 -> 1024 x 768
    tall = encoder_input(np.broadcast_to(colour, (64, 48, 3)).copy())  # 768 wide, 1024 high
    assert wide.shape == tall.shape == (1, 3, 1024, 1024) and wide.dtype == np.float32
    for c in range(3):
        value = (colour[c] * 255 - mean[c]) / std[c]
        np.testing.assert_allclose(wide[0, c, :768], value, rtol=1e-5)
        np.testing.assert_allclose(tall[0, c, :, :768], value, rtol=1e-5)
    assert not wide[0, :, 768:].any() and not tall[0, :, :, 768:].any()
