"""Static Gaussians as PLY files in the layout of the original 3D Gaussian splatting code.

The file is ``binary_little_endian 1.0`` with one ``vertex`` element per Gaussian and these
float32 properties, in order::

    x y z nx ny nz f_dc_0 f_dc_1 f_dc_2 opacity scale_0 scale_1 scale_2 rot_0 rot_1 rot_2 rot_3

* ``x y z``: mean, world metres; ``nx ny nz``: zeros (unused, kept for viewers).
* ``f_dc_*``: degree-0 spherical-harmonic coefficient of each RGB channel,
  ``(rgb - 0.5) / SH_C0``, so that a viewer evaluating ``0.5 + SH_C0 f_dc`` shows the colour.
* ``opacity``: logit of the opacity; ``scale_*``: log standard deviations, log-metres;
  ``rot_*``: quaternion (w, x, y, z), not necessarily unit.

The reader also accepts files with further vertex properties (such as the ``f_rest_*``
coefficients of higher SH degrees, which it ignores) and with any numeric property types.
"""

import os
from pathlib import Path

import numpy as np
import torch

from d2gslam_warp.errors import InputError
from d2gslam_warp.io.atomic import replaced_atomically

SH_C0 = 0.28209479177387814
"""Degree-0 real spherical harmonic, ``1 / (2 sqrt(pi))``."""

PROPERTIES = ("x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2", "opacity",
              "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3")
"""Vertex properties written, in file order."""

REQUIRED = tuple(name for name in PROPERTIES if name not in ("nx", "ny", "nz"))
"""Vertex properties a file must have to be read (the normals are optional)."""

_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "<i2", "int16": "<i2",
              "ushort": "<u2", "uint16": "<u2", "int": "<i4", "int32": "<i4", "uint": "<u4", "uint32": "<u4",
              "float": "<f4", "float32": "<f4", "double": "<f8", "float64": "<f8"}
"""PLY scalar type names and their little-endian numpy codes."""

_MAX_HEADER_LINES = 10_000
"""Header lines read before a file without ``end_header`` is rejected."""


def _as_float32(name: str, value, shape: tuple[int | None, ...]) -> np.ndarray:
    """``value`` (numpy or torch) as a float32 numpy array, checked against ``shape`` (None: any)."""
    if isinstance(value, torch.Tensor):
        value = value.detach().cpu().numpy()
    array = np.asarray(value, dtype=np.float32)
    if array.ndim != len(shape) or any(want is not None and got != want for got, want in zip(array.shape, shape)):
        raise ValueError(f"{name}: expected shape {shape}, got {array.shape}")
    return array


def _vertex_dtype(names) -> np.dtype:
    """Packed structured dtype with one little-endian float32 field per name."""
    return np.dtype([(name, "<f4") for name in names])


def _header(count: int) -> bytes:
    """PLY header for ``count`` vertices with the properties of :data:`PROPERTIES`."""
    lines = ["ply", "format binary_little_endian 1.0", f"element vertex {count}"]
    lines += [f"property float {name}" for name in PROPERTIES]
    lines.append("end_header")
    return ("\n".join(lines) + "\n").encode("ascii")


def _write_bytes_atomic(path: Path, chunks: list[bytes]) -> None:
    """Write ``chunks`` to ``path`` through a temporary file in the same folder and a rename."""
    with replaced_atomically(path) as tmp, open(tmp, "wb") as f:
        for chunk in chunks:
            f.write(chunk)


def write_gaussians_ply(path: str | os.PathLike, means, log_scales, quats, opacity_logits, colors) -> int:
    """Write static Gaussians (numpy arrays or torch tensors) as a 3DGS PLY file, atomically,
    leaving out those with a non-finite parameter; returns how many were left out.

    Args:
        path: destination file; replaced only once the new file is complete.
        means: [N, 3] world positions, metres.
        log_scales: [N, 3] log standard deviations, log-metres.
        quats: [N, 4] rotations (w, x, y, z).
        opacity_logits: [N] opacity logits.
        colors: [N, 3] RGB, nominally in [0, 1].
    """
    means = _as_float32("means", means, (None, 3))
    n = means.shape[0]
    log_scales = _as_float32("log_scales", log_scales, (n, 3))
    quats = _as_float32("quats", quats, (n, 4))
    opacity_logits = _as_float32("opacity_logits", opacity_logits, (n,))
    colors = _as_float32("colors", colors, (n, 3))
    f_dc = ((colors.astype(np.float64) - 0.5) / SH_C0).astype(np.float32)
    columns = np.concatenate([means, np.zeros((n, 3), np.float32), f_dc, opacity_logits[:, None], log_scales, quats],
                             axis=1)
    columns = columns[np.isfinite(columns).all(axis=1)]
    vertices = np.ascontiguousarray(columns).view(_vertex_dtype(PROPERTIES)).reshape(len(columns))
    _write_bytes_atomic(Path(path), [_header(len(columns)), vertices.tobytes()])
    return n - len(columns)


def _fields_dtype(path: Path, fields: list[tuple[str, str]]) -> np.dtype:
    """Packed structured dtype of the vertex properties; InputError on repeated names."""
    try:
        return np.dtype(fields)
    except ValueError as error:
        raise InputError(f"{path}: bad PLY vertex properties ({error})") from error


def _read_header(path: Path, f) -> tuple[int, np.dtype]:
    """Parse the header of an open PLY file, leaving ``f`` at the start of the vertex data.

    Returns:
        ``(count, dtype)``: the number of vertices and the structured dtype of one vertex.

    Raises:
        InputError: not a binary little-endian PLY file whose only element is ``vertex`` with
            scalar properties.
    """
    if f.readline() != b"ply\n":
        raise InputError(f"{path}: not a PLY file (no 'ply' line first)")
    count, fields, seen_format = None, [], False
    for _ in range(_MAX_HEADER_LINES):
        raw = f.readline()
        if not raw.endswith(b"\n"):
            break
        words = raw.decode("ascii", errors="replace").split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words == ["end_header"]:
            if not seen_format or count is None:
                raise InputError(f"{path}: PLY header lacks a format line or a vertex element")
            return count, _fields_dtype(path, fields)
        if words[0] == "format":
            if words[1:] != ["binary_little_endian", "1.0"]:
                raise InputError(f"{path}: unsupported PLY format {' '.join(words[1:])!r}; "
                                 "expected binary_little_endian 1.0")
            seen_format = True
        elif words[0] == "element" and len(words) == 3 and words[1] == "vertex" and count is None:
            if not words[2].isdigit():
                raise InputError(f"{path}: bad vertex count {words[2]!r}")
            count = int(words[2])
        elif words[0] == "property" and len(words) == 3 and count is not None and words[1] in _PLY_TYPES:
            fields.append((words[2], _PLY_TYPES[words[1]]))
        else:
            raise InputError(f"{path}: unsupported PLY header line {raw.decode('ascii', errors='replace').strip()!r}")
    raise InputError(f"{path}: PLY header has no end_header line")


def _read_vertices(path: Path) -> np.ndarray:
    """[N] structured array of the vertex element of a PLY file, checked for size and properties."""
    try:
        with open(path, "rb") as f:
            count, dtype = _read_header(path, f)
            data = f.read()
    except OSError as error:
        raise InputError(f"{path}: cannot read PLY file ({error.strerror})") from error
    missing = [name for name in REQUIRED if name not in (dtype.names or ())]
    if missing:
        raise InputError(f"{path}: PLY vertex element lacks properties {', '.join(missing)}")
    if len(data) != count * dtype.itemsize:
        raise InputError(f"{path}: PLY body has {len(data)} bytes, expected {count * dtype.itemsize} "
                         f"for {count} vertices")
    vertices = np.frombuffer(data, dtype=dtype, count=count)
    for name in REQUIRED:
        if not np.isfinite(vertices[name]).all():
            raise InputError(f"{path}: PLY property {name} holds non-finite values")
    return vertices


def _stack(vertices: np.ndarray, names: list[str]) -> np.ndarray:
    """[N, len(names)] float32 columns of a structured array."""
    return np.stack([vertices[name].astype(np.float32) for name in names], axis=1)


def read_gaussians_ply(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read static Gaussians from a 3DGS PLY file.

    Args:
        path: the file.

    Returns:
        float32 arrays keyed like :func:`write_gaussians_ply`'s arguments: ``means`` [N, 3]
        (metres), ``log_scales`` [N, 3] (log-metres), ``quats`` [N, 4] (w, x, y, z),
        ``opacity_logits`` [N] and ``colors`` [N, 3] (``0.5 + SH_C0 f_dc``).

    Raises:
        InputError: the file is missing, unreadable, not a binary little-endian PLY, lacks one of
            the properties, holds a non-finite value in one, or its body does not match its header.
    """
    path = Path(path)
    vertices = _read_vertices(path)
    f_dc = _stack(vertices, ["f_dc_0", "f_dc_1", "f_dc_2"]).astype(np.float64)
    return {
        "means": _stack(vertices, ["x", "y", "z"]),
        "log_scales": _stack(vertices, ["scale_0", "scale_1", "scale_2"]),
        "quats": _stack(vertices, ["rot_0", "rot_1", "rot_2", "rot_3"]),
        "opacity_logits": vertices["opacity"].astype(np.float32),
        "colors": (0.5 + SH_C0 * f_dc).astype(np.float32),
    }
