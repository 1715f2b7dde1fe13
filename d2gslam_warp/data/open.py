"""Open an input folder the way a run config says."""

from pathlib import Path

from d2gslam_warp.config import CameraConfig, DataConfig
from d2gslam_warp.data.bonn import open_bonn_sequence
from d2gslam_warp.data.frame import Sequence
from d2gslam_warp.data.tum import open_tum_sequence
from d2gslam_warp.geometry.camera import Intrinsics


def intrinsics_from_config(camera: CameraConfig) -> Intrinsics | None:
    """Intrinsics given in the config, or None when the camera section is left empty."""
    if camera.fx is None:
        return None
    return Intrinsics(camera.fx, camera.fy, camera.cx, camera.cy, camera.width, camera.height,
                      distortion=tuple(camera.distortion))


def open_sequence(folder: str | Path, data: DataConfig, camera: CameraConfig) -> Sequence:
    """The sequence in ``folder`` read with ``data.format``'s reader and the config's options."""
    opener = open_bonn_sequence if data.format == "bonn" else open_tum_sequence
    return opener(folder, intrinsics=intrinsics_from_config(camera), max_dt=data.max_dt,
                  depth_scale=data.depth_scale, stride=data.stride, max_frames=data.max_frames,
                  scale=data.scale, gt_max_gap=data.gt_max_gap)
