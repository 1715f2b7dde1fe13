"""The geometric refiner on exact planar scenes: prompts grow over motion evidence and stop at supports."""

import pytest
import torch
from conftest import DEVICES
from planar_scene import K, planar_scene

from d2gslam_warp.config import SeparationConfig
from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.observation import Observation
from d2gslam_warp.separation.carry import lookup
from d2gslam_warp.separation.evidence import (
    Evidence,
    Ghosts,
    gone_surfaces,
    in_front_of_map,
    map_depth,
    motion_evidence,
    reach_of,
    seen_behind,
    seen_past,
)
from d2gslam_warp.separation.refine import carried_segments, grow_prompts
from d2gslam_warp.separation.surfaces import surface_segments


def scene(device: str):
    """For the carried mask: 40x60, a wall at 3 m, a floor (rows 30..39) rising to 2 m, two boxes the static map lacks:
    A at 1.5 m (rows 10..29, columns 5..19, standing on the floor) and B at 2.0 m touching A's
    right side (rows 5..24, columns 20..34)."""
    static = torch.full((40, 60), 3.0)
    static[30:] = torch.linspace(2.4, 2.0, 10)[:, None]
    depth = static.clone()
    depth[10:30, 5:20] = 1.5
    depth[5:25, 20:35] = 2.0
    depth[0, :] = 0.0  # no reading
    a = torch.zeros(40, 60, dtype=torch.bool)
    a[10:30, 5:20] = True
    b = torch.zeros(40, 60, dtype=torch.bool)
    b[5:25, 20:35] = True
    b[0] = False
    return depth.to(device), static.to(device), a.to(device), b.to(device)


def evidence_of(depth: torch.Tensor, static: torch.Tensor, alpha: torch.Tensor | None = None,
                seen: list[torch.Tensor] = (), reference: torch.Tensor | None = None) -> Evidence:
    """The motion evidence of a planar-scene frame against a static map rendering ``static``
    (alpha 1, or ``alpha``), with the pixels earlier frames saw past ``seen`` and, with ``reference``
    (depth of an earlier frame at the same pose), the pixels on its gone surfaces
    (``gone_surfaces``), built as ``motion_mask`` builds it."""
    alpha = torch.ones_like(depth) if alpha is None else alpha
    cfg = SeparationConfig()
    expected = map_depth(static * alpha, alpha, cfg.min_alpha)
    ghosts = Ghosts.none(depth) if reference is None else ghosts_before(depth, reference, cfg)
    return motion_evidence(depth, expected, cfg.front_margin, cfg.agree_margin, 1, ghosts, list(seen),
                           surface_segments(depth, K, cfg))


def ghosts_before(depth: torch.Tensor, earlier: torch.Tensor, cfg: SeparationConfig) -> Ghosts:
    """``gone_surfaces`` of a planar-scene frame ``depth`` against an earlier frame of depth
    ``earlier`` seen by the same camera."""
    identity = torch.eye(4, device=depth.device)
    return gone_surfaces(depth, lookup(depth, identity, K), Observation(0, 0.0, None, earlier, K),
                         surface_segments(earlier, K, cfg), identity, cfg)


def scores(grown: torch.Tensor, truth: torch.Tensor) -> tuple[float, float]:
    """(IoU, precision) of ``grown`` against ``truth``."""
    hit = float((grown & truth).sum())
    return hit / float((grown | truth).sum()), hit / max(float(grown.sum()), 1.0)


def grow(points: list[list[float]], evidence: Evidence, depth: torch.Tensor, share: float = 0.5,
         seeds: torch.Tensor | None = None) -> torch.Tensor:
    seeds = torch.zeros_like(depth, dtype=torch.bool) if seeds is None else seeds
    xy = torch.tensor(points, dtype=torch.float32, device=depth.device).reshape(-1, 2)
    return grow_prompts(xy, seeds, evidence, depth, 0.05, share)


def wall_patch(depth: torch.Tensor) -> torch.Tensor:
    """[H, W] bool a patch of the planar scene's wall (rows 2..11, columns 2..19)."""
    patch = torch.zeros_like(depth, dtype=torch.bool)
    patch[2:12, 2:20] = True
    return patch


@pytest.fixture
def planar(device):
    depth, masks = planar_scene()
    room, _ = planar_scene(())
    return depth.to(device), room.to(device), {k: v.to(device) for k, v in masks.items()}


@pytest.mark.parametrize("device", DEVICES)
def test_prompt_grows_into_its_object_and_stops_at_its_support(planar, device):
    """The box's lowest rows see the floor just behind them (no evidence of their own), yet its
    face carries evidence and is taken whole; the floor it stands on is not. Two prompts take two
    objects. Not quite IoU 1: the box's bottom row, on the crease, lies nearer to the floor pixel
    below it than to the box pixel above, takes the floor's normal and stays with the floor."""
    depth, room, masks = planar
    evidence = evidence_of(depth, room)
    assert not (evidence.moving & masks["box"]).all()
    box = grow([[22.0, 40.0]], evidence, depth)
    iou, precision = scores(box, masks["box"])
    assert precision == 1.0 and iou > 0.95
    both = grow([[22.0, 40.0], [49.0, 36.0]], evidence, depth)
    iou, precision = scores(both, masks["box"] | masks["crate"])
    assert precision == 1.0 and iou > 0.95


@pytest.mark.parametrize("device", DEVICES)
def test_a_board_on_the_wall_is_grown_without_the_wall(planar, device):
    """The board is 0.1 m in front of the wall (depth-continuous with it at the 5 % step): the
    prompt takes the board only."""
    depth, room, masks = planar
    board = grow([[54.0, 20.0]], evidence_of(depth, room), depth)
    assert bool(masks["board"][20, 54])
    iou, precision = scores(board, masks["board"])
    assert precision == 1.0 and iou > 0.9


@pytest.mark.parametrize("device", DEVICES)
def test_prompts_off_the_evidence_or_the_image_grow_nothing(planar, device):
    depth, room, masks = planar
    evidence = evidence_of(depth, room)
    assert not grow([[70.0, 5.0], [-3.0, 10.0], [90.0, 10.0]], evidence, depth).any()
    assert not grow([], evidence, depth).any()


@pytest.mark.parametrize("device", DEVICES)
def test_a_surface_the_map_half_explains_is_taken_by_its_share(planar, device):
    """The map wrongly holds the box's left half (as if it had been mapped at rest there): its
    face carries evidence on about half of its pixels, so it is taken whole at share 0.4 and only
    as far as its own evidence goes at 0.6."""
    depth, room, masks = planar
    box = masks["box"]
    left = box & (torch.arange(80, device=device) < 24)[None, :]
    ghost = torch.where(left, depth, room)
    evidence = evidence_of(depth, ghost)
    share = float((evidence.moving & box).sum() / box.sum())
    assert 0.4 < share < 0.6
    whole = grow([[27.0, 40.0]], evidence, depth, share=0.4)
    assert scores(whole, box)[0] > 0.95
    part = grow([[27.0, 40.0]], evidence, depth, share=0.6)
    assert part.any() and not (part & ~(evidence.moving & box)).any()
    assert part.sum() >= 0.9 * (evidence.moving & box).sum()


@pytest.mark.parametrize("device", DEVICES)
def test_pixels_a_few_centimetres_off_the_map_show_nothing(device):
    """A panel at 2 m (rows 10..39, columns 10..29) before a wall at 3 m. The map renders the wall
    behind its top rows (10..21), but 2.03 m behind rows 22..31 and 2.005 m behind rows 32..39
    (what stands behind a face's foot: it nears the face). The top 11 rows are in front of the map
    by more than front_margin (evidence), the next 10 by 3 cm (neither: within front_margin but
    not within agree_margin of the map), the last 9 agree with it. Evidence on 11 of the 30 rows is
    below evidence_share; on 11 of the 20 that show anything it is above, and the panel is taken
    whole. The wall around it agrees with the map and is not."""
    depth = torch.full((50, 40), 3.0, device=device)
    depth[10:40, 10:30] = 2.0
    mapped = torch.full_like(depth, 3.0)
    mapped[22:32, 10:30] = 2.03
    mapped[32:40, 10:30] = 2.005
    panel = depth < 2.5
    evidence = evidence_of(depth, mapped)
    rows = torch.arange(50, device=device)[:, None]
    assert torch.equal(evidence.moving, panel & (rows <= 20))
    assert torch.equal(evidence.known & panel, panel & ((rows <= 20) | (rows >= 31)))
    assert float(evidence.moving.sum() / panel.sum()) < SeparationConfig().evidence_share
    assert torch.equal(grow([[20.0, 15.0]], evidence, depth, share=SeparationConfig().evidence_share), panel)


@pytest.mark.parametrize("device", DEVICES)
def test_a_mover_over_its_own_ghost_is_taken_whole(device):
    """The map holds the box 0.15 m left of where it is now (mapped there, as the reference frame
    saw it, then moved; 0.4 m wide, so 62 % of it overlaps its ghost). Without the reference the
    box's face shows evidence only where it left the ghost (below evidence_share) and is grown only
    there; with it, the box's old face has gone and the agreeing part counts for nothing, so the
    face is taken whole and nothing else."""
    depth, masks = planar_scene(("box",))
    mapped, _ = planar_scene(("box",), shifts={"box": -0.15})
    depth, mapped, box = depth.to(device), mapped.to(device), masks["box"].to(device)
    share = float((evidence_of(depth, mapped).moving & box).sum() / box.sum())
    assert 0.2 < share < 0.5
    prompt = [[29.0, 40.0]]  # on the part that left the ghost
    part = grow(prompt, evidence_of(depth, mapped), depth)
    assert part.any() and scores(part, box)[0] < 0.5
    whole = grow(prompt, evidence_of(depth, mapped, reference=mapped), depth)
    iou, precision = scores(whole, box)
    assert precision == 1.0 and iou > 0.95


@pytest.mark.parametrize("device", DEVICES)
def test_a_surface_of_an_earlier_frame_seen_past_has_gone(device):
    """The reference frame saw the box 0.15 m left of where it is now: the current frame sees the
    wall and floor behind 38 % of the box's old face, so that face has gone, and the current
    pixels landing on it (the old footprint: the part of the box still there and the uncovered
    wall) are exactly the old box. The floor, wall and a reference identical to the frame have
    nothing gone."""
    depth, _ = planar_scene(("box",))
    earlier, old = planar_scene(("box",), shifts={"box": -0.15})
    depth, earlier = depth.to(device), earlier.to(device)
    cfg = SeparationConfig()
    gone = ghosts_before(depth, earlier, cfg).gone
    assert scores(gone, old["box"].to(device))[0] > 0.95
    assert not ghosts_before(depth, depth, cfg).gone.any()


@pytest.mark.parametrize("device", DEVICES)
def test_evidence_comes_in_blocks(device):
    """A board at 2 m (rows 10..29) before a wall at 3 m, the map identical to the frame. The
    previous frame (same camera) saw the board ``shift`` columns further right: the frame sees
    ``shift`` - 1 columns of it nearer than the wall the previous frame saw there, one pixel in
    from the board's old edge. Two such columns (a depth edge misregistered by three pixels) are
    no evidence; four are, all of them."""
    depth = torch.full((40, 60), 3.0, device=device)
    depth[10:30, 20:40] = 2.0
    for shift, evident in ((3, False), (5, True)):
        before = torch.full_like(depth, 3.0)
        before[10:30, 20 + shift:40 + shift] = 2.0
        seen = seen_past(lookup(depth, torch.eye(4, device=device), K), before, 0.2, 1)
        strip = torch.zeros_like(seen)
        strip[10:30, 20:19 + shift] = True
        assert torch.equal(seen, strip)
        moving = evidence_of(depth, depth, seen=[seen]).moving
        assert torch.equal(moving, strip if evident else torch.zeros_like(strip))


@pytest.mark.parametrize("device", DEVICES)
def test_the_registration_tolerance_scales_with_the_image(device):
    """A board at 2 m before a wall at 3 m, the map holding it ``shift`` columns further right
    (a misregistered depth edge, or a mover that has moved): the frame sees ``shift`` - reach
    columns of the board nearer than everything the map renders within reach (1 pixel at 160x120,
    4 at 640x480, 1 at 64x48, where 4 / 10 rounds to 0), and evidence needs blocks 2 reach + 1
    wide. At 160x120 a shift of 3 columns is no evidence and 5 are; at 640x480 four times those
    shifts (12 and 20 columns) do the same, where a one-pixel reach would take 12 as evidence."""
    cfg = SeparationConfig()
    assert reach_of(cfg, Intrinsics(50.0, 50.0, 31.5, 23.5, 64, 48)) == 1
    for (width, height), shifts in (((160, 120), (3, 5)), ((640, 480), (12, 20))):
        k = Intrinsics(width * 0.8, width * 0.8, width / 2 - 0.5, height / 2 - 0.5, width, height)
        reach = reach_of(cfg, k)
        assert reach == width // 160
        depth = torch.full((height, width), 3.0, device=device)
        rows, cols = slice(height // 4, height // 2), slice(width // 4, width // 2)
        depth[rows, cols] = 2.0
        for shift, evident in zip(shifts, (False, True)):
            mapped = torch.roll(depth, shift, 1)
            found = motion_evidence(depth, mapped, cfg.front_margin, cfg.agree_margin, reach, Ghosts.none(depth), [],
                                    surface_segments(depth, k, cfg)).moving
            strip = torch.zeros_like(found)
            strip[rows, width // 4:width // 4 + shift - reach] = evident
            assert torch.equal(found, strip)
        misregistered = torch.roll(depth, shifts[0], 1)
        assert motion_evidence(depth, misregistered, cfg.front_margin, cfg.agree_margin, 1, Ghosts.none(depth), [],
                               surface_segments(depth, k, cfg)).moving.any() == (width == 640)


@pytest.mark.parametrize("device", DEVICES)
def test_a_mover_still_on_its_ghost_is_taken_whole(device):
    """A panel at 1.5 m before a wall at 3 m: the reference frame (same camera) saw it at columns
    10..29, now it is at 14..33 (rows 10..29 both times). The map holds it smeared over columns
    10..33 (mapped over several frames before it was masked), so no pixel of it is in front of the
    map. The reference's panel has gone (the frame sees the wall behind 3 of its 20 columns). The
    frame's panel pixels inside the old panel (rows 11..28, columns 14..28) land on it at its
    depth: the mover still there, evidence; the panel's other known pixels (columns 30..33) agree
    with the smeared ghost and show nothing. Without that evidence the panel has none it could
    show and grows nothing; with it, it is taken whole."""
    before = torch.full((40, 60), 3.0, device=device)
    before[10:30, 10:30] = 1.5
    depth = torch.full_like(before, 3.0)
    depth[10:30, 14:34] = 1.5
    mapped = torch.full_like(before, 3.0)
    mapped[10:30, 10:34] = 1.5
    panel = depth < 2.0
    cfg = SeparationConfig()
    ghosts = ghosts_before(depth, before, cfg)
    still = torch.zeros_like(panel)
    still[11:29, 14:29] = True
    assert torch.equal(ghosts.still, still)
    expected = map_depth(mapped, torch.ones_like(mapped), cfg.min_alpha)
    surfaces = surface_segments(depth, K, cfg)
    blind = motion_evidence(depth, expected, cfg.front_margin, cfg.agree_margin, 1,
                            Ghosts(ghosts.gone, torch.zeros_like(still)), [], surfaces)
    assert not (blind.moving & panel).any()
    assert not grow([[20.0, 20.0]], blind, depth).any()
    assert torch.equal(grow([[20.0, 20.0]], evidence_of(depth, mapped, reference=before), depth), panel)


@pytest.mark.parametrize("device", DEVICES)
def test_a_mover_behind_a_ghost_is_taken_whole(device):
    """A wall at 3 m; the box now at 1.8 m (rows 10..29, columns 20..39); the map holds the wall
    and, in front of the box's right part, a ghost at 1.5 m (columns 28..49: another mover,
    mapped where it was). The frame sees the box's right part 0.3 m behind the ghost: that part
    shows nothing, so the box's face carries evidence only by its left part, in front of the
    wall (7 of 20 columns: below evidence_share). Pixels behind the map neither agree with it nor
    show evidence: the face is taken whole. The wall the ghost hides, seen behind it, grows
    nothing."""
    depth = torch.full((40, 60), 3.0, device=device)
    depth[10:30, 20:40] = 1.8
    mapped = torch.full_like(depth, 3.0)
    mapped[10:30, 28:50] = 1.5
    box = depth < 2.0
    evidence = evidence_of(depth, mapped)
    assert not (evidence.known & ~evidence.moving & box).any()
    assert not evidence.known[11:29, 41:49].any() and evidence.known[10:30, 51:].all()
    assert float((evidence.moving & box).sum() / box.sum()) < 0.5
    assert torch.equal(grow([[22.0, 20.0]], evidence, depth), box)
    assert not grow([[45.0, 20.0]], evidence, depth).any()


@pytest.mark.parametrize("device", DEVICES)
def test_what_a_mover_uncovered_is_seen_behind(device):
    """The earlier frame (same camera) saw the box at columns 10..29; now it is at 16..35. The
    wall pixels it uncovered are behind what the earlier frame saw, one pixel in from the box's old
    edges (rows 11..28, columns 11..15); the box itself, the wall elsewhere and a frame identical to
    the earlier one are not."""
    before = torch.full((40, 60), 3.0, device=device)
    before[10:30, 10:30] = 1.5
    now = torch.full_like(before, 3.0)
    now[10:30, 16:36] = 1.5
    landing = lookup(now, torch.eye(4, device=device), K)
    uncovered = torch.zeros_like(now, dtype=torch.bool)
    uncovered[11:29, 11:16] = True
    assert torch.equal(seen_behind(landing, before, 0.05, 1), uncovered)
    assert not seen_behind(lookup(before, torch.eye(4, device=device), K), before, 0.05, 1).any()


@pytest.mark.parametrize("device", DEVICES)
def test_holes_in_the_map_do_not_vouch(planar, device):
    """The map renders nothing on a lattice of 1-px holes over the room (every 3rd row and
    column): a prompt on a hole grows nothing, and the box is grown as before."""
    depth, room, masks = planar
    alpha = torch.ones_like(depth)
    holes = torch.zeros_like(depth, dtype=torch.bool)
    holes[::3, ::3] = True
    holes &= ~torch.stack(list(masks.values())).any(0)
    alpha[holes] = 0.0
    evidence = evidence_of(depth, room, alpha)
    assert bool(holes[3, 69]) and not (evidence.moving & holes).any()
    assert not grow([[69.0, 3.0]], evidence, depth).any()
    assert scores(grow([[22.0, 40.0]], evidence, depth), masks["box"])[1] == 1.0


@pytest.mark.parametrize("device", DEVICES)
def test_detector_pixels_seed_the_growth(planar, device):
    """No point prompt: a seed pixel on the crate grows the crate; seeds on the wall grow nothing."""
    depth, room, masks = planar
    evidence = evidence_of(depth, room)
    seeds = wall_patch(depth)
    assert not grow([], evidence, depth, seeds=seeds).any()
    seeds[36, 49] = True
    assert scores(grow([], evidence, depth, seeds=seeds), masks["crate"])[0] > 0.9


@pytest.mark.parametrize("device", DEVICES)
def test_depth_seen_past_is_evidence_where_the_map_has_nothing(device):
    """The map covers nothing. The previous frame (same camera) held the box but not the crate:
    it saw past the crate (evidence, the crate is grown whole) and nowhere else; where the box
    was, the frame now sees the room behind (uncovered, no evidence: a prompt there grows
    nothing)."""
    now, masks = planar_scene(("crate",))
    before, _ = planar_scene(("box",))
    now, before = now.to(device), before.to(device)
    crate = masks["crate"].to(device)
    seen = seen_past(lookup(now, torch.eye(4, device=device), K), before, 0.05, 1)
    assert torch.equal(seen, crate)
    evidence = evidence_of(now, now, torch.zeros_like(now), [seen])
    assert torch.equal(evidence.moving, crate)
    assert torch.equal(grow([[49.0, 36.0], [22.0, 40.0]], evidence, now), crate)


@pytest.mark.parametrize("device", DEVICES)
def test_an_edge_misregistered_by_a_pixel_is_no_evidence(device):
    """The earlier frame is the same static room and crate, seen one pixel to the right (a pose
    error): nothing is seen past. Three pixels to the right (the crate moved), the crate's leading
    two columns are."""
    depth, masks = planar_scene(("crate",))
    depth = depth.to(device)
    crate = masks["crate"].to(device)
    identity = torch.eye(4, device=device)
    landing = lookup(depth, identity, K)
    assert not seen_past(landing, torch.roll(depth, 1, 1), 0.05, 1).any()
    seen = seen_past(landing, torch.roll(depth, 3, 1), 0.05, 1)
    leading = crate & ~torch.roll(crate, 2, 1)
    assert torch.equal(seen, leading)


@pytest.mark.parametrize("device", DEVICES)
def test_segmenter_masks_without_evidence_are_dropped(planar, device):
    """A segmenter's mask of the box and a patch of wall: the test keeps the box's region only."""
    depth, room, masks = planar
    evidence = evidence_of(depth, room)
    assert torch.equal(evidence.test(masks["box"] | wall_patch(depth), 0.5), masks["box"])


@pytest.mark.parametrize("device", DEVICES)
def test_a_segment_mostly_under_the_carried_mask_is_taken_whole(device):
    """The map has absorbed A (no candidate on it) and there is no point prompt; the previous mask,
    carried, covers A's left 9 of 15 columns (60 %) and a strip of the wall. A is taken whole at
    carry_share 0.5 but not at 0.7; the wall, barely covered, never."""
    depth, static, a, b = scene(device)
    carried = torch.zeros_like(a)
    carried[10:30, 3:14] = True
    assert torch.equal(carried_segments(carried, depth, 0.05, 0.5)[1], a)
    assert not carried_segments(carried, depth, 0.05, 0.7)[1].any()


def test_unmapped_pixels_are_not_in_front_of_the_map():
    depth, static, a, b = scene("cpu")
    alpha = torch.ones_like(depth)
    alpha[35:, 50:] = 0.2
    alpha[10:15, 5:10] = 0.2
    expected = (a | b) & (alpha > 0.5)
    assert torch.equal(in_front_of_map(depth, map_depth(static * alpha, alpha, 0.5), 0.05, 1), expected)
