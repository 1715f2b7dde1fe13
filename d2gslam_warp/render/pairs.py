"""Room for the (tile, Gaussian) pairs of an optimisation loop's renders, so that a render in the
loop reads nothing back from the device.

Binning needs the number of pairs to size its sort. A render without a :class:`PairBuffer` reads
that count back (a host sync); a loop of renders shares one buffer instead. Its first render
reads the count once and sets the capacity to ``headroom`` times it; every later render bins at
most ``capacity`` pairs (padding the rest) and says on the device whether all of them fitted
(``RenderOutput.fits``), so the loop can skip the optimiser step of a render that lost pairs.
:meth:`PairBuffer.grow`, called every few steps, reads the largest count seen and enlarges the
capacity after an overflow.
"""

import math

import torch
from torch import Tensor

HEADROOM = 1.5
"""Default capacity as a multiple of the largest pair count seen."""


class PairBuffer:
    """The pair capacity of one loop's renders (module docstring).

    Args:
        headroom: capacity as a multiple of the largest pair count seen, at least 1.
    """

    def __init__(self, headroom: float = HEADROOM):
        if not headroom >= 1.0:
            raise ValueError(f"headroom: at least 1, got {headroom}")
        self._headroom = headroom
        self.capacity = 0
        """Pairs a render may bin; 0 until the first render has counted them."""
        self._needed: Tensor | None = None

    def sized(self, count: int) -> None:
        """Called by the first render with its exact pair ``count``: sets the capacity from it."""
        self.capacity = self._room(count)

    def record(self, count: Tensor) -> Tensor:
        """Called by a render with its pair ``count`` ([] int32, on the device): keeps the largest
        seen (in place, in one tensor, so that a replayed CUDA graph keeps it too) and returns []
        bool whether the render's pairs fitted."""
        if self._needed is None:
            self._needed = torch.zeros_like(count)
        torch.maximum(self._needed, count, out=self._needed)
        return count <= self.capacity

    def grow(self) -> bool:
        """One readback: the capacity grows to fit the largest pair count seen with the headroom;
        returns whether it had to (a render since the last call lost pairs)."""
        if self._needed is None:
            return False
        needed = int(self._needed)
        self._needed.zero_()
        if needed <= self.capacity:
            return False
        self.capacity = self._room(needed)
        return True

    def _room(self, count: int) -> int:
        return max(1, math.ceil(self._headroom * count))
