"""Per-frame dynamic mapping: expansion, retrospective optimisation and pruning of the 4D Gaussians.

A frame whose motion mask holds anything enters the replay buffer; its moving content enters the
dynamic map (``dynamic_expansion``), the dynamic Gaussians are optimised over the buffer
(``dynamic_optimise``) and the nearly transparent ones are pruned. Frames without moving content
leave the dynamic map as it is.
"""

from collections import deque
from dataclasses import dataclass

import torch
from torch import Tensor

from d2gslam_warp.config import DynamicConfig, MappingConfig
from d2gslam_warp.gaussians.dynamic import DynamicMap
from d2gslam_warp.gaussians.static import StaticMap
from d2gslam_warp.mapping.dynamic_expansion import expand_dynamic
from d2gslam_warp.mapping.dynamic_optimise import DynamicFrame, optimise_dynamic
from d2gslam_warp.observation import Observation


@dataclass
class DynamicUpdate:
    """What one frame did to the dynamic map."""

    converted: int
    added: int
    pruned: int
    loss: float


class DynamicMapping:
    """The dynamic map and its replay buffer over one run."""

    def __init__(self, cfg: DynamicConfig, mapping: MappingConfig, device: torch.device, seed: int):
        self.cfg = cfg
        self.mapping = mapping
        self.map = DynamicMap(device)
        self.buffer: deque[DynamicFrame] = deque(maxlen=cfg.replay_frames)
        self.generator = torch.Generator().manual_seed(seed)

    def update(self, static: StaticMap, obs: Observation, T_cw: Tensor, moving: Tensor, time: float) -> DynamicUpdate:
        """Map the moving content ``moving`` [H, W] bool of frame ``obs`` at world-to-camera pose
        ``T_cw`` [4, 4] and ``time`` (seconds since the first frame)."""
        frame = DynamicFrame(obs, T_cw.detach(), moving, time)
        expansion = expand_dynamic(static, self.map, obs, frame.T_cw, moving, time, self.cfg, self.mapping,
                                   self.generator)
        self.buffer.append(frame)
        terms = optimise_dynamic(static, self.map, list(self.buffer), self.cfg, self.mapping.ssim_weight,
                                 self.generator)
        pruned = self.map.prune(self.cfg.prune_opacity)
        loss = float(terms.total().detach()) if terms is not None else float("nan")
        return DynamicUpdate(expansion.converted, expansion.added, pruned, loss)
