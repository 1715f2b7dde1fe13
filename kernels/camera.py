"""The pinhole camera as kernels read it: one struct mirroring ``d2gslam_warp.geometry.camera.Intrinsics``.

Camera frame x right, y down, z forward; pixel (u, v) = (column, row) has its centre at integer
coordinates. Every field is float32, the image size too, so a kernel reads it without a cast.
"""

import warp as wp


@wp.struct
class PinholeCamera:
    """Pinhole intrinsics of one image, float32.

    Fields: ``fx``, ``fy`` focal lengths and ``cx``, ``cy`` principal point, pixels; ``width``,
    ``height`` image size, pixels; ``near`` near plane, metres (the renderer culls nearer Gaussians).
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: float
    height: float
    near: float


@wp.func
def back_project(camera: PinholeCamera, u: float, v: float, depth: float) -> wp.vec3:
    """The camera-frame point, metres, of pixel (column ``u``, row ``v``) at ``depth`` metres."""
    return wp.vec3((u - camera.cx) / camera.fx * depth, (v - camera.cy) / camera.fy * depth, depth)
