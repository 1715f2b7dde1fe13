"""A step function replayed as a CUDA graph.

An optimisation step that reads nothing back from the device and keeps its shapes can be
captured once and replayed: the replay launches every kernel of the step (forward, backward and
optimiser) in one call, without the Python and launch overhead that otherwise bounds a step at
640x480. :class:`StepGraph` runs the step eagerly for its first calls (on a side stream, as graph
capture requires), then captures it and replays it from then on. The step takes no arguments: it
reads tensors whose storage stays the same, into which the caller copies each step's inputs, and
its returned tensor is overwritten by every replay.
"""

from collections.abc import Callable

import torch
from torch import Tensor

from d2gslam_warp.warp_interop import warp_capture

WARMUP = 2
"""Eager calls before the capture (they size the renders' pair buffers and the optimiser state)."""


class StepGraph:
    """``fn`` run eagerly ``WARMUP`` times, then captured and replayed (module docstring).

    Args:
        fn: the step; no arguments, returns a tensor. Its Python code runs only while eager and
            during the capture, so it may not decide anything from values that change later.
        device: the CUDA device it runs on.
    """

    def __init__(self, fn: Callable[[], Tensor], device: torch.device):
        if device.type != "cuda":
            raise ValueError(f"CUDA graphs need a CUDA device, got {device}")
        self._fn, self._device = fn, device
        self._eager = 0
        self._graph: torch.cuda.CUDAGraph | None = None
        self._out: Tensor | None = None

    @property
    def captured(self) -> bool:
        """Whether the step is replayed from a graph now."""
        return self._graph is not None

    def __call__(self) -> Tensor:
        if self._graph is not None:
            self._graph.replay()
            return self._out
        if self._eager < WARMUP:
            self._eager += 1
            current = torch.cuda.current_stream(self._device)
            side = torch.cuda.Stream(self._device)
            side.wait_stream(current)
            with torch.cuda.stream(side):
                out = self._fn()
            current.wait_stream(side)
            return out
        graph = torch.cuda.CUDAGraph()
        with torch.cuda.graph(graph, capture_error_mode="thread_local"), warp_capture(self._device):
            self._out = self._fn()
        self._graph = graph
        graph.replay()
        return self._out
