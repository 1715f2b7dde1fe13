"""The dynamic map as ``OUT/map/dynamic.npz``.

Keys (float32 unless noted; M Gaussians; the conventions of
:mod:`d2gslam_warp.render.types`):

* ``means`` [M, 4]: x, y, z world metres, t seconds since the first frame;
* ``log_scales`` [M, 4]: log standard deviations over (x, y, z, t) of the unrotated Gaussian;
* ``rotors_left``, ``rotors_right`` [M, 4]: quaternions (w, x, y, z) of the 4D rotation ``v -> l v r``;
* ``opacity_logits`` [M]: peak opacity = sigmoid(logit);
* ``colors`` [M, 3]: RGB in [0, 1];
* ``births`` [M] (optional; absent in files of earlier versions: every Gaussian at every time):
  the earliest time each is drawn, seconds (``ALWAYS``, the lowest float32, and -inf in earlier
  files: at every time);
* ``time_origin`` [] float64: the first frame's timestamp, seconds (t = timestamp - time_origin).

Every value in the file is finite: a Gaussian with a non-finite parameter is left out when the
file is written, and a file holding one is refused when it is read.
"""

import zipfile
from pathlib import Path

import numpy as np
import torch

from d2gslam_warp.errors import InputError
from d2gslam_warp.io.atomic import replaced_atomically
from d2gslam_warp.render import DYNAMIC_SHAPES, DynamicGaussians

ALWAYS = float(np.finfo(np.float32).min)
"""The birth time written for a Gaussian drawn at every time (-inf in memory)."""


def write_dynamic_npz(path: str | Path, gaussians: DynamicGaussians, time_origin: float) -> int:
    """Write the dynamic Gaussians (any device) to ``path``, atomically (temporary file, rename),
    leaving out those with a non-finite parameter; returns how many were left out."""
    arrays = {f: getattr(gaussians, f).detach().cpu().numpy().astype(np.float32) for f in DYNAMIC_SHAPES}
    if gaussians.births is not None:
        births = gaussians.births.detach().cpu().numpy().astype(np.float32)
        arrays["births"] = np.where(births == -np.inf, np.float32(ALWAYS), births)
    keep = np.ones(len(arrays["means"]), bool)
    for a in arrays.values():
        keep &= np.isfinite(a).all(axis=tuple(range(1, a.ndim)))
    if not np.isfinite(time_origin):
        raise ValueError(f"{path}: the time origin must be finite, got {time_origin}")
    with replaced_atomically(path) as tmp:
        np.savez(tmp, time_origin=np.float64(time_origin), **{k: a[keep] for k, a in arrays.items()})
    return int((~keep).sum())


def read_dynamic_npz(path: str | Path, device: torch.device | str = "cpu") -> tuple[DynamicGaussians, float]:
    """Read a file written by :func:`write_dynamic_npz`; returns the Gaussians on ``device`` and
    the time origin.

    Raises:
        InputError: unreadable file, a missing key, or an array of the wrong shape.
    """
    try:
        with np.load(path) as data:
            return _dynamic_from_npz(path, data, device)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise InputError(f"{path}: not a readable .npz file ({type(exc).__name__}: {exc})") from None


def _dynamic_from_npz(path: str | Path, data, device: torch.device | str) -> tuple[DynamicGaussians, float]:
    missing = [k for k in (*DYNAMIC_SHAPES, "time_origin") if k not in data.files]
    if missing:
        raise InputError(f"{path}: missing key {missing[0]!r}")
    m = data["means"].shape[0] if data["means"].ndim == 2 else -1
    arrays = {}
    for field, tail in DYNAMIC_SHAPES.items():
        a = data[field]
        if a.shape != (m, *tail):
            raise InputError(f"{path}: {field} has shape {a.shape}, expected {(max(m, 0), *tail)}")
        arrays[field] = a.astype(np.float32)
    if "births" in data.files:
        births = data["births"].astype(np.float32)
        if births.shape != (max(m, 0),):
            raise InputError(f"{path}: births has shape {births.shape}, expected {(max(m, 0),)}")
        arrays["births"] = np.where(births <= ALWAYS, np.float32(-np.inf), births)
    time_origin = data["time_origin"]
    if time_origin.shape != () or not np.isfinite(time_origin):
        raise InputError(f"{path}: time_origin must be one finite number, got {time_origin!r}")
    for field, a in arrays.items():
        finite = np.isfinite(a) | ((a == -np.inf) if field == "births" else False)
        if not finite.all():
            raise InputError(f"{path}: {field} holds non-finite values")
    tensors = {field: torch.from_numpy(a).to(device) for field, a in arrays.items()}
    return DynamicGaussians(**tensors), float(time_origin)
