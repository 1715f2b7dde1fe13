"""The estimated trajectory of a run: every frame's pose, its keyframe, and the run's time origin."""

import torch
from torch import Tensor

from d2gslam_warp.geometry.motion import predict_next_pose
from d2gslam_warp.geometry.se3 import se3_inverse, se3_orthonormalize


class Trajectory:
    """Camera-to-world poses of the frames processed so far, in order.

    Each frame belongs to a keyframe: the last keyframe at or before it. Bundle adjustment moves a
    keyframe, and with it the frames that belong to it (:meth:`follow`).
    """

    def __init__(self):
        self.poses_wc: list[Tensor] = []
        """[4, 4] float32 camera-to-world pose of every frame, orthonormal."""
        self.frames: list[int] = []
        """Frame index of every pose."""
        self.keyframe_of: dict[int, int] = {}
        """Frame index -> index (into the run's keyframes) of the keyframe it belongs to."""
        self.first_timestamp = 0.0
        """rgb timestamp of the first frame, seconds: the origin of the dynamic map's time."""

    def __len__(self) -> int:
        return len(self.poses_wc)

    def predicted_T_cw(self) -> Tensor:
        """[4, 4] world-to-camera constant-velocity prediction of the next frame."""
        return se3_inverse(predict_next_pose(self.poses_wc[-2:]))

    def append(self, frame: int, T_cw: Tensor) -> Tensor:
        """Record frame ``frame``'s final world-to-camera pose [4, 4]; returns its (orthonormal)
        camera-to-world pose [4, 4]."""
        T_wc = se3_orthonormalize(se3_inverse(T_cw))
        self.poses_wc.append(T_wc)
        self.frames.append(frame)
        return T_wc

    def time_of(self, timestamp: float) -> float:
        """Seconds since the first frame of a frame's rgb ``timestamp``."""
        return timestamp - self.first_timestamp

    def follow(self, motion: Tensor) -> None:
        """Move every pose with its keyframe's world-frame motion ``motion`` [K, 4, 4]."""
        self.poses_wc = [se3_orthonormalize(motion[self.keyframe_of[i]] @ T)
                         for i, T in zip(self.frames, self.poses_wc)]

    def stacked(self) -> Tensor:
        """[N, 4, 4] camera-to-world poses (detached)."""
        return torch.stack(self.poses_wc).detach()

    def state_dict(self) -> dict:
        return {"poses_wc": list(self.poses_wc), "frames": list(self.frames),
                "keyframe_of": [[f, k] for f, k in self.keyframe_of.items()], "first_timestamp": self.first_timestamp}

    def load_state_dict(self, state: dict) -> None:
        self.poses_wc = list(state["poses_wc"])
        self.frames = list(state["frames"])
        self.keyframe_of = {f: k for f, k in state["keyframe_of"]}
        self.first_timestamp = state["first_timestamp"]
