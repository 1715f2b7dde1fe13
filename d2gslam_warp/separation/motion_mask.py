"""One frame's motion mask: detector, coarse regions, prompts, refiner, union (paper Sec. 3.B).

Beyond the paper: the detector and the motion evidence also compare the frame with a reference
frame further back (``Reference``), and every segmenter's mask regions must carry motion evidence
of their own (``evidence.py``); coarse regions join the mask only where they touch the
detector's regions, like the prompts, or are larger than the detector's area threshold (a mover
the map sees in front of it, moving too slowly for the detector); either kind is also a seed the
refiner grows from, and so is every surface that carries evidence on more pixels than that
threshold (``Evidence.evident``: a mover a few centimetres in front of the map, nearer than the
coarse regions' tau_d, that moves too slowly for the detector).
"""

from collections.abc import Callable
from dataclasses import dataclass, fields

import torch
from torch import Tensor

from d2gslam_warp.config import SeparationConfig
from d2gslam_warp.observation import Observation
from d2gslam_warp.render.types import RenderOutput
from d2gslam_warp.resolution import area_at_resolution, length_at_resolution
from d2gslam_warp.separation.boxes import Boxes
from d2gslam_warp.separation.carry import Lookup, lookup
from d2gslam_warp.separation.components import Components, connected_components
from d2gslam_warp.separation.detector import detect_dynamic
from d2gslam_warp.separation.evidence import (
    Ghosts,
    gone_surfaces,
    map_depth,
    motion_evidence,
    reach_of,
    seen_behind,
    seen_past,
)
from d2gslam_warp.separation.morphology import dilate, opened
from d2gslam_warp.separation.prompts import boxes_touching, large_regions, point_prompts, regions_touching
from d2gslam_warp.separation.refine import carried_regions
from d2gslam_warp.separation.residuals import geometric_residual, prediction_residual
from d2gslam_warp.separation.segmenter import Prompts, Segmenter
from d2gslam_warp.separation.surfaces import surface_segments
from d2gslam_warp.timing import Clock

UNMASKED = 255
"""``MotionMask.age`` of a pixel outside the mask."""


@dataclass
class MotionMask:
    """The separation result of one frame.

    Attributes:
        moving: [H, W] bool pixels of moving content (all False when there is none).
        detected: whether the detector found moving content in this frame.
        prompts: number of point prompts given to the segmenter.
        masked: whether ``moving`` holds any pixel.
        age: [H, W] uint8 frames since a masked pixel last had evidence of its own: 0 on the
            coarse regions and the refined masks, n + 1 on a segment kept only by carrying a mask
            of age n, UNMASKED outside the mask.
        seen: [H, W] uint8 frames (at most 255) in which the mask had evidence of its own at a
            pixel, counted along the carried mask: one more than the carried count where there is
            evidence now, the most seen held pixel's count on a segment kept only by carrying, 0
            elsewhere. Carrying and revision take only pixels seen in ``confirm_frames`` frames.
        ring: pixels around ``moving`` kept out of tracking and the static map as well
            (``separation.dilation`` at the frame's size; ``excluded``).
    """

    moving: Tensor
    detected: bool
    prompts: int
    masked: bool
    age: Tensor
    seen: Tensor
    ring: int = 0

    def excluded(self) -> Tensor:
        """[H, W] bool the pixels tracking and the static map leave out: ``moving`` grown by
        ``ring`` pixels, a margin for the mixed pixels (in depth and colour) along a mover's
        outline, which are not the mover and do not go into the dynamic map."""
        return dilate(self.moving, self.ring)

    def confirmed(self, frames: int) -> Tensor:
        """[H, W] bool masked pixels seen in at least ``frames`` frames."""
        return self.moving & (self.seen >= frames)

    def revisable(self, frames: int) -> Tensor:
        """[H, W] bool confirmed pixels (``confirmed``) with evidence of their own in this frame
        (age 0): what revision carries back. A segment kept only by carrying vouches for nothing
        in the frames before: carried back, a wrong one would spread over the whole window."""
        return self.confirmed(frames) & (self.age == 0)

    def state_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


def no_motion(obs: Observation) -> MotionMask:
    """The mask of a frame without moving content."""
    return MotionMask(torch.zeros_like(obs.depth, dtype=torch.bool), False, 0, False,
                      torch.full_like(obs.depth, UNMASKED, dtype=torch.uint8),
                      torch.zeros_like(obs.depth, dtype=torch.uint8))


@dataclass
class Reference:
    """An earlier frame the current one is also compared with (``separation.baseline_frames``).

    Attributes:
        obs: the frame.
        T_rc: [4, 4] relative pose, current camera -> its camera.
        surfaces: returns its smooth surfaces (``surfaces.surface_segments``), cut once for all
            the frames compared with it.
    """

    obs: Observation
    T_rc: Tensor
    surfaces: Callable[[], Components]


@dataclass
class Carried:
    """What carrying the held mask into a frame gives (``carried_on``).

    Attributes:
        stale: [H, W] bool the part of the mask kept only by carrying.
        age: [H, W] uint8 its ages: one more than the youngest live held pixel on its segment,
            UNMASKED elsewhere.
        seen: [H, W] uint8 its counts: the most seen live held pixel's on its segment, 0 elsewhere.
        seen_before: [H, W] uint8 every pixel's held count, looked up through the relative pose.
    """

    stale: Tensor
    age: Tensor
    seen: Tensor
    seen_before: Tensor


def carried_on(obs: Observation, held: MotionMask, landing: Lookup, previous_depth: Tensor, cfg: SeparationConfig,
               fresh: Tensor, surfaces: Components) -> Carried:
    """Carry ``held`` into ``obs`` (``carry.py``; ``landing``: where ``obs``'s pixels land in the
    previous frame, ``carry.lookup``; ``previous_depth`` [H, W]: that frame's depth, metres): the
    depth segments, and the ``surfaces`` of ``obs`` (``surfaces.surface_segments``) larger than
    ``carry_area``, at least ``carry_share`` covered by live held pixels (younger than
    ``hold_frames``, seen in ``confirm_frames`` frames, and not behind the previous frame's surface
    by more than ``front_margin``: the background a mover uncovers is not the mover), less
    ``fresh`` [H, W] bool, stay masked. Ages and counts go by depth segment.
    Behind everything the previous frame saw within one pixel, at every image size, not within the
    evidence's reach: a slow mover uncovers a strip a pixel or two wide per frame at 640x480, which
    lies wholly within four pixels of the mover's old edge; counted as live, such strips were
    carried on frame after frame and the mask trailed the inserted contact boxes (IoU 0.821, precision
    0.848 at 640x480; 0.873 and 0.902 with one pixel)."""
    carried_age = landing.values(held.age, UNMASKED)
    seen_before = landing.values(held.seen, 0)
    uncovered = seen_behind(landing, previous_depth, cfg.front_margin, 1)
    live = (carried_age < cfg.hold_frames) & (seen_before >= cfg.confirm_frames) & ~uncovered
    segments, whole = carried_regions(live, obs.depth, surfaces, cfg, obs.intrinsics)
    labels = segments.labels.long()
    youngest = torch.full((segments.count + 1,), UNMASKED, dtype=torch.int16, device=labels.device)
    youngest = youngest.scatter_reduce(0, labels[live], carried_age[live].to(torch.int16), "amin")
    most_seen = torch.zeros((segments.count + 1,), dtype=torch.int16, device=labels.device)
    most_seen = most_seen.scatter_reduce(0, labels[live], seen_before[live].to(torch.int16), "amax")
    stale = whole & ~fresh
    age = torch.full_like(carried_age, UNMASKED)
    age[stale] = (youngest[labels[stale]] + 1).to(torch.uint8)
    seen = torch.zeros_like(seen_before)
    seen[stale] = most_seen[labels[stale]].to(torch.uint8)
    return Carried(stale, age, seen, seen_before)


def motion_mask(obs: Observation, previous: Observation, T_pc: Tensor, render_static: Callable[[], RenderOutput],
                cfg: SeparationConfig, segmenter: Segmenter, held: MotionMask | None = None,
                clock: Clock | None = None, reference: Reference | None = None,
                surfaces: Callable[[], Components] | None = None) -> MotionMask:
    """The motion mask of ``obs``.

    Args:
        obs: the current frame.
        previous: the frame before it.
        T_pc: [4, 4] predicted relative pose, current camera -> previous camera.
        render_static: renders the static map at the current frame's predicted pose; called only
            when there is moving content to mask, so frames without any cost no render.
        cfg: thresholds.
        segmenter: turns the prompts into object masks (``separation/segmenter.py``).
        held: the previous frame's motion mask, while the detector's last verdict of moving
            content is recent (``separation.hold_frames``); None otherwise. Between two frames a
            slow mover may shift too little for the detector: when it stays quiet, coarse regions
            that touch the previous mask are the prompts. When it fires, its own regions are, so a
            wrong mask is not carried on while the detector sees the scene. Either way the held
            mask, carried through ``T_pc``, keeps the depth segments and the large surfaces it
            mostly covers with pixels confirmed in ``separation.confirm_frames`` frames
            (``separation.carry_share``, ``separation.carry_area``; ``carried_on``).
        clock: charges the parts' times to ``r_g``, ``detector_ccl``, ``r_p`` (with the render),
            ``prompts`` (coarse components, box detector, filtering), ``refiner`` (surfaces,
            evidence, segmenter, union) and ``carry``.
        reference: an earlier frame further back, compared like the previous one (None: none).
        surfaces: returns the smooth surfaces of ``obs`` (``surfaces.surface_segments``), for a
            caller that keeps them for later (revision); None: they are cut here.
    """
    stage = (clock or Clock(obs.depth.device, synchronise=False)).stage
    k = obs.intrinsics
    with stage("r_g"):
        r_g = geometric_residual(obs.depth, previous.depth, T_pc, k)
        r_ref = None if reference is None else geometric_residual(obs.depth, reference.obs.depth, reference.T_rc, k)
    with stage("detector_ccl"):
        min_area = area_at_resolution(cfg.min_area, k.width, k.height)
        detections = [detect_dynamic(r, cfg.geometric_threshold, min_area) for r in (r_g, r_ref) if r is not None]
        fired = any(d.has_dynamic for d in detections)
    if not fired and held is None:
        return no_motion(obs)
    confirmed = torch.stack([d.mask() for d in detections]).any(0) if fired else held.moving
    with stage("r_p"):
        static_render = render_static()
        depth_render = static_render.depth.detach()
        alpha = static_render.alpha.detach()
        r_p = prediction_residual(obs.depth, depth_render, alpha, cfg.min_alpha)
        coarse = r_p.valid & (r_p.value > cfg.coarse_threshold)
    with stage("prompts"):
        regions = connected_components(coarse, 8)
        kept = regions_touching(regions, confirmed) | large_regions(regions, min_area)
        points = point_prompts(regions, confirmed)
        boxes = Boxes.empty(obs.depth.device) if segmenter.detector is None else segmenter.detector.detect(obs.rgb)
        boxes = boxes.select(boxes_touching(boxes.xyxy, confirmed))
    with stage("refiner"):
        expected = map_depth(depth_render, alpha, cfg.min_alpha)
        reach = reach_of(cfg, k)
        to_previous = lookup(obs.depth, T_pc, k)
        passed = [seen_past(to_previous, previous.depth, cfg.geometric_threshold, reach)]
        ghosts = Ghosts.none(obs.depth)
        if reference is not None:
            to_reference = lookup(obs.depth, reference.T_rc, k)
            passed.append(seen_past(to_reference, reference.obs.depth, cfg.geometric_threshold, reach))
            ghosts = gone_surfaces(obs.depth, to_reference, reference.obs, reference.surfaces(), reference.T_rc, cfg)
        surfaces = surface_segments(obs.depth, k, cfg) if surfaces is None else surfaces()
        evidence = motion_evidence(obs.depth, expected, cfg.front_margin, cfg.agree_margin, reach, ghosts, passed,
                                   surfaces)
        seeds = confirmed | kept | evidence.evident(cfg.evidence_share, min_area)
        refined = segmenter.segment(Prompts(obs.rgb, obs.depth, points, boxes, seeds, evidence))
        refined = evidence.test(refined, cfg.evidence_share)
        moving = opened(kept | refined, length_at_resolution(cfg.open_radius, k.width, k.height))
        age = torch.where(moving, 0, UNMASKED).to(torch.uint8)
        seen = moving.to(torch.uint8)
    if held is not None:
        with stage("carry"):
            carried = carried_on(obs, held, to_previous, previous.depth, cfg, moving, surfaces)
            seen = torch.where(moving, carried.seen_before.clamp(max=254) + 1, carried.seen)
            moving = moving | carried.stale
            age = torch.minimum(age, carried.age)
    return MotionMask(moving, fired, int(points.shape[0]), bool(moving.any()), age, seen,
                      length_at_resolution(cfg.dilation, k.width, k.height))
