"""PNG writing shared by the generator and the run directory."""

from pathlib import Path

import cv2
import numpy as np

from d2gslam_warp.io.atomic import replaced_atomically


def write_image(path: Path, image: np.ndarray) -> None:
    """Write a PNG with OpenCV; raise OSError naming ``path`` if that fails."""
    if not cv2.imwrite(str(path), image):
        raise OSError(f"{path}: could not write image")


def write_mask_atomic(path: Path, mask: np.ndarray) -> None:
    """Write an [H, W] bool mask as an 8-bit PNG (255 = True) through a temporary file and a rename."""
    with replaced_atomically(path) as tmp:
        write_image(tmp, np.where(mask, 255, 0).astype(np.uint8))
