"""The static mapping stage: the static map of 3D Gaussians and the keyframes it is fitted to.

The first frame seeds the map (it is taken to be static). A later frame that tracked becomes a
keyframe when it moved far enough from the last one, the map covers too little of it, or enough
frames passed (``keyframes.py``); the map then grows where it does not explain the frame's static
pixels (``expansion.py``), the surfaces of earlier keyframes that the new one sees through leave
them and the map (``separation/vanished.py``), and, after bundle adjustment, the keyframe window
is optimised (``optimise.py``) and pruned. Keyframes beyond the reach of optimisation and mask
revision are retired (they keep their index and pose only).
"""

import torch
from torch import Tensor

from d2gslam_warp.config import MappingConfig, SeparationConfig
from d2gslam_warp.gaussians.static import StaticMap
from d2gslam_warp.geometry.se3 import se3_inverse
from d2gslam_warp.mapping.expansion import add_at_rate, unobserved_pixels
from d2gslam_warp.mapping.keyframes import COVERED_ALPHA, Keyframe, is_keyframe
from d2gslam_warp.mapping.optimise import optimise_map
from d2gslam_warp.observation import Observation
from d2gslam_warp.render import RenderOutput, render
from d2gslam_warp.resolution import area_at_resolution, length_at_resolution
from d2gslam_warp.separation.morphology import dilate
from d2gslam_warp.separation.motion_mask import MotionMask
from d2gslam_warp.separation.stage import RevisedMask
from d2gslam_warp.separation.vanished import on_vanished_surface, vanished_pixels


class StaticMappingStage:
    """The static map and the keyframes of a run (module docstring).

    Args:
        cfg: the ``mapping`` settings.
        separation: the ``separation`` settings (when separation is on, vanished surfaces are
            removed with its thresholds).
        device: the compute device.
        seed: seed of the random subsampling and keyframe sampling.
    """

    def __init__(self, cfg: MappingConfig, separation: SeparationConfig, device: torch.device, seed: int):
        self._cfg = cfg
        self._separation = separation
        self._map = StaticMap(device)
        self._keyframes: list[Keyframe] = []
        self._frames_since_keyframe = 0
        self._generator = torch.Generator().manual_seed(seed)

    @property
    def map(self) -> StaticMap:
        """The static map (the dynamic stage moves the Gaussians on moving content out of it)."""
        return self._map

    @property
    def keyframes(self) -> tuple[Keyframe, ...]:
        """The keyframes so far, oldest first (read them; the stage alone changes them)."""
        return tuple(self._keyframes)

    def render(self, obs: Observation, T_cw: Tensor) -> RenderOutput:
        """The static map rendered (without gradients) at world-to-camera ``T_cw`` [4, 4]."""
        with torch.no_grad():
            return render(obs.camera(T_cw), self._map.gaussians())

    def keyframe_poses_wc(self) -> Tensor:
        """[K, 4, 4] camera-to-world pose of every keyframe."""
        return se3_inverse(torch.stack([kf.T_cw for kf in self._keyframes]))

    def seed(self, obs: Observation, T_cw: Tensor) -> None:
        """Seed the map from every pixel of the first frame (one in ``mapping.init_downsample``)."""
        self._add(obs, T_cw, torch.ones_like(obs.depth, dtype=torch.bool), self._cfg.init_downsample)

    def is_keyframe(self, obs: Observation, T_cw: Tensor, mask: MotionMask) -> bool:
        """Whether the tracked frame at ``T_cw`` [4, 4] is a keyframe; if so the map grows where
        it sees new static surface."""
        m = self._cfg
        rendered = self.render(obs, T_cw)
        excluded = mask.excluded()
        valid = (obs.depth > 0) & ~excluded
        covered = rendered.alpha.detach() > COVERED_ALPHA
        coverage = float(covered[valid].float().mean()) if bool(valid.any()) else 0.0
        if not is_keyframe(T_cw, self._keyframes[-1].T_cw, coverage, self._frames_since_keyframe + 1, m):
            return False
        candidates = unobserved_pixels(rendered, obs, m.unobserved_alpha, m.new_surface_margin) & ~excluded
        self._add(obs, T_cw, candidates, m.expand_downsample)
        return True

    def add_keyframe(self, obs: Observation, T_cw: Tensor, mask: MotionMask) -> Keyframe:
        """Make the frame the newest keyframe and take out of the window's keyframes and the map
        the surfaces it sees through; returns the keyframe."""
        keyframe = Keyframe(obs.index, obs, T_cw, ~mask.excluded() if mask.masked else None)
        self._keyframes.append(keyframe)
        self._forget_vanished()
        return keyframe

    def optimise(self, oldest_revisable: int) -> None:
        """Optimise the map over the newest keyframe's window, prune it, and retire the keyframes
        that neither optimisation nor mask revision (frames from ``oldest_revisable`` on) reach."""
        optimise_map(self._map, self._keyframes, self._cfg, self._generator)
        self._map.prune(self._cfg.prune_opacity, self._cfg.prune_scale)
        for kf in self._keyframes[:-1 - self._cfg.window]:
            if kf.obs is not None and kf.index < oldest_revisable:
                kf.retire()
        self._frames_since_keyframe = 0

    def skip(self) -> None:
        """The frame is not a keyframe."""
        self._frames_since_keyframe += 1

    def unmap(self, revised: list[RevisedMask]) -> None:
        """Take the pixels that mask revision added out of the static pixels of the keyframes among
        the revised frames, and the Gaussians on them out of the map."""
        if not revised:
            return
        by_index = {kf.index: kf for kf in self._keyframes if kf.obs is not None}
        remove = torch.zeros(len(self._map), dtype=torch.bool, device=self._map.device)
        for frame in revised:
            if frame.index in by_index:
                remove |= self._unmap(by_index[frame.index], frame.added)
        self._map.keep(~remove)

    def follow(self, motion: Tensor) -> None:
        """Move the keyframes and their Gaussians with the keyframes' world-frame motion ``motion``
        [K, 4, 4] (bundle adjustment)."""
        inverse = se3_inverse(motion)
        for k, kf in enumerate(self._keyframes):
            kf.T_cw = kf.T_cw @ inverse[k]
        self._map.follow(motion)

    def _add(self, obs: Observation, T_cw: Tensor, candidates: Tensor, downsample_640: int) -> None:
        """Seed Gaussians at a share of the ``candidates`` [H, W] bool pixels of the frame at
        ``T_cw``, the keyframe about to be added: one in ``downsample_640`` at 640x480, scaled with
        the image area, within the map's size cap."""
        add_at_rate(self._map, obs, se3_inverse(T_cw), candidates, downsample_640, self._cfg, self._generator,
                    anchor=len(self._keyframes))

    def _forget_vanished(self) -> None:
        sep = self._separation
        if not sep.enabled:
            return
        new = self._keyframes[-1]
        k = new.obs.intrinsics
        radius = length_at_resolution(sep.dilation, k.width, k.height)
        min_area = area_at_resolution(sep.min_area, k.width, k.height)
        remove = torch.zeros(len(self._map), dtype=torch.bool, device=self._map.device)
        for kf in self._keyframes[-1 - self._cfg.window:-1]:
            gone = vanished_pixels(kf.obs.depth, new.obs.depth, new.T_cw @ se3_inverse(kf.T_cw), k,
                                   sep.geometric_threshold, min_area)
            if bool(gone.any()):
                remove |= self._unmap(kf, dilate(gone, radius))
        self._map.keep(~remove)

    def _unmap(self, kf: Keyframe, pixels: Tensor) -> Tensor:
        """Take ``pixels`` [H, W] bool out of the keyframe's static pixels; returns [N] bool the
        Gaussians lying on the keyframe's surface there (within ``geometric_threshold``)."""
        static = kf.static_pixels if kf.static_pixels is not None else torch.ones_like(pixels)
        kf.static_pixels = static & ~pixels
        return on_vanished_surface(self._map.means.detach(), kf.T_cw, kf.obs.depth, pixels, kf.obs.intrinsics,
                                   self._separation.geometric_threshold)

    def state_dict(self) -> dict:
        return {"map": self._map.state_dict(), "keyframes": [kf.state_dict() for kf in self._keyframes],
                "frames_since_keyframe": self._frames_since_keyframe, "generator": self._generator.get_state()}

    def load_state_dict(self, state: dict) -> None:
        self._map.load_state_dict(state["map"])
        self._keyframes = [Keyframe.from_state(kf) for kf in state["keyframes"]]
        self._frames_since_keyframe = state["frames_since_keyframe"]
        self._generator.set_state(state["generator"])
