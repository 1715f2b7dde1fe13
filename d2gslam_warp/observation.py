"""One RGB-D frame as torch tensors on the compute device, with its camera."""

from dataclasses import dataclass

import torch
from torch import Tensor

from d2gslam_warp.data.frame import Frame
from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.render.types import Camera


@dataclass
class Observation:
    """An RGB-D frame on the compute device.

    Attributes:
        index: frame index in the sequence.
        timestamp: seconds.
        rgb: [H, W, 3] float32 RGB in [0, 1].
        depth: [H, W] float32 metres, 0 where invalid.
        intrinsics: the camera of these images.
    """

    index: int
    timestamp: float
    rgb: Tensor
    depth: Tensor
    intrinsics: Intrinsics

    @classmethod
    def from_frame(cls, frame: Frame, intrinsics: Intrinsics, device: torch.device | str) -> "Observation":
        """Upload a frame: rgb scaled to [0, 1], depth kept in metres."""
        rgb = torch.from_numpy(frame.rgb).to(device=device, dtype=torch.float32) / 255.0
        depth = torch.from_numpy(frame.depth).to(device=device, dtype=torch.float32)
        return cls(frame.index, frame.timestamp, rgb, depth, intrinsics)

    def state_dict(self) -> dict:
        """The frame as tensors and numbers (checkpoints)."""
        return {"index": self.index, "timestamp": self.timestamp, "rgb": self.rgb, "depth": self.depth,
                "intrinsics": vars(self.intrinsics).copy()}

    @classmethod
    def from_state(cls, state: dict) -> "Observation":
        return cls(state["index"], state["timestamp"], state["rgb"], state["depth"],
                   Intrinsics(**state["intrinsics"]))

    def camera(self, T_cw: Tensor) -> Camera:
        """The renderer's camera for this frame at world-to-camera pose ``T_cw`` [4, 4]."""
        return Camera(T_cw, self.intrinsics)
