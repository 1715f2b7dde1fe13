"""The dynamic map as ``OUT/map/dynamic.npz``.

Keys (float32 unless noted; M Gaussians; the conventions of
:mod:`d2gslam_warp.render.types`):

* ``means`` [M, 4]: x, y, z world metres, t seconds since the first frame;
* ``log_scales`` [M, 4]: log standard deviations over (x, y, z, t) of the unrotated Gaussian;
* ``rotors_left``, ``rotors_right`` [M, 4]: quaternions (w, x, y, z) of the 4D rotation ``v -> l v r``;
* ``opacity_logits`` [M]: peak opacity = sigmoid(logit);
* ``colors`` [M, 3]: RGB in [0, 1];
* ``births`` [M] (optional; absent in files of earlier versions: every Gaussian at every time):
  the earliest time each is drawn, seconds (-inf: at every time);
* ``time_origin`` [] float64: the first frame's timestamp, seconds (t = timestamp - time_origin).
"""

from pathlib import Path

import numpy as np
import torch

from d2gslam_warp.errors import InputError
from d2gslam_warp.io.atomic import replaced_atomically
from d2gslam_warp.render import DYNAMIC_SHAPES, DynamicGaussians


def write_dynamic_npz(path: str | Path, gaussians: DynamicGaussians, time_origin: float) -> None:
    """Write the dynamic Gaussians (any device) to ``path``, atomically (temporary file, rename)."""
    arrays = {f: getattr(gaussians, f).detach().cpu().numpy().astype(np.float32) for f in DYNAMIC_SHAPES}
    if gaussians.births is not None:
        arrays["births"] = gaussians.births.detach().cpu().numpy().astype(np.float32)
    with replaced_atomically(path) as tmp:
        np.savez(tmp, time_origin=np.float64(time_origin), **arrays)


def read_dynamic_npz(path: str | Path, device: torch.device | str = "cpu") -> tuple[DynamicGaussians, float]:
    """Read a file written by :func:`write_dynamic_npz`; returns the Gaussians on ``device`` and
    the time origin.

    Raises:
        InputError: unreadable file, a missing key, or an array of the wrong shape.
    """
    try:
        data = np.load(path)
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: not a readable .npz file ({exc})") from None
    with data:
        missing = [k for k in (*DYNAMIC_SHAPES, "time_origin") if k not in data.files]
        if missing:
            raise InputError(f"{path}: missing key {missing[0]!r}")
        m = data["means"].shape[0] if data["means"].ndim == 2 else -1
        tensors = {}
        for field, tail in DYNAMIC_SHAPES.items():
            a = data[field]
            if a.shape != (m, *tail):
                raise InputError(f"{path}: {field} has shape {a.shape}, expected {(max(m, 0), *tail)}")
            tensors[field] = torch.from_numpy(a.astype(np.float32)).to(device)
        if "births" in data.files:
            births = data["births"]
            if births.shape != (max(m, 0),):
                raise InputError(f"{path}: births has shape {births.shape}, expected {(max(m, 0),)}")
            tensors["births"] = torch.from_numpy(births.astype(np.float32)).to(device)
        return DynamicGaussians(**tensors), float(data["time_origin"])
