"""Constant-velocity motion model for predicting the next camera pose."""

from collections.abc import Sequence

from torch import Tensor

from d2gslam_warp.geometry.se3 import se3_compose, se3_inverse


def predict_constant_velocity(T_wc_prev: Tensor, T_wc_prev2: Tensor) -> Tensor:
    """Apply the last inter-frame motion once more.

    The motion from frame i-2 to frame i-1, expressed in the camera frame of i-2, is
    ``T_c2c1 = inv(T_wc_prev2) @ T_wc_prev``; the prediction for frame i is
    ``T_wc_prev @ T_c2c1``. A camera on a constant screw motion (a fixed body-frame twist per
    frame) is predicted exactly.

    Args:
        T_wc_prev: [..., 4, 4] camera-to-world pose of frame i-1.
        T_wc_prev2: [..., 4, 4] camera-to-world pose of frame i-2.

    Returns:
        [..., 4, 4] predicted camera-to-world pose of frame i, dtype of the inputs.
    """
    motion = se3_compose(se3_inverse(T_wc_prev2), T_wc_prev)
    return se3_compose(T_wc_prev, motion)


def predict_next_pose(history: Sequence[Tensor]) -> Tensor:
    """Constant-velocity prediction from the poses tracked so far.

    Args:
        history: camera-to-world poses, each [..., 4, 4], oldest first; at least one.

    Returns:
        [..., 4, 4] predicted camera-to-world pose of the next frame: the last pose itself when
        only one is known, else ``predict_constant_velocity(history[-1], history[-2])``.

    Raises:
        ValueError: ``history`` is empty.
    """
    if not history:
        raise ValueError("predict_next_pose needs at least one previous pose")
    if len(history) == 1:
        return history[-1]
    return predict_constant_velocity(history[-1], history[-2])
