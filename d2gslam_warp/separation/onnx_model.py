"""Opening user-supplied ONNX models with a checked signature, and the frame preparation they share.

``open_onnx`` turns every way a model file can be unusable (path not set, missing file, a file
onnxruntime cannot load, a graph whose input/output names or fixed input sizes are not the expected
ones) into one ``InputError`` line naming the config key and the file; no onnxruntime traceback
escapes. Sessions run on onnxruntime's CPU provider, or on its CUDA provider when the caller asks
for it and the installed onnxruntime has one.

Frames come in as torch tensors [H, W, 3] float32 RGB in [0, 1] on any device; the models see numpy
arrays on the host. Letterboxing places the resized frame at the top-left of the model's square
input and fills the rest with a constant; a pixel edge coordinate e of the frame is e * r in the
model's input (r the resize factor), so model boxes map back by dividing by r.
"""

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import onnxruntime
import torch
from torch import Tensor

from d2gslam_warp.errors import InputError


def providers(cuda: bool) -> list[str]:
    """onnxruntime execution providers: CUDA first when asked for and available, else CPU only."""
    if cuda and "CUDAExecutionProvider" in onnxruntime.get_available_providers():
        return ["CUDAExecutionProvider", "CPUExecutionProvider"]
    return ["CPUExecutionProvider"]


def first_line(error: Exception, limit: int = 200) -> str:
    """The first non-empty line of an exception's message, at most ``limit`` characters."""
    lines = [line.strip() for line in str(error).splitlines() if line.strip()]
    text = lines[0] if lines else type(error).__name__
    return text if len(text) <= limit else text[:limit] + "..."


def shape_text(shape: Sequence) -> str:
    """A shape as ``[1, 3, ?, 4]``, free dimensions (None, -1 or names) as ``?``."""
    return "[" + ", ".join(str(d) if isinstance(d, int) and d >= 0 else "?" for d in shape) + "]"


def shapes_agree(actual: Sequence, expected: Sequence) -> bool:
    """Whether a graph input shape (ints, or names/None for free dimensions) fits an expected one
    (ints, or -1/None for free dimensions): same rank and equal wherever both are fixed."""
    if len(actual) != len(expected):
        return False
    return all(not (isinstance(a, int) and isinstance(e, int) and a >= 0 and e >= 0) or a == e
               for a, e in zip(actual, expected))


def load_session(path: Path, key: str, cuda: bool) -> onnxruntime.InferenceSession:
    """An onnxruntime session of ``path``, or an ``InputError`` when onnxruntime cannot load it."""
    options = onnxruntime.SessionOptions()
    options.log_severity_level = 3
    try:
        return onnxruntime.InferenceSession(str(path), sess_options=options, providers=providers(cuda))
    except Exception as error:  # onnxruntime raises several unrelated types for unreadable models
        raise InputError(f"{key}: {path} is not a loadable ONNX model ({first_line(error)})") from None


def check_signature(session: onnxruntime.InferenceSession, path: Path, key: str, inputs: dict[str, tuple],
                    outputs: tuple[str, ...]) -> None:
    """Raise ``InputError`` when the graph lacks an expected input or output, or an input's fixed
    dimensions disagree with the expected shape."""
    graph_inputs = {i.name: i.shape for i in session.get_inputs()}
    graph_outputs = [o.name for o in session.get_outputs()]
    for name, expected in inputs.items():
        if name not in graph_inputs:
            raise InputError(f"{key}: ONNX model {path} has no input {name!r} (its inputs: "
                             f"{', '.join(graph_inputs) or 'none'})")
        if not shapes_agree(graph_inputs[name], expected):
            raise InputError(f"{key}: ONNX model {path} input {name!r} has shape {shape_text(graph_inputs[name])}, "
                             f"expected {shape_text(expected)}")
    for name in outputs:
        if name not in graph_outputs:
            raise InputError(f"{key}: ONNX model {path} has no output {name!r} (its outputs: "
                             f"{', '.join(graph_outputs) or 'none'})")


def open_onnx(path: str | Path | None, key: str, inputs: dict[str, tuple], outputs: tuple[str, ...], *,
              cuda: bool = False) -> onnxruntime.InferenceSession:
    """Open the ONNX model at ``path`` and check its signature.

    Args:
        path: the model file, as given by the user; None or empty means not configured.
        key: the config key that gave ``path`` (e.g. ``"separation.yolox_model"``), for messages.
        inputs: expected input name -> shape; -1 or None marks a free dimension.
        outputs: expected output names.
        cuda: run on onnxruntime's CUDA provider when it is installed (CPU otherwise).

    Raises:
        InputError: one line naming ``key`` and the file, when the path is not set, the file does
            not exist, onnxruntime cannot load it, or the signature differs.
    """
    if path is None or str(path).strip() == "":
        raise InputError(f"{key} is not set: give the path of an ONNX model file (got {path!r})")
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{key}: ONNX model file {path} does not exist or is not a file")
    session = load_session(path, key, cuda)
    check_signature(session, path, key, inputs, outputs)
    return session


def wants_cuda(device: torch.device | str) -> bool:
    """Whether a model used with tensors on ``device`` should ask for onnxruntime's CUDA provider."""
    return torch.device(device).type == "cuda"


def frame_to_numpy(rgb: Tensor) -> np.ndarray:
    """[H, W, 3] float32 RGB in [0, 1] on the host, from a tensor of that shape on any device."""
    if rgb.dim() != 3 or rgb.shape[2] != 3 or rgb.shape[0] == 0 or rgb.shape[1] == 0:
        raise ValueError(f"rgb: expected a [H, W, 3] image, got {tuple(rgb.shape)}")
    return np.ascontiguousarray(rgb.detach().to("cpu", torch.float32).numpy())


def resize_factor(height: int, width: int, size: int) -> float:
    """r scaling an ``height`` x ``width`` frame to fit a ``size`` x ``size`` square, aspect kept."""
    return min(size / height, size / width)


def letterbox(image: np.ndarray, size: int, pad: float) -> tuple[np.ndarray, float]:
    """The frame resized by r (bilinear) into the top-left of a ``size`` x ``size`` square.

    Args:
        image: [H, W, C] float32 image, any units.
        size: side of the square, pixels.
        pad: value of the pixels the frame does not cover, units of ``image``.

    Returns:
        ([size, size, C] float32 square, r).
    """
    height, width = image.shape[:2]
    r = resize_factor(height, width, size)
    new_h, new_w = min(size, max(1, round(height * r))), min(size, max(1, round(width * r)))
    square = np.full((size, size, image.shape[2]), pad, dtype=np.float32)
    square[:new_h, :new_w] = cv2.resize(image, (new_w, new_h), interpolation=cv2.INTER_LINEAR).reshape(
        new_h, new_w, image.shape[2])
    return square, r
