"""The motion masks of a run while it runs: recent ones in memory, settled ones on disk.

A frame's mask can still change while the frame is among the last ``pending`` frames (mask
revision, ``separation/revise.py``, reaches back over them). Once a frame leaves that window its
mask is settled: scored against the ground-truth mask when the data has one, and written as an
8-bit PNG (255 = moving content) to ``OUT/checkpoint/masks/<rgb timestamp>.png``, so memory does
not grow with the length of the run. ``finish`` settles the rest and moves the folder to
``OUT/masks``. The store is pickled with the checkpoint; a resumed run rewrites the masks of the
frames it processes again.
"""

import shutil
from pathlib import Path

import numpy as np

from d2gslam_warp.data.frame import read_mask
from d2gslam_warp.eval.masks import mask_scores
from d2gslam_warp.io.image import write_mask_atomic

STAGING = Path("checkpoint") / "masks"
"""Folder of the settled masks inside the run directory, until the run finishes."""


class MaskStore:
    """Motion masks of the frames processed so far.

    Attributes:
        scores: mask scores (``eval.masks.mask_scores``) of every settled frame whose ground-truth
            mask shows a mover, in frame order.
        frames_with_motion: settled frames whose mask holds any pixel.
    """

    def __init__(self, out: Path, timestamps: np.ndarray, pending: int):
        """``out``: the run directory; ``timestamps``: [N] float64 rgb timestamps of the sequence
        (they name the files); ``pending``: frames whose masks revision may still change (>= 1)."""
        self.out = Path(out)
        self.timestamps = timestamps
        self.pending = pending
        self.recent: dict[int, tuple[np.ndarray, np.ndarray | None]] = {}
        """frame index -> ([H, W] bool mask, [H, W] bool ground-truth mask or None)."""
        self.scores: list[dict[str, float]] = []
        self.frames_with_motion = 0
        self.shape: tuple[int, int] | None = None
        """(H, W) of the masks."""

    def add(self, index: int, mask: np.ndarray, truth: np.ndarray | None) -> None:
        """Record frame ``index``'s [H, W] bool mask (and ground truth, None without one), then
        settle the frames that fell out of the revision window."""
        self.recent[index] = (mask, truth)
        self.shape = mask.shape
        for old in sorted(self.recent)[:-self.pending]:
            self.settle(old)

    def revise(self, index: int, mask: np.ndarray) -> None:
        """Replace frame ``index``'s mask; it must still be in the revision window."""
        if index not in self.recent:
            raise ValueError(f"frame {index}: mask already settled, revision reached too far back")
        self.recent[index] = (mask, self.recent[index][1])

    def latest(self) -> np.ndarray:
        """[H, W] bool mask of the newest frame."""
        return self.recent[max(self.recent)][0]

    def path(self, index: int, folder: Path) -> Path:
        """PNG of frame ``index`` in ``folder``."""
        return folder / f"{self.timestamps[index]:.6f}.png"

    def settle(self, index: int) -> None:
        mask, truth = self.recent.pop(index)
        if truth is not None and truth.any():
            self.scores.append(mask_scores(mask, truth))
        self.frames_with_motion += bool(mask.any())
        folder = self.out / STAGING
        folder.mkdir(parents=True, exist_ok=True)
        write_mask_atomic(self.path(index, folder), mask)

    def finish(self) -> Path:
        """Settle every frame and move the masks to ``OUT/masks``; returns that folder."""
        for index in sorted(self.recent):
            self.settle(index)
        final, staging = self.out / "masks", self.out / STAGING
        staging.mkdir(parents=True, exist_ok=True)
        if final.exists():  # an earlier attempt moved its masks there, then failed before the end
            for old in final.iterdir():
                if not (staging / old.name).exists():
                    old.replace(staging / old.name)
            shutil.rmtree(final)
        staging.replace(final)
        return final

    def read(self, index: int) -> np.ndarray:
        """[H, W] bool mask of frame ``index`` after ``finish``."""
        return read_mask(self.path(index, self.out / "masks"), self.shape)
