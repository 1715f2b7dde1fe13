"""The motion masks of a run while it runs: recent ones in memory, settled ones on disk.

A frame's mask can still change while the frame is among the last ``pending`` frames (mask
revision, ``separation/revise.py``, reaches back over them). Once a frame leaves that window its
mask is settled: written as an 8-bit PNG (255 = moving content) to
``OUT/checkpoint/masks/<rgb timestamp>.png`` and handed back to the caller (who scores it), so
memory does not grow with the length of the run. ``finish`` settles the rest and moves the folder
to ``OUT/masks``. A resumed run rewrites the masks of the frames it processes again.
"""

import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from d2gslam_warp.data.frame import read_mask
from d2gslam_warp.io.image import write_mask_atomic

STAGING = Path("checkpoint") / "masks"
"""Folder of the settled masks inside the run directory, until the run finishes."""


@dataclass
class SettledMask:
    """A frame's final mask: its index, [H, W] bool mask and [H, W] bool ground truth (or None)."""

    index: int
    mask: np.ndarray
    truth: np.ndarray | None


class MaskStore:
    """Motion masks of the frames processed so far.

    Args:
        out: the run directory.
        timestamps: [N] float64 rgb timestamps of the sequence (they name the files).
        pending: frames whose masks revision may still change (>= 1).
    """

    def __init__(self, out: Path, timestamps: np.ndarray, pending: int):
        self.out = Path(out)
        self.timestamps = timestamps
        self.pending = pending
        self.recent: dict[int, tuple[np.ndarray, np.ndarray | None]] = {}
        """frame index -> ([H, W] bool mask, [H, W] bool ground-truth mask or None)."""
        self.shape: tuple[int, int] | None = None
        """(H, W) of the masks."""

    def add(self, index: int, mask: np.ndarray, truth: np.ndarray | None) -> list[SettledMask]:
        """Record frame ``index``'s [H, W] bool mask (and ground truth, None without one); returns
        the frames that fell out of the revision window, now settled."""
        self.recent[index] = (mask, truth)
        self.shape = mask.shape
        return [self.settle(old) for old in sorted(self.recent)[:-self.pending]]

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

    def settle(self, index: int) -> SettledMask:
        mask, truth = self.recent.pop(index)
        folder = self.out / STAGING
        folder.mkdir(parents=True, exist_ok=True)
        write_mask_atomic(self.path(index, folder), mask)
        return SettledMask(index, mask, truth)

    def finish(self) -> list[SettledMask]:
        """Settle every frame and move the masks to ``OUT/masks``; returns the frames settled now."""
        settled = [self.settle(index) for index in sorted(self.recent)]
        final, staging = self.out / "masks", self.out / STAGING
        staging.mkdir(parents=True, exist_ok=True)
        if final.exists():  # an earlier attempt moved its masks there, then failed before the end
            for old in final.iterdir():
                if not (staging / old.name).exists():
                    old.replace(staging / old.name)
            shutil.rmtree(final)
        staging.replace(final)
        return settled

    def read(self, index: int) -> np.ndarray:
        """[H, W] bool mask of frame ``index`` after ``finish``."""
        return read_mask(self.path(index, self.out / "masks"), self.shape)

    def state_dict(self) -> dict:
        """The masks in the revision window (the settled ones are files)."""
        def tensor(a: np.ndarray | None) -> torch.Tensor | None:
            return None if a is None else torch.from_numpy(a)

        return {"recent": [[index, tensor(mask), tensor(truth)] for index, (mask, truth) in self.recent.items()],
                "shape": None if self.shape is None else list(self.shape)}

    def load_state_dict(self, state: dict) -> None:
        self.recent = {index: (mask.numpy(), None if truth is None else truth.numpy())
                       for index, mask, truth in state["recent"]}
        self.shape = None if state["shape"] is None else tuple(state["shape"])
