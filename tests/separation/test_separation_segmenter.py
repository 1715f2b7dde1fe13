"""The segmenter modes behind one interface: the factory, its model-file errors, and how the
YOLOX + selfie mode combines person masks with the geometric refiner."""

import numpy as np
import pytest
import tiny_onnx
import torch

from d2gslam_warp.config import SeparationConfig
from d2gslam_warp.errors import InputError
from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.separation.boxes import Boxes
from d2gslam_warp.separation.evidence import Ghosts, motion_evidence
from d2gslam_warp.separation.refine import grow_prompts
from d2gslam_warp.separation.segmenter import GeometricSegmenter, Prompts, YoloxSelfieSegmenter, make_segmenter
from d2gslam_warp.separation.surfaces import surface_segments


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    folder = tmp_path_factory.mktemp("segmenter")
    raw = np.zeros((3549, 85), np.float32)
    return {"yolox": tiny_onnx.write_yolox(folder / "yolox.onnx", raw),
            "selfie": tiny_onnx.write_selfie_red(folder / "selfie.onnx")}


def test_the_default_is_the_geometric_refiner():
    assert isinstance(make_segmenter(SeparationConfig(), "cpu"), GeometricSegmenter)
    assert make_segmenter(SeparationConfig(), "cpu").detector is None


def test_a_model_file_not_set_or_missing_names_its_key(tmp_path, models):
    with pytest.raises(InputError, match="separation.yolox_model"):
        make_segmenter(SeparationConfig(segmenter="yolox_selfie", selfie_model=str(models["selfie"])), "cpu")
    missing = tmp_path / "nowhere.onnx"
    with pytest.raises(InputError, match="separation.selfie_model") as info:
        make_segmenter(SeparationConfig(segmenter="yolox_selfie", yolox_model=str(models["yolox"]),
                                        selfie_model=str(missing)), "cpu")
    assert str(missing) in str(info.value)
    with pytest.raises(InputError, match="separation.yolo_world_model"):
        make_segmenter(SeparationConfig(segmenter="yolo_world_sam"), "cpu")


def test_yolox_selfie_masks_people_by_colour_and_grows_other_boxes(models):
    """48x64: a wall at 3 m; a "person" block (rows 5..30, columns 4..25) at 1.5 m of which the
    left part (columns 4..14) is red (the tiny selfie model's person rule); a ball block (rows
    20..40, columns 40..55) at 2 m. Box prompts: the person's box (label 0) and the ball's (label
    32), no point prompt. Expected: the red pixels in the person's box, and the ball's segment
    grown from its box centre."""
    cfg = SeparationConfig(segmenter="yolox_selfie", yolox_model=str(models["yolox"]),
                           selfie_model=str(models["selfie"]))
    segmenter = make_segmenter(cfg, "cpu")
    assert isinstance(segmenter, YoloxSelfieSegmenter)
    depth = torch.full((48, 64), 3.0)
    depth[5:31, 4:26] = 1.5
    depth[20:41, 40:56] = 2.0
    rgb = torch.full((48, 64, 3), 0.2)
    rgb[5:31, 4:15, 0] = 0.9
    static = torch.full((48, 64), 3.0)
    k = Intrinsics(50.0, 50.0, 31.5, 23.5, 64, 48)
    evidence = motion_evidence(depth, static, 0.05, 0.025, 1, Ghosts.none(depth), [], surface_segments(depth, k, cfg))
    boxes = Boxes(torch.tensor([[4.0, 5.0, 25.0, 30.0], [40.0, 20.0, 55.0, 40.0]]), torch.tensor([0.9, 0.8]),
                  torch.tensor([0, 32]))
    no_seeds = torch.zeros_like(depth, dtype=torch.bool)
    mask = segmenter.segment(Prompts(rgb, depth, torch.zeros((0, 2)), boxes, no_seeds, evidence))
    red = torch.zeros(48, 64, dtype=torch.bool)
    red[5:31, 4:15] = True
    ball = torch.zeros(48, 64, dtype=torch.bool)
    ball[20:41, 40:56] = True
    assert torch.equal(mask, red | ball)
    geometric_only = grow_prompts(torch.tensor([[47.5, 30.0]]), no_seeds, evidence, depth, cfg.depth_step,
                                  cfg.evidence_share)
    assert torch.equal(geometric_only, ball)
