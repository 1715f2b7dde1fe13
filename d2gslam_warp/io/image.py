"""PNG writing shared by the generator and the run directory."""

import os
from pathlib import Path

import cv2
import numpy as np


def write_image(path: Path, image: np.ndarray) -> None:
    """Write a PNG with OpenCV; raise OSError naming ``path`` if that fails."""
    if not cv2.imwrite(str(path), image):
        raise OSError(f"{path}: could not write image")


def write_mask_atomic(path: Path, mask: np.ndarray) -> None:
    """Write an [H, W] bool mask as an 8-bit PNG (255 = True) through a temporary file and a rename."""
    tmp = path.with_name(f".{path.stem}.tmp.png")
    write_image(tmp, np.where(mask, 255, 0).astype(np.uint8))
    os.replace(tmp, path)
