"""The whole mask generation on exact inputs: true relative poses and a perfect static map."""

import cv2
import numpy as np
import pytest
import torch
from conftest import DEVICES

from d2gslam_warp.config import SeparationConfig
from d2gslam_warp.data.tum import open_tum_sequence
from d2gslam_warp.eval.masks import mask_scores
from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.observation import Observation
from d2gslam_warp.render.types import RenderOutput
from d2gslam_warp.separation.carry import lookup
from d2gslam_warp.separation.motion_mask import UNMASKED, Carried, MotionMask, carried_on, motion_mask
from d2gslam_warp.separation.segmenter import GeometricSegmenter
from d2gslam_warp.separation.surfaces import surface_segments


@pytest.fixture(scope="module")
def paired(mover_synthetic, static_synthetic):
    """The mover sequence and the static one of the same seed: same room, same camera path, so the
    static sequence's depth is exactly what a perfect static map renders."""
    return open_tum_sequence(mover_synthetic), open_tum_sequence(static_synthetic)


@pytest.mark.parametrize("device", DEVICES)
def test_masks_match_ground_truth_with_a_perfect_map(paired, device):
    """Every second frame with a visible mover, against the frame two before: mean IoU above 0.8
    (measured on CPU over 29 frames: IoU 0.86, precision 0.87, recall 0.99)."""
    movers, static = paired
    gt = movers.gt_poses()
    scores = []
    for i in range(2, 60, 2):
        frame = movers[i]
        if not frame.motion_mask_gt.any():
            continue
        obs = Observation.from_frame(frame, movers.intrinsics, device)
        previous = Observation.from_frame(movers[i - 2], movers.intrinsics, device)
        T_pc = torch.tensor(np.linalg.inv(gt[i - 2]) @ gt[i], dtype=torch.float32, device=device)
        depth = torch.from_numpy(static[i].depth).to(device)
        render = RenderOutput(torch.zeros(48, 64, 3, device=device), depth, torch.ones_like(depth))
        cfg = SeparationConfig()
        result = motion_mask(obs, previous, T_pc, lambda r=render: r, cfg, GeometricSegmenter(cfg))
        assert result.detected
        scores.append(mask_scores(result.moving.cpu().numpy(), frame.motion_mask_gt))
    assert len(scores) >= 20
    assert np.mean([s["iou"] for s in scores]) > 0.8


def test_the_outline_margin_is_left_out_of_tracking_not_added_to_the_mask(paired):
    """``separation.dilation`` 20 (2 pixels at 64x48) leaves the mask as it is with 0 and gives
    ``excluded``: the mask grown by a 5 x 5 square (OpenCV's dilation)."""
    movers, static = paired
    gt = movers.gt_poses()
    obs = Observation.from_frame(movers[30], movers.intrinsics, "cpu")
    previous = Observation.from_frame(movers[28], movers.intrinsics, "cpu")
    T_pc = torch.tensor(np.linalg.inv(gt[28]) @ gt[30], dtype=torch.float32)
    depth = torch.from_numpy(static[30].depth)
    render = RenderOutput(torch.zeros(48, 64, 3), depth, torch.ones_like(depth))
    masks = {}
    for dilation in (0, 20):
        cfg = SeparationConfig(dilation=dilation)
        masks[dilation] = motion_mask(obs, previous, T_pc, lambda: render, cfg, GeometricSegmenter(cfg))
    assert masks[0].moving.any() and masks[20].ring == 2
    assert torch.equal(masks[20].moving, masks[0].moving)
    assert torch.equal(masks[0].excluded(), masks[0].moving)
    grown = cv2.dilate(masks[0].moving.numpy().astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    assert np.array_equal(masks[20].excluded().numpy(), grown)


def fresh(dynamic: torch.Tensor) -> MotionMask:
    """A held mask whose every pixel had evidence of its own in its frame, and only there."""
    return MotionMask(dynamic, True, 0, bool(dynamic.any()), torch.where(dynamic, 0, UNMASKED).to(torch.uint8),
                      dynamic.to(torch.uint8))


def test_a_quiet_detector_keeps_masking_what_touches_the_held_mask():
    """Current and previous frame identical (R_g = 0, the detector stays quiet), a box at 1.5 m
    (rows 10..24, columns 10..29) before a wall at 3 m; the map holds the wall and the box's left
    8 of 20 columns, so the coarse region is the rest. Without a held mask there is no motion; a held
    mask overlapping the box prompts it, and the whole box is masked (its face, mostly in front of
    the map, carries evidence). One elsewhere prompts nothing, but the coarse part (180 px) is
    larger than sigma_d (4 px at 64x48): it joins the mask and seeds the same growth. With sigma_d
    above its area, nothing is masked."""
    k = Intrinsics(fx=50.0, fy=50.0, cx=31.5, cy=23.5, width=64, height=48)
    depth = torch.full((48, 64), 3.0)
    depth[10:25, 10:30] = 1.5
    obs = Observation(1, 0.0, torch.zeros(48, 64, 3), depth, k)
    previous = Observation(0, 0.0, torch.zeros(48, 64, 3), depth.clone(), k)
    mapped = torch.full((48, 64), 3.0)
    mapped[10:25, 10:18] = 1.5
    render = RenderOutput(torch.zeros(48, 64, 3), mapped, torch.ones_like(mapped))
    cfg = SeparationConfig()
    args = (obs, previous, torch.eye(4), lambda: render, cfg, GeometricSegmenter(cfg))
    assert not motion_mask(*args).masked
    box = torch.zeros(48, 64, dtype=torch.bool)
    box[10:25, 10:30] = True
    held = torch.zeros_like(box)
    held[12:20, 25:35] = True
    result = motion_mask(*args, fresh(held))
    assert not result.detected and result.prompts == 1
    assert torch.equal(result.moving, box)
    assert torch.equal(result.seen, (box.to(torch.uint8) + (box & held).to(torch.uint8)))  # 2 where seen before
    elsewhere = torch.zeros_like(box)
    elsewhere[30:40, 40:50] = True
    result = motion_mask(*args, fresh(elsewhere))
    assert result.prompts == 0 and torch.equal(result.moving, box)
    small = SeparationConfig(min_area=20000.0)  # 200 px at 64x48
    result = motion_mask(obs, previous, torch.eye(4), lambda: render, small, GeometricSegmenter(small),
                         fresh(elsewhere))
    assert not result.masked


def test_a_mover_near_the_map_seeds_its_own_growth():
    """A box 0.1 m in front of the wall the map holds (3 m; rows 10..24, columns 10..29): in front
    of the map by more than front_margin, but by less than tau_d, so no coarse region; the
    detector is quiet (previous frame identical) and a held mask elsewhere, on the wall, prompts
    nothing. The box's face carries evidence on 300 pixels, more than sigma_d (4 px at 64x48): it
    seeds its own growth and is masked whole. With sigma_d above 300 px, or with the box within
    front_margin of the wall, nothing is masked."""
    k = Intrinsics(fx=50.0, fy=50.0, cx=31.5, cy=23.5, width=64, height=48)
    mapped = torch.full((48, 64), 3.0)
    render = RenderOutput(torch.zeros(48, 64, 3), mapped, torch.ones_like(mapped))
    box = torch.zeros(48, 64, dtype=torch.bool)
    box[10:25, 10:30] = True
    elsewhere = torch.zeros_like(box)
    elsewhere[30:40, 40:50] = True
    for gap, min_area, masked in ((0.1, 400.0, True), (0.1, 40000.0, False), (0.03, 400.0, False)):
        depth = torch.where(box, 3.0 - gap, mapped)
        obs = Observation(1, 0.0, torch.zeros(48, 64, 3), depth, k)
        previous = Observation(0, 0.0, torch.zeros(48, 64, 3), depth.clone(), k)
        cfg = SeparationConfig(min_area=min_area)
        result = motion_mask(obs, previous, torch.eye(4), lambda: render, cfg, GeometricSegmenter(cfg),
                             fresh(elsewhere))
        assert not result.detected and result.prompts == 0
        assert torch.equal(result.moving, box if masked else torch.zeros_like(box))


def test_a_segment_the_map_absorbed_is_carried_for_hold_frames_at_most():
    """The box of the test above is entirely in the map (no coarse region, no candidate) and the
    detector is quiet: only carrying keeps it. A held box of age 0, seen in confirm_frames frames,
    is kept, with age 1 and the same count, and one of age hold_frames - 1 too, with age
    hold_frames; one of age hold_frames is dropped, and so is one seen in fewer frames."""
    k = Intrinsics(fx=50.0, fy=50.0, cx=31.5, cy=23.5, width=64, height=48)
    depth = torch.full((48, 64), 3.0)
    depth[10:25, 10:30] = 1.5
    obs = Observation(1, 0.0, torch.zeros(48, 64, 3), depth, k)
    previous = Observation(0, 0.0, torch.zeros(48, 64, 3), depth.clone(), k)
    render = RenderOutput(torch.zeros(48, 64, 3), depth.clone(), torch.ones_like(depth))
    cfg = SeparationConfig(dilation=0)
    args = (obs, previous, torch.eye(4), lambda: render, cfg, GeometricSegmenter(cfg))
    box = torch.zeros(48, 64, dtype=torch.bool)
    box[10:25, 10:30] = True
    confirmed = cfg.confirm_frames
    for age, seen, kept in ((0, confirmed, True), (cfg.hold_frames - 1, confirmed, True),
                            (cfg.hold_frames, confirmed, False), (0, confirmed - 1, False)):
        held = MotionMask(box, True, 0, True, torch.where(box, age, UNMASKED).to(torch.uint8),
                          torch.where(box, seen, 0).to(torch.uint8))
        result = motion_mask(*args, held)
        assert not result.detected
        if kept:
            assert torch.equal(result.moving, box)
            assert torch.equal(result.age, torch.where(box, age + 1, UNMASKED).to(torch.uint8))
            assert torch.equal(result.seen, held.seen)
        else:
            assert not result.masked


def confirmed_mask(moving: torch.Tensor, cfg: SeparationConfig) -> MotionMask:
    """The mask ``moving`` [H, W] bool as held from the frame before: evidence there (age 0), seen
    in ``confirm_frames`` frames."""
    return MotionMask(moving, True, 0, True, torch.where(moving, 0, UNMASKED).to(torch.uint8),
                      torch.where(moving, cfg.confirm_frames, 0).to(torch.uint8))


def carried_behind_the_box(now: torch.Tensor, before: torch.Tensor, k: Intrinsics, cfg: SeparationConfig) -> Carried:
    """``carried_on`` of the previous frame's box (its pixels nearer than 2 m in ``before``, held as
    ``confirmed_mask``) into the frame of depth ``now``, seen by the same camera."""
    obs = Observation(1, 0.0, torch.zeros(*now.shape, 3), now, k)
    held = before < 2.0
    return carried_on(obs, confirmed_mask(held, cfg), lookup(now, torch.eye(4), k), before, cfg,
                      torch.zeros_like(held), surface_segments(now, k, cfg))


def test_the_background_a_mover_uncovers_is_not_carried():
    """The previous frame's mask is the box (1.5 m, rows 10..29, columns 10..29), which hid the
    right part of a board (2.5 m, columns 6..15) before a wall at 3 m; now the box is at columns
    16..35 (moving right, absorbed by the map: no evidence of its own). 60 % of the board lands
    under the held mask, above carry_share, but behind the box that stood there: the board is
    not the mover and is not carried. The box, 70 % under the held mask, is."""
    k = Intrinsics(fx=50.0, fy=50.0, cx=31.5, cy=23.5, width=64, height=48)
    board = torch.zeros(48, 64, dtype=torch.bool)
    board[10:30, 6:16] = True
    before = torch.full((48, 64), 3.0)
    before[board] = 2.5
    before[10:30, 10:30] = 1.5
    now = torch.full((48, 64), 3.0)
    now[board] = 2.5
    now[10:30, 16:36] = 1.5
    cfg = SeparationConfig()
    landing = lookup(now, torch.eye(4), k)
    assert float((landing.values(before < 2.0, False) & board).sum() / board.sum()) >= cfg.carry_share
    assert torch.equal(carried_behind_the_box(now, before, k, cfg).stale, now < 2.0)


def test_the_strip_a_slow_mover_uncovers_is_not_carried_at_full_resolution():
    """At 640x480 a box (1.5 m, rows 100..299) slides 3 columns right, from columns 100..299 to
    103..302, past a pole (2.5 m, columns 98..102) before a wall at 3 m; the held mask is the box
    where it was (absorbed by the map: no evidence of its own). The pole's 3 uncovered columns land
    under the held mask: 60 % of the pole, above carry_share. Only the first of them has the pole
    within a pixel in the previous frame; the other two are behind the box seen there, uncovered,
    so the pole is not carried (taking the farthest depth within the evidence's 4-pixel reach, all
    three would have the pole's depth within reach and the pole would be). The box is carried."""
    k = Intrinsics(fx=500.0, fy=500.0, cx=319.5, cy=239.5, width=640, height=480)
    rows = slice(100, 300)
    before = torch.full((480, 640), 3.0)
    before[rows, 98:103] = 2.5
    now = before.clone()
    before[rows, 100:300] = 1.5
    now[rows, 103:303] = 1.5
    assert torch.equal(carried_behind_the_box(now, before, k, SeparationConfig()).stale, now < 2.0)


def test_a_box_standing_on_the_floor_is_carried_by_its_face():
    """The planar room's box stands on the floor, absorbed by the map (no evidence of its own), and
    the held mask is the box (age 0, seen in confirm_frames frames; same camera). Its depth segment
    runs on into the floor and the wall, so by segments nothing is carried; its face is a surface of
    its own, wholly under the held mask and larger than carry_area, and is carried whole. With
    carry_area above the face's size nothing is."""
    from planar_scene import K, planar_scene

    depth, masks = planar_scene(("box",))
    box = masks["box"]
    cfg = SeparationConfig()
    obs = Observation(1, 0.0, torch.zeros(*depth.shape, 3), depth, K)
    landing = lookup(depth, torch.eye(4), K)
    held = confirmed_mask(box, cfg)
    surfaces = surface_segments(depth, K, cfg)
    no_surfaces = SeparationConfig(carry_area=640.0 * 480.0)
    carried = carried_on(obs, held, landing, depth, cfg, torch.zeros_like(box), surfaces)
    assert torch.equal(carried.stale, box)
    assert not carried_on(obs, held, landing, depth, no_surfaces, torch.zeros_like(box), surfaces).stale.any()


def test_only_pixels_with_evidence_in_their_frame_are_revised_back():
    """Of a mask with a fresh part (age 0) and a part kept only by carrying (age 3), both seen in
    two frames, and a fresh part seen once, revision takes the first only."""
    fresh_seen = torch.zeros(48, 64, dtype=torch.bool)
    fresh_seen[5:10, 5:10] = True
    carried = torch.zeros_like(fresh_seen)
    carried[20:25, 5:10] = True
    fresh_once = torch.zeros_like(fresh_seen)
    fresh_once[30:35, 5:10] = True
    moving = fresh_seen | carried | fresh_once
    age = torch.full((48, 64), UNMASKED, dtype=torch.uint8)
    age[fresh_seen | fresh_once] = 0
    age[carried] = 3
    seen = torch.zeros(48, 64, dtype=torch.uint8)
    seen[fresh_seen | carried] = 2
    seen[fresh_once] = 1
    mask = MotionMask(moving, True, 0, True, age, seen)
    assert torch.equal(mask.revisable(2), fresh_seen)
    assert torch.equal(mask.confirmed(2), fresh_seen | carried)
