"""The compute device a command asks for: checked once, at the command line's boundary."""

import re

import torch

from d2gslam_warp.errors import InputError


def check_device(device: str, option: str) -> None:
    """Raise InputError naming ``option`` (e.g. ``run.device``, ``--device``) unless ``device`` is
    ``cpu``, ``cuda`` or ``cuda:N`` and, for CUDA, torch sees that device."""
    cuda = re.fullmatch(r"cuda(?::(\d+))?", device)
    if device != "cpu" and not cuda:
        raise InputError(f"{option}: must be 'cpu', 'cuda' or 'cuda:N', got {device!r}")
    if cuda and int(cuda[1] or 0) >= torch.cuda.device_count():
        raise InputError(f"{option}: {device} requested but torch sees {torch.cuda.device_count()} CUDA "
                         f"device(s)")
