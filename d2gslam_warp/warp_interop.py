"""Glue between torch tensors and Warp launches: device, stream and zero-copy array views."""

import contextlib

import torch
import warp as wp


def warp_device(tensor: torch.Tensor) -> "wp.Device":
    """The Warp device of a torch tensor (initialising Warp on first use)."""
    wp.init()
    return wp.device_from_torch(tensor.device)


def view(tensor: torch.Tensor, dtype=None):
    """Zero-copy kernel argument of a torch tensor (detached), optionally read as vectors/matrices.

    Returns the array's ctypes descriptor, which ``wp.launch`` takes directly and which costs far
    less host time to build than a ``wp.array``.
    """
    return wp.from_torch(tensor.detach(), dtype=dtype, return_ctype=True)


def array(tensor: torch.Tensor, dtype=None) -> wp.array:
    """Zero-copy ``wp.array`` of a torch tensor, for Warp utilities that need one (e.g. sorting)."""
    return wp.from_torch(tensor.detach(), dtype=dtype)


def torch_stream(device: torch.device):
    """Context that makes Warp launch on torch's current stream of ``device`` (no-op on CPU)."""
    wp.init()
    if device.type == "cuda":
        return wp.ScopedStream(wp.stream_from_torch(torch.cuda.current_stream(device)))
    return contextlib.nullcontext()
