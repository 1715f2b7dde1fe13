"""The separation stage's reference frame: a slow mover, too slow for two-frame geometry, is found
against a frame further back; the reference survives a checkpoint and is cut into surfaces once."""

import torch

from d2gslam_warp.config import SeparationConfig
from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.observation import Observation
from d2gslam_warp.render.types import RenderOutput
from d2gslam_warp.separation import stage as stage_module
from d2gslam_warp.separation.stage import SeparationStage
from d2gslam_warp.separation.surfaces import surface_segments
from d2gslam_warp.timing import Clock

K = Intrinsics(fx=50.0, fy=50.0, cx=31.5, cy=23.5, width=64, height=48)
WALL = torch.full((48, 64), 3.0)


def frame(index: int) -> Observation:
    """A box at 1.5 m (rows 10..24, 20 columns) before the wall, one column further right per frame."""
    depth = WALL.clone()
    depth[10:25, 10 + index:30 + index] = 1.5
    return Observation(index, index / 30, torch.zeros(48, 64, 3), depth, K)


def detections(cfg: SeparationConfig, frames: range, stage: SeparationStage | None = None) -> list[bool]:
    """Whether the detector fired on each of ``frames`` (a static camera at the origin; the map holds
    the wall only); the first of them starts the stage unless one is given."""
    eye = torch.eye(4)
    render = RenderOutput(torch.zeros(48, 64, 3), WALL.clone(), torch.ones_like(WALL))
    clock = Clock(torch.device("cpu"), synchronise=False)
    fired = []
    if stage is None:
        stage = SeparationStage(cfg, torch.device("cpu"))
        stage.start(frame(frames[0]), eye)
        frames = frames[1:]
    for i in frames:
        mask = stage.mask(frame(i), eye, eye, lambda: render, clock)
        stage.accept(frame(i), eye, mask, False, clock)
        fired.append(mask.detected)
    return fired


def test_a_slow_mover_is_detected_against_the_reference_frame():
    """sigma_d 30 px at 64x48: one frame's shift leaves strips of 15 px, below it, so with the
    previous frame only the detector never fires; against the reference (the first frame until
    there are two kept, 3 frames apart) it fires from the third frame on, where the box has moved
    3 columns (45 px)."""
    sigma = dict(min_area=3000.0, hold_frames=0)
    assert not any(detections(SeparationConfig(baseline_frames=0, **sigma), range(12)))
    fired = detections(SeparationConfig(baseline_frames=3, **sigma), range(12))
    assert fired == [False, False] + [True] * 9


def test_the_reference_frames_survive_a_checkpoint():
    cfg = SeparationConfig(baseline_frames=3, min_area=3000.0, hold_frames=0)
    stage = SeparationStage(cfg, torch.device("cpu"))
    stage.start(frame(0), torch.eye(4))
    detections(cfg, range(1, 7), stage)
    resumed = SeparationStage(cfg, torch.device("cpu"))
    resumed.load_state_dict(stage.state_dict())
    assert detections(cfg, range(7, 12), resumed) == detections(cfg, range(7, 12), stage) == [True] * 5


def test_each_frame_is_cut_into_surfaces_once(monkeypatch):
    """The frames kept as references are 0, 3, 6 and 9 (baseline 3); frames 2..6 are compared with
    frame 0, 7..9 with frame 3, 10 and 11 with frame 6. The detector fires on frames 3..11, each
    cutting its own surfaces and looking for gone surfaces of its reference: frame 0 is cut when
    frame 3 first needs it, every frame from 3 on once for its own mask, and frames 3 and 6 are not
    cut again as references; the detections are those of the stage without the count."""
    cut = []

    def counted(depth, intrinsics, cfg):
        cut.append(int((depth[10] < 2.0).nonzero()[0]) - 10)
        return surface_segments(depth, intrinsics, cfg)

    cfg = SeparationConfig(baseline_frames=3, min_area=3000.0, hold_frames=0)
    expected = detections(cfg, range(12))
    monkeypatch.setattr(stage_module, "surface_segments", counted)
    assert detections(cfg, range(12)) == expected == [False, False] + [True] * 9
    assert cut == [0, *range(3, 12)]
