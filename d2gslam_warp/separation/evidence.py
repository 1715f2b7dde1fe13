"""Motion evidence: which pixels show by themselves that they moved, and which surfaces do.

A pixel has evidence of its own when the frame sees it nearer than something that was seen along the
same ray before: by more than ``separation.front_margin`` nearer than the static map's render (where
the map covers the pixel), or by more than ``separation.geometric_threshold`` (the detector's)
nearer than the previous frame's or the reference frame's depth where the pixel lands in it (a pose
error over the reference frame's baseline shifts whole surfaces by centimetres). Nearer than
everything within ``separation.reach`` pixels of there (``reach_of``: 4 at 640x480, 1 at 160x120 and
below), so that a static depth edge misregistered by that much (pose or render error, rounding)
gives no evidence on its near side, while a mover that has moved by more does. Only pixels in a
square block of such pixels, 2 reach + 1 wide, count: a depth edge misregistered by more, or the
sensor's mixed pixels along it, give strips up to twice the reach thin (on the real fr1/xyz clip at
its true poses, along far edges at the top of the image). The reach is a length on the image, not a
pixel count: a pose error of a centimetre shifts an edge four times as many pixels at 640x480 as at
160x120 (at 640x480 with a one-pixel reach, the inserted clip's static desk objects were taken as
movers: precision 0.72-0.86). Seeing past where something was is no such evidence (it is the
background a mover uncovered, or a surface the map has to forget); neither is depth continuity with
a pixel that has evidence. A pixel speaks against motion only where it agrees with the map's render
(within ``separation.agree_margin``, ``agrees_with``); between that and the front margin, or farther
behind the map (the map holds something there that is not), it shows neither: the foot of a box's
face stands a few centimetres in front of what is behind it, and a map a few centimetres off makes a
whole surface look so. A surface (``surfaces.py``) carries evidence when at least
``separation.evidence_share`` of its pixels that show whether they moved (with evidence, or
agreeing) do. Every segmenter's masks go through this test: a mask region without evidence of its
own is static, however it was prompted. Pixels on a surface of the reference frame that has gone
since (``gone_surfaces``: a mover, perhaps still in the map where it was) could show evidence only
by being in front of the map; those at the gone surface's own depth, inside it, are the mover still
overlapping where it was (``Ghosts.still``), which is evidence: a static surface there would be the
gone one.
"""

from dataclasses import dataclass
from functools import cached_property

import torch
import torch.nn.functional as F
from torch import Tensor

from d2gslam_warp.config import SeparationConfig
from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.kernels import agreement
from d2gslam_warp.observation import Observation
from d2gslam_warp.render.types import expected_depth
from d2gslam_warp.resolution import length_at_resolution
from d2gslam_warp.separation.carry import Lookup, lookup
from d2gslam_warp.separation.components import Components, connected_components, covered_components, label_counts
from d2gslam_warp.separation.morphology import dilate, eroded
from d2gslam_warp.warp_interop import launch


def shares(hits: Tensor, known: Tensor) -> Tensor:
    """[K + 1] float64 ``hits`` / ``known`` ([K + 1] int64 counts per label), 0 where nothing is
    known and for label 0."""
    share = hits.double() / known.clamp(min=1).double()
    share[0] = 0.0
    return share


@dataclass
class Evidence:
    """The motion evidence of one frame.

    Attributes:
        moving: [H, W] bool pixels with evidence of their own (module docstring).
        known: [H, W] bool pixels that show whether they moved: agreeing with the static map's
            render (``agrees_with``) and not on a surface that has gone (``gone_surfaces``), or in
            ``moving``.
        surfaces: the frame's smooth surfaces (``surfaces.surface_segments``).
    """

    moving: Tensor
    known: Tensor
    surfaces: Components

    def share(self, components: Components) -> Tensor:
        """[K + 1] float64 share of each component's known pixels that have evidence (0 for a
        component without known pixels and for label 0)."""
        return shares(*self._counts(components))

    def _counts(self, components: Components) -> tuple[Tensor, Tensor]:
        """[K + 1] int64 each component's pixels with evidence and its known pixels."""
        return label_counts(components, self.moving), label_counts(components, self.known)

    @cached_property
    def _surface_counts(self) -> tuple[Tensor, Tensor]:
        """``_counts`` of the frame's surfaces, counted once for ``carried`` and ``evident``."""
        return self._counts(self.surfaces)

    def carried(self, min_share: float) -> Tensor:
        """[H, W] bool pixels on surfaces that carry evidence (at least ``min_share``)."""
        return (shares(*self._surface_counts) >= min_share)[self.surfaces.labels.long()]

    def evident(self, min_share: float, min_pixels: int) -> Tensor:
        """[H, W] bool pixels on surfaces that carry evidence (at least ``min_share``) on more than
        ``min_pixels`` pixels: a mover by its own evidence, however little it moves between frames
        (a seed of the growth without a prompt)."""
        hits, known = self._surface_counts
        keep = (shares(hits, known) >= min_share) & (hits > min_pixels)
        keep[0] = False
        return keep[self.surfaces.labels.long()]

    def test(self, mask: Tensor, min_share: float) -> Tensor:
        """[H, W] bool the 8-connected regions of ``mask`` [H, W] bool that carry evidence."""
        regions = connected_components(mask, 8, measure=False)
        return (self.share(regions) >= min_share)[regions.labels.long()]


def reach_of(cfg: SeparationConfig, intrinsics: Intrinsics) -> int:
    """``separation.reach`` (pixels at 640x480) at the size of ``intrinsics``' images, at least 1."""
    return max(1, length_at_resolution(cfg.reach, intrinsics.width, intrinsics.height))


def nearest_around(depth: Tensor, reach: int) -> Tensor:
    """[H, W] the smallest valid depth of ``depth`` [H, W] (metres, 0 = none) within ``reach``
    pixels of each pixel (a (2 reach + 1) square); +inf where there is none."""
    valid = torch.where(depth > 0, depth, torch.full_like(depth, float("inf")))
    return -F.max_pool2d(-valid[None, None], 2 * reach + 1, stride=1, padding=reach)[0, 0]


def farthest_around(depth: Tensor, reach: int) -> Tensor:
    """[H, W] the largest depth of ``depth`` [H, W] (metres, 0 = none) within ``reach`` pixels of
    each pixel; 0 where there is none."""
    return F.max_pool2d(depth[None, None], 2 * reach + 1, stride=1, padding=reach)[0, 0]


def in_front_of(depth: Tensor, reference: Tensor, margin: float, reach: int) -> Tensor:
    """[H, W] bool pixels of ``depth`` [H, W] nearer by more than ``margin`` metres than everything
    within ``reach`` pixels in ``reference`` [H, W] (metres, 0 = none, on the same pixel grid)."""
    nearest = nearest_around(reference, reach)
    return (depth > 0) & torch.isfinite(nearest) & (depth < nearest - margin)


def agrees_with(depth: Tensor, expected: Tensor, margin: float, reach: int) -> Tensor:
    """[H, W] bool pixels with observed depth ``depth`` [H, W] (metres, 0 = none) within ``margin``
    metres of the static map's ``expected`` depth [H, W] (``map_depth``) somewhere within ``reach``
    pixels where it covers: a static surface misregistered by that much still agrees along its
    edges. One Warp launch (``kernels/agreement.py``)."""
    agree = torch.empty_like(depth, dtype=torch.bool)
    launch(agreement.agree_kernel, depth.shape, depth.device, depth=depth.contiguous(), reference=expected.contiguous(),
           margin=float(margin), reach=int(reach), agree=agree)
    return agree


def in_blocks(mask: Tensor, reach: int) -> Tensor:
    """[H, W] bool the pixels of ``mask`` [H, W] bool that lie in a (2 reach + 1) square block of
    it (an opening): strips up to 2 reach pixels thin drop out."""
    return dilate(eroded(mask, reach), reach)


def map_depth(rendered_depth: Tensor, alpha: Tensor, min_alpha: float) -> Tensor:
    """[H, W] the static map's expected depth (metres) where it covers a pixel (alpha [H, W] above
    ``min_alpha``), 0 elsewhere; ``rendered_depth`` [H, W] is the alpha-weighted render."""
    covered = alpha > min_alpha
    return torch.where(covered, expected_depth(rendered_depth, alpha), torch.zeros_like(rendered_depth))


def in_front_of_map(depth: Tensor, expected: Tensor, margin: float, reach: int) -> Tensor:
    """[H, W] bool pixels the static map covers with observed depth ``depth`` [H, W] nearer by more
    than ``margin`` metres than the map's ``expected`` depth [H, W] (``map_depth``) anywhere within
    ``reach`` pixels where it covers (``in_front_of``)."""
    return (expected > 0) & in_front_of(depth, expected, margin, reach)


@dataclass
class Ghosts:
    """Where the current frame lands on surfaces of an earlier frame that have gone (``gone_surfaces``).

    Attributes:
        gone: [H, W] bool pixels landing on such a surface: the mover where it still overlaps
            its old place, or what it uncovered there.
        still: [H, W] bool those landing inside it (not on its rim, ``reach_of`` pixels wide,
            where the floor or wall it met lands too) within ``separation.front_margin`` of its
            depth: the mover still overlapping where it was.
    """

    gone: Tensor
    still: Tensor

    @classmethod
    def none(cls, depth: Tensor) -> "Ghosts":
        """No gone surfaces (no earlier frame to compare with), for a frame of depth ``depth`` [H, W]."""
        nothing = torch.zeros_like(depth, dtype=torch.bool)
        return cls(nothing, nothing)


def gone_surfaces(depth: Tensor, landing: Lookup, earlier: Observation, earlier_surfaces: Components, T_ec: Tensor,
                  cfg: SeparationConfig) -> Ghosts:
    """The pixels of the current frame (depth ``depth`` [H, W], metres) that land (``landing``:
    ``carry.lookup`` of ``depth`` through ``T_ec`` [4, 4], current camera -> earlier camera) on a
    surface of the ``earlier`` frame (``earlier_surfaces``: its ``surfaces.surface_segments``)
    that has gone: the current frame sees past at least
    ``separation.ghost_share`` of the surface's pixels, by more than
    ``separation.geometric_threshold``. Such a surface was a mover; the static map may still hold
    it where it was (a ghost: frame 0 is mapped whole), and where the mover still overlaps that
    place the frame agrees with the map, which shows nothing, but lands on the gone surface at its
    depth (``Ghosts.still``). The earlier frame's own surfaces, not the render's: a render blurs
    the crease where a mover meets the floor or the wall, and its surfaces run on into them."""
    reach = reach_of(cfg, earlier.intrinsics)
    back = lookup(earlier.depth, torch.linalg.inv(T_ec), earlier.intrinsics)
    past = seen_past(back, depth, cfg.geometric_threshold, reach)
    gone = covered_components(earlier_surfaces, past, cfg.ghost_share)[earlier_surfaces.labels.long()]
    inside = eroded(gone, reach)
    there = landing.values(earlier.depth, 0.0)
    still = landing.values(inside, False) & (there > 0) & ((landing.z - there).abs() <= cfg.front_margin)
    return Ghosts(landing.values(gone, False), still)


def seen_past(landing: Lookup, earlier_depth: Tensor, margin: float, reach: int) -> Tensor:
    """[H, W] bool pixels of the current frame that an earlier frame saw past: nearer, along its
    camera's axis, by more than ``margin`` metres than everything it saw (``earlier_depth``
    [H, W], metres, 0 = none) within ``reach`` pixels of where the pixel lands (``landing``:
    ``carry.lookup`` of the current depth into the earlier camera)."""
    nearest = landing.values(nearest_around(earlier_depth, reach), float("inf"))
    return landing.inside & torch.isfinite(nearest) & (landing.z < nearest - margin)


def seen_behind(landing: Lookup, earlier_depth: Tensor, margin: float, reach: int) -> Tensor:
    """[H, W] bool pixels of the current frame behind what an earlier frame saw: farther, along
    its camera's axis, by more than ``margin`` metres than everything it saw (``earlier_depth``
    [H, W], metres, 0 = none) within ``reach`` pixels of where the pixel lands (``landing``:
    ``carry.lookup`` of the current depth into the earlier camera). Something stood in front of
    them then: they are what a mover has uncovered since."""
    farthest = landing.values(farthest_around(earlier_depth, reach), 0.0)
    return landing.inside & (farthest > 0) & (landing.z > farthest + margin)


def motion_evidence(depth: Tensor, expected: Tensor, margin: float, agree: float, reach: int, ghosts: Ghosts,
                    seen: list[Tensor], surfaces: Components) -> Evidence:
    """The evidence of a frame (its pixels with evidence kept where they form blocks,
    ``in_blocks``).

    Args:
        depth: [H, W] float32 the frame's depth, metres, 0 = none.
        expected: [H, W] the static map's expected depth where it covers a pixel, 0 elsewhere
            (``map_depth``).
        margin: ``separation.front_margin``, metres: pixels nearer than the map by more than this
            have evidence (``in_front_of_map``).
        agree: ``separation.agree_margin``, metres: pixels within this of the map
            (``agrees_with``) speak against motion.
        reach: ``reach_of``, pixels: the registration tolerance of the comparisons and the
            blocks' size.
        ghosts: the pixels on surfaces that have gone (``gone_surfaces``), where the map may
            render a ghost: they could show evidence only by being in front of it, or by being the
            mover still there (``Ghosts.still``, evidence); agreeing with it shows nothing.
        seen: [H, W] bool masks of the pixels earlier frames saw past (``seen_past``).
        surfaces: the frame's smooth surfaces.
    """
    moving = in_front_of_map(depth, expected, margin, reach) | ghosts.still
    for past in seen:
        moving = moving | past
    moving = in_blocks(moving, reach)
    return Evidence(moving, (agrees_with(depth, expected, agree, reach) & ~ghosts.gone) | moving, surfaces)
