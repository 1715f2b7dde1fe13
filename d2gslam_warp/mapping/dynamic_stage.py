"""The dynamic mapping stage: expansion, retrospective optimisation and pruning of the 4D Gaussians.

A frame whose motion mask holds anything is first rendered from the maps as they are, to measure
how well they predicted its moving content (:class:`MovingFit`); then it enters the replay buffer,
its moving content enters the dynamic map (``dynamic_expansion``), the dynamic Gaussians are
optimised over the buffer (``dynamic_optimise``) and the nearly transparent ones are pruned.
Frames without moving content leave the dynamic map as it is.

Maturity (when the second tracking stage may use the dynamic map, ``tracking/joint.py``): the map
has been optimised over at least ``tracking.joint_min_frames`` frames with moving content and it
predicted the latest of them, before being fitted to it: the render of both maps at that frame's
tracked pose and time explained its moving pixels with valid depth to a mean colour error of at
most ``tracking.joint_max_color_error`` (L1 per channel, colours in [0, 1]) and a mean depth error
of at most ``tracking.joint_max_depth_error`` metres. That is what the second stage relies on
(the map at a time it has not been fitted to yet); it is measured on the previous frame, not on the
frame being tracked, so a poor first-stage pose cannot make a good map look immature.
"""

import math
from collections import deque
from dataclasses import asdict, dataclass

import torch
from torch import Tensor

from d2gslam_warp.config import DynamicConfig, MappingConfig, TrackingConfig
from d2gslam_warp.gaussians.dynamic import DynamicMap
from d2gslam_warp.gaussians.static import StaticMap
from d2gslam_warp.geometry.se3 import se3_inverse
from d2gslam_warp.losses import depth_l1
from d2gslam_warp.mapping.dynamic_expansion import expand_dynamic
from d2gslam_warp.mapping.dynamic_optimise import DynamicFrame, optimise_dynamic
from d2gslam_warp.observation import Observation
from d2gslam_warp.render import render


@dataclass
class MovingFit:
    """How well the maps explain a frame's moving pixels with valid depth at its pose and time.

    Attributes:
        color_error: mean absolute colour error per channel (colours in [0, 1]); inf without pixels.
        depth_error: mean absolute depth error, metres; inf without pixels.
        pixels: how many pixels were compared.
    """

    color_error: float
    depth_error: float
    pixels: int


def moving_fit(static: StaticMap, dynamic: DynamicMap, frame: DynamicFrame) -> MovingFit:
    """The :class:`MovingFit` of both maps on ``frame``'s moving pixels (inf errors while the
    dynamic map is empty)."""
    obs = frame.obs
    use = frame.moving & (obs.depth > 0)
    n = int(use.sum())
    if n == 0 or not len(dynamic):
        return MovingFit(math.inf, math.inf, 0)
    with torch.no_grad():
        out = render(obs.camera(frame.T_cw), static.gaussians(), dynamic.gaussians(), frame.time)
        color = (out.color - obs.rgb).abs().mean(dim=-1)[use].mean()
        depth = depth_l1(out.expected_depth(), obs.depth, frame.moving)
    return MovingFit(float(color), float(depth), n)


@dataclass
class DynamicUpdate:
    """What one frame did to the dynamic map, and how well the maps had predicted the frame."""

    converted: int
    added: int
    pruned: int
    loss: float
    prediction: MovingFit


class DynamicMappingStage:
    """The dynamic map and its replay buffer over one run (module docstring).

    Args:
        cfg: the ``dynamic`` settings.
        mapping: the static ``mapping`` settings (expansion thresholds, SSIM weight).
        device: the compute device.
        seed: seed of the random subsets and replayed frames.
    """

    def __init__(self, cfg: DynamicConfig, mapping: MappingConfig, device: torch.device, seed: int):
        self._cfg = cfg
        self._mapping = mapping
        self._map = DynamicMap(device)
        self._buffer: deque[DynamicFrame] = deque(maxlen=cfg.replay_frames)
        self._generator = torch.Generator().manual_seed(seed)
        self._prediction: MovingFit | None = None

    @property
    def map(self) -> DynamicMap:
        """The dynamic map (read it; the stage alone changes it)."""
        return self._map

    def update(self, static: StaticMap, obs: Observation, T_cw: Tensor, moving: Tensor, time: float) -> DynamicUpdate:
        """Map the moving content ``moving`` [H, W] bool of frame ``obs`` at world-to-camera pose
        ``T_cw`` [4, 4] and ``time`` (seconds since the first frame); the static Gaussians on it
        move from ``static`` into the dynamic map."""
        frame = DynamicFrame(obs, T_cw.detach(), moving, time)
        self._prediction = moving_fit(static, self._map, frame)
        expansion = expand_dynamic(static, self._map, obs, frame.T_cw, moving, time, self._cfg, self._mapping,
                                   self._generator, self.birth(time))
        self._buffer.append(frame)
        terms = optimise_dynamic(static, self._map, list(self._buffer), self._cfg, self._mapping.ssim_weight,
                                 self._generator)
        pruned = self._map.prune(self._cfg.prune_opacity)
        loss = float(terms.total().detach()) if terms is not None else float("nan")
        return DynamicUpdate(expansion.converted, expansion.added, pruned, loss, self._prediction)

    def birth(self, time: float) -> float:
        """Birth time of the Gaussians a frame at ``time`` adds: under ``dynamic.birth_bound`` the
        time of the oldest frame of the replay buffer they are optimised over (the buffer with
        this frame appended; ``time`` itself when it is the only one), else -inf. No frame before
        that one constrains them: those frames have left the buffer or never had moving content."""
        if not self._cfg.birth_bound:
            return -math.inf
        kept = list(self._buffer)[max(0, len(self._buffer) + 1 - self._cfg.replay_frames):]
        return kept[0].time if kept else time

    def mature(self, tracking: TrackingConfig) -> bool:
        """Whether the second tracking stage may use the map (module docstring)."""
        p = self._prediction
        return (len(self._map) > 0 and len(self._buffer) >= tracking.joint_min_frames and p is not None
                and p.color_error <= tracking.joint_max_color_error and p.depth_error <= tracking.joint_max_depth_error)

    def follow(self, motion: Tensor, keyframe_of: dict[int, int]) -> None:
        """Move the replay buffer's frames with their keyframes' world-frame motion ``motion``
        [K, 4, 4] (bundle adjustment); ``keyframe_of`` maps a frame index to its keyframe. The
        dynamic Gaussians stay: the replay buffer refits them."""
        inverse = se3_inverse(motion)
        for frame in self._buffer:
            frame.T_cw = frame.T_cw @ inverse[keyframe_of[frame.obs.index]]

    def state_dict(self) -> dict:
        return {"map": self._map.state_dict(), "buffer": [frame.state_dict() for frame in self._buffer],
                "generator": self._generator.get_state(),
                "prediction": None if self._prediction is None else asdict(self._prediction)}

    def load_state_dict(self, state: dict) -> None:
        self._map.load_state_dict(state["map"])
        self._buffer.clear()
        self._buffer.extend(DynamicFrame.from_state(frame) for frame in state["buffer"])
        self._generator.set_state(state["generator"])
        self._prediction = None if state["prediction"] is None else MovingFit(**state["prediction"])
