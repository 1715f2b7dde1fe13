"""Retrospective frame optimisation of the dynamic map (paper Sec. 3.C, dynamic part; Sec. 3.E).

Every frame with moving content is kept in a replay buffer of the last ``dynamic.replay_frames``
such frames. After the frame's map expansion, ``dynamic.iterations`` Adam steps optimise the
dynamic Gaussians only (the static map is held fixed): a step takes the current frame on even
steps and, with ``dynamic.retrospective``, a random frame of the buffer on odd steps, renders
static and dynamic Gaussians together at that frame's pose and time, and minimises

``lambda_c L_c + lambda_d L_d + lambda_sp L_sp + lambda_mc L_mc``:

* ``L_c = (1 - w) L1 + w (1 - SSIM)`` of the hybrid colour over the whole image (w =
  ``mapping.ssim_weight``), ``L_d`` the L1 of the expected depth over pixels with valid depth;
* ``L_sp`` the mean over dynamic Gaussians of ``|v_i - mean_j v_j|`` (L2 norm), v the velocities
  ``b / c`` and j the ``dynamic.spatial_neighbours`` nearest dynamic Gaussians within
  ``dynamic.knn_radius`` at the current frame's time (found once per frame);
* ``L_mc`` the motion-consistency term: the dynamic Gaussians alone, sliced at the time of the
  buffer's next frame after the step's frame and rendered at that frame's pose, against its
  colour on its moving pixels (L1). For the current frame the next frame is not known yet, so
  the term applies to replayed frames only.

With ``dynamic.preserve_background`` (the default), the targets of each buffer frame outside its
moving region (the motion mask grown by ``dynamic.background_margin`` pixels) are the static map's
own render of that frame, not the frame (``preserved``): the static map is held fixed, so there the
dynamic Gaussians can only be fitted to change nothing. Without it, they are also fitted to what
the static map gets wrong around the mover, and spread over the background.

With ``dynamic.crop_margin`` at 0 or more, each frame is rendered and compared over the bounding
box of its moving pixels grown by that margin, not the whole image (``frame_view``; the static map
is fixed, so outside the box only dynamic Gaussians that stray there go unseen).

As in keyframe optimisation (``optimise.py``), the steps read nothing back from the device: the
renders share pair buffers, a step whose loss is not finite or whose render lost pairs is skipped
on the device, and the buffers may grow every ``CHECK_EVERY`` steps.

Three bounds keep the Gaussians to the times the buffer constrains. A new Gaussian is not drawn
before the oldest frame of the buffer it is first optimised over (``dynamic.birth_bound``, set by
``dynamic_stage``). The 4D Gaussians whose temporal weight is below ``dynamic.active_weight`` at
every buffer frame's time are held fixed (their gradients are zeroed; Adam, which normalises
gradient magnitudes, would otherwise move a nearly invisible Gaussian at full step size). After
every step the temporal scale is clamped to at most ``dynamic.max_time_sigma``.
"""

import math
from dataclasses import dataclass, replace

import torch
from torch import Tensor
from torch.utils.hooks import RemovableHandle

from d2gslam_warp.config import DynamicConfig
from d2gslam_warp.cuda_graph import StepGraph
from d2gslam_warp.gaussians.dynamic import DynamicMap
from d2gslam_warp.gaussians.static import StaticMap
from d2gslam_warp.geometry.neighbours import Neighbours, radius_neighbours
from d2gslam_warp.losses import color_loss, depth_l1
from d2gslam_warp.mapping.keyframes import COVERED_ALPHA
from d2gslam_warp.mapping.optimise import CHECK_EVERY, adam, masked_step, replayed
from d2gslam_warp.observation import Observation
from d2gslam_warp.render import Camera, PairBuffer, StaticGaussians, detached, render, slice_dynamic
from d2gslam_warp.resolution import length_at_resolution
from d2gslam_warp.separation.morphology import dilate


@dataclass
class DynamicFrame:
    """A frame with moving content: observation, world-to-camera pose [4, 4], [H, W] bool motion
    mask, and its time in seconds since the first frame."""

    obs: Observation
    T_cw: Tensor
    moving: Tensor
    time: float

    def state_dict(self) -> dict:
        return {"obs": self.obs.state_dict(), "T_cw": self.T_cw, "moving": self.moving, "time": self.time}

    @classmethod
    def from_state(cls, state: dict) -> "DynamicFrame":
        return cls(Observation.from_state(state["obs"]), state["T_cw"], state["moving"], state["time"])


MIN_CROP = 16
"""A cropped view is at least this many pixels on a side (the SSIM window is 11)."""


@dataclass
class FrameView:
    """A buffer frame as the optimisation renders it: over the whole image or a window of it.

    Attributes:
        camera: the renderer's camera of the window.
        rgb: [h, w, 3] float32 the target colour in the window, [0, 1]: the frame's (outside the
            moving region, the static map's render of it in a ``preserved`` view).
        depth: [h, w] float32 the target depth, metres (0: invalid): the frame's (likewise).
        moving: [h, w] bool its motion mask.
        time: the frame's time, seconds since the first frame (a [1] tensor in the fixed views a
            CUDA graph reads).
    """

    camera: Camera
    rgb: Tensor
    depth: Tensor
    moving: Tensor
    time: float | Tensor


def _grown(lo: int, hi: int, margin: int, size: int) -> tuple[int, int]:
    """The range [lo, hi) grown by ``margin`` on each side within [0, size), at least ``MIN_CROP`` long."""
    lo, hi = max(0, lo - margin), min(size, hi + margin)
    if hi - lo < MIN_CROP:
        length = min(MIN_CROP, size)
        lo = max(0, min((lo + hi) // 2 - length // 2, size - length))
        hi = lo + length
    return lo, hi


def frame_view(frame: DynamicFrame, margin: int) -> FrameView:
    """``frame`` over the bounding box of its moving pixels grown by ``margin`` pixels
    (``dynamic.crop_margin``; one readback); the whole image when ``margin`` is -1 or nothing moves."""
    obs = frame.obs
    k = obs.intrinsics
    if margin >= 0 and bool(frame.moving.any()):
        rows, cols = torch.nonzero(frame.moving, as_tuple=True)
        top, bottom, left, right = torch.stack([rows.min(), rows.max(), cols.min(), cols.max()]).tolist()
        (y0, y1), (x0, x1) = _grown(top, bottom + 1, margin, k.height), _grown(left, right + 1, margin, k.width)
        camera = Camera(frame.T_cw, k.cropped(x0, y0, x1 - x0, y1 - y0))
        return FrameView(camera, obs.rgb[y0:y1, x0:x1], obs.depth[y0:y1, x0:x1], frame.moving[y0:y1, x0:x1],
                         frame.time)
    return FrameView(obs.camera(frame.T_cw), obs.rgb, obs.depth, frame.moving, frame.time)


def preserved(view: FrameView, static: StaticGaussians, margin: int) -> FrameView:
    """``view`` with targets that keep the background as the static map renders it: outside its
    moving region (the motion mask grown by ``margin`` pixels) the colour is the render of
    ``static`` (held fixed) and the depth that render's expected depth where it covers the pixel
    (alpha above ``COVERED_ALPHA``), else invalid."""
    with torch.no_grad():
        backdrop = render(view.camera, static)
    region = dilate(view.moving, margin)
    covered = backdrop.alpha > COVERED_ALPHA
    depth = torch.where(covered, backdrop.expected_depth(), torch.zeros_like(view.depth))
    return replace(view, rgb=torch.where(region[..., None], view.rgb, backdrop.color),
                   depth=torch.where(region, view.depth, depth))


@dataclass
class LossTerms:
    """The weighted terms of one step's loss (scalars, differentiable)."""

    color: Tensor
    depth: Tensor
    spatial: Tensor
    motion: Tensor

    def total(self) -> Tensor:
        return self.color + self.depth + self.spatial + self.motion

    def keep_into(self, keep: Tensor, last: "LossTerms") -> None:
        """Where ``keep`` ([] bool) holds, write these terms (detached) into ``last``'s tensors, in
        place (a replayed CUDA graph updates them too)."""
        for name in ("color", "depth", "spatial", "motion"):
            old = getattr(last, name)
            torch.where(keep, getattr(self, name).detach(), old, out=old)


def hybrid_terms(static: StaticGaussians, dynamic: DynamicMap, view: FrameView, cfg: DynamicConfig,
                 ssim_weight: float, pairs: PairBuffer | None = None) -> tuple[Tensor, Tensor, Tensor | None]:
    """Weighted ``L_c`` and ``L_d`` of the render of ``static`` (held fixed: detached) and the
    dynamic Gaussians over ``view`` at its frame's time, and the render's ``fits``."""
    out = render(view.camera, static, dynamic.gaussians(), view.time, pairs=pairs)
    l_color = color_loss(out.color, view.rgb, ssim_weight)
    l_depth = depth_l1(out.expected_depth(), view.depth)
    return cfg.lambda_color * l_color, cfg.lambda_depth * l_depth, out.fits


def spatial_term(dynamic: DynamicMap, neighbours: Neighbours, at: float | None = None) -> Tensor:
    """Unweighted ``L_sp``: mean over Gaussians with neighbours of the distance between a
    Gaussian's velocity (taken from time ``at``, see ``DynamicMap.velocities``) and the mean
    velocity of its neighbours, metres per second; 0 when none has neighbours."""
    has = neighbours.found
    v = dynamic.velocities(at)
    index = neighbours.index
    # index_select, not v[index]: its backward adds into the rows (index_add_) instead of sorting
    gathered = torch.index_select(v, 0, index.clamp(min=0).reshape(-1)).reshape(*index.shape, 3)
    summed = (gathered * (index >= 0).unsqueeze(-1)).sum(dim=1)
    mean = summed / neighbours.count.clamp(min=1).unsqueeze(-1)
    distance = torch.where(has, (v - mean).norm(dim=1), torch.zeros_like(v[:, 0]))
    return distance.sum() / has.sum().clamp(min=1)


def motion_term(dynamic: DynamicMap, nxt: FrameView, pairs: PairBuffer | None = None) -> tuple[Tensor, Tensor | None]:
    """Unweighted ``L_mc``: L1 between the dynamic Gaussians alone, sliced at the time of ``nxt``
    (the next frame's view) and rendered over it, and its colour on its moving pixels; and the
    render's ``fits``."""
    out = render(nxt.camera, None, dynamic.gaussians(), nxt.time, pairs=pairs)
    moving = nxt.moving.unsqueeze(-1)
    count = nxt.moving.sum().clamp(min=1) * 3
    return torch.where(moving, (out.color - nxt.rgb).abs(), torch.zeros_like(out.color)).sum() / count, out.fits


def velocity_neighbours(dynamic: DynamicMap, time: float, cfg: DynamicConfig) -> Neighbours:
    """The ``spatial_neighbours`` nearest dynamic Gaussians of each, by their positions at ``time``."""
    with torch.no_grad():
        positions = slice_dynamic(dynamic.gaussians(), time)[0].contiguous()
    return radius_neighbours(positions, positions, cfg.knn_radius, cfg.spatial_neighbours, exclude_self=True)


def active_in_buffer(dynamic: DynamicMap, buffer: list[DynamicFrame], min_weight: float) -> Tensor:
    """[M] bool: the Gaussians whose temporal weight reaches ``min_weight`` at some buffer frame's time."""
    with torch.no_grad():
        g = dynamic.gaussians()
        sliced = torch.stack([slice_dynamic(g, frame.time)[2] for frame in buffer])
        weight = sliced.amax(dim=0) / torch.sigmoid(g.opacity_logits).clamp(min=1e-12)
    return weight >= min_weight


def hold_fixed(params: dict[str, Tensor], free: Tensor) -> list[RemovableHandle]:
    """Gradient hooks that zero the rows of every parameter tensor where ``free`` [M] bool is
    False; remove the returned handles when done."""
    def hook(grad: Tensor) -> Tensor:
        return grad * free.view(-1, *([1] * (grad.dim() - 1)))

    return [p.register_hook(hook) for p in params.values()]


def both(a: Tensor | None, b: Tensor | None) -> Tensor | None:
    """``a & b`` of two optional [] bool tensors (None counts as true)."""
    return b if a is None else a if b is None else a & b


def fixed_view(like: FrameView) -> FrameView:
    """A view of fixed tensors shaped like ``like`` (its time a [1] tensor): what a captured step
    reads, each step's view copied in with :func:`load_view`."""
    camera = Camera(torch.empty_like(like.camera.T_cw), like.camera.intrinsics)
    time = torch.zeros((1,), dtype=torch.float32, device=like.rgb.device)
    return FrameView(camera, torch.empty_like(like.rgb), torch.empty_like(like.depth), torch.empty_like(like.moving),
                     time)


def load_view(fixed: FrameView, view: FrameView) -> None:
    """Copy ``view``'s pose, images, mask and time into ``fixed``."""
    fixed.camera.T_cw.copy_(view.camera.T_cw)
    fixed.rgb.copy_(view.rgb)
    fixed.depth.copy_(view.depth)
    fixed.moving.copy_(view.moving)
    fixed.time.fill_(view.time)


class DynamicSteps:
    """The retrospective optimisation between its steps: the optimiser over the dynamic map,
    the renders' pair buffers, the neighbours of the spatial term and the gradient hooks that hold
    inactive Gaussians fixed (``close`` removes them). ``buffer[-1]`` is the current frame.

    With ``cfg.cuda_graphs`` on a CUDA map and whole-image views (``crop_margin`` -1, so every
    view has one shape) the steps are replayed from CUDA graphs (``cuda_graph.py``): one for the
    steps on the current frame, one for replayed frames (with the motion term), each reading its
    views from fixed tensors."""

    def __init__(self, static: StaticMap, dynamic: DynamicMap, buffer: list[DynamicFrame], cfg: DynamicConfig,
                 ssim_weight: float, generator: torch.Generator):
        self._dynamic, self._cfg, self._ssim_weight, self._generator = dynamic, cfg, ssim_weight, generator
        graphs = cfg.cuda_graphs and cfg.crop_margin < 0 and dynamic.device.type == "cuda"
        self.optimiser = adam(dynamic.parameters(), {
            "positions": cfg.lr_means, "times": cfg.lr_time, "log_scales": cfg.lr_scales,
            "rotors_left": cfg.lr_rotation, "rotors_right": cfg.lr_rotation, "opacity_logits": cfg.lr_opacity,
            "colors": cfg.lr_color}, capturable=graphs)
        self._now = buffer[-1].time
        self._neighbours = velocity_neighbours(dynamic, self._now, cfg) if cfg.lambda_spatial > 0 else None
        self._fixed = detached(static.gaussians())
        self._past = len(buffer) - 1 if cfg.retrospective else 0
        frames = buffer if cfg.retrospective else buffer[-1:]
        self._handles = hold_fixed(dynamic.parameters(), active_in_buffer(dynamic, frames, cfg.active_weight))
        self._max_log_time_scale = math.log(cfg.max_time_sigma)
        self._views = [frame_view(frame, cfg.crop_margin) for frame in buffer]
        if cfg.preserve_background:
            k = buffer[-1].obs.intrinsics
            margin = length_at_resolution(cfg.background_margin, k.width, k.height)
            self._views = [preserved(view, self._fixed, margin) for view in self._views]
        self.hybrid_pairs, self.motion_pairs = PairBuffer(), PairBuffer()
        nan = torch.full((), float("nan"), device=dynamic.device)
        self.last = LossTerms(*(nan.clone() for _ in range(4)))
        """The terms of the last step that ran (NaN until one has), updated in place."""
        self._fixed_views = [fixed_view(self._views[-1]) for _ in range(2)] if graphs else None
        self._graphs = self._new_graphs() if graphs else None

    @property
    def replaying(self) -> bool:
        """Whether the steps are replayed from captured CUDA graphs now (either kind)."""
        return self._graphs is not None and any(graph.captured for graph in self._graphs.values())

    def step(self, step: int) -> None:
        """Optimisation step ``step`` (the current frame or a replayed one); no host sync once the
        pair buffers are sized."""
        i = replayed(step, self._past, self._generator)
        i = len(self._views) - 1 if i is None else i
        with_motion = self._cfg.lambda_motion > 0 and i + 1 < len(self._views)
        if self._graphs is None:
            self._step_on(self._views[i], self._views[i + 1] if with_motion else None)
            return
        load_view(self._fixed_views[0], self._views[i])
        if with_motion:
            load_view(self._fixed_views[1], self._views[i + 1])
        self._graphs[with_motion]()

    def grow(self) -> None:
        """Let the pair buffers grow (one readback each); grown buffers need new graphs."""
        grown = [self.hybrid_pairs.grow(), self.motion_pairs.grow()]
        if any(grown) and self._graphs is not None:
            self._graphs = self._new_graphs()

    def close(self) -> None:
        for handle in self._handles:
            handle.remove()

    def _new_graphs(self) -> dict[bool, StepGraph]:
        view, nxt = self._fixed_views
        device = self._dynamic.device
        return {False: StepGraph(lambda: self._step_on(view, None), device),
                True: StepGraph(lambda: self._step_on(view, nxt), device)}

    def _step_on(self, view: FrameView, nxt: FrameView | None) -> Tensor:
        """One step on ``view``, with the motion term towards ``nxt`` unless None; returns [] bool
        whether it ran."""
        cfg = self._cfg
        color, depth, fits = hybrid_terms(self._fixed, self._dynamic, view, cfg, self._ssim_weight, self.hybrid_pairs)
        zero = color * 0.0
        spatial = zero if self._neighbours is None else \
            cfg.lambda_spatial * spatial_term(self._dynamic, self._neighbours, self._now)
        motion = zero
        if nxt is not None:
            l_motion, motion_fits = motion_term(self._dynamic, nxt, self.motion_pairs)
            motion, fits = cfg.lambda_motion * l_motion, both(fits, motion_fits)
        terms = LossTerms(color, depth, spatial, motion)
        ran = masked_step(self.optimiser, terms.total(), fits, self._dynamic.colors)
        with torch.no_grad():
            self._dynamic.log_scales[:, 3].clamp_(max=self._max_log_time_scale)
        terms.keep_into(ran, self.last)
        return ran


def optimise_dynamic(static: StaticMap, dynamic: DynamicMap, buffer: list[DynamicFrame], cfg: DynamicConfig,
                     ssim_weight: float, generator: torch.Generator) -> LossTerms | None:
    """Run the retrospective optimisation; ``buffer[-1]`` is the current frame. Returns the terms
    of the last step that ran (NaN if none did; None if there was nothing to optimise). A step
    whose loss is not finite is skipped."""
    if not len(dynamic) or not cfg.iterations:
        return None
    steps = DynamicSteps(static, dynamic, buffer, cfg, ssim_weight, generator)
    try:
        for step in range(cfg.iterations):
            if step and step % CHECK_EVERY == 0:
                steps.grow()
            steps.step(step)
    finally:
        steps.close()
    return steps.last
