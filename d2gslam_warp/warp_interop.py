"""The one boundary between torch and Warp: kernel launches with arguments by name.

:func:`launch` and :func:`launch_adjoint` match keyword arguments against a kernel's declared
parameters, so a parameter added to a kernel is an error at every call site that does not give it,
never an argument shifted into the wrong slot. A torch tensor becomes a zero-copy view with the
parameter's declared dtype: its trailing dimensions make the vector or matrix elements (a ``[N, 3]``
float32 tensor is a ``wp.array(dtype=wp.vec3)`` of N), the others the array's. Scalars and
``@wp.struct`` values pass as they are. Kernels run on torch's current stream of the tensors'
device, so torch and Warp work on it in order, and a tensor freed after a launch is not reused
before the launch has read it.
"""

import contextlib
import functools
import importlib
import os
import pkgutil
import sys
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor, as_completed

import torch
import warp as wp

from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.kernels.camera import PinholeCamera


@functools.cache
def init_warp() -> None:
    """``wp.init()``, once. Where torch sees no CUDA device (so nothing can be run on one), Warp's
    native warning that it found no CUDA driver, printed on every start, is silenced."""
    if torch.cuda.is_available():
        wp.init()
        return
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
            wp.init()
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def warp_device(tensor: torch.Tensor) -> "wp.Device":
    """The Warp device of a torch tensor (initialising Warp on first use)."""
    init_warp()
    return wp.device_from_torch(tensor.device)


def array(tensor: torch.Tensor, dtype=None) -> wp.array:
    """Zero-copy ``wp.array`` of a torch tensor, for Warp utilities that need one (e.g. sorting) and
    for the array fields of a ``@wp.struct`` argument (initialising Warp on first use)."""
    init_warp()
    return wp.from_torch(tensor.detach(), dtype=dtype)


@functools.lru_cache(maxsize=128)
def warp_stream(stream: torch.cuda.Stream) -> "wp.Stream":
    """The one ``wp.Stream`` of a torch CUDA stream. Warp registers a stream when a ``wp.Stream``
    of it is made and forgets it, with its graph capture and its sort's scratch buffer, when any
    such object is freed; so every launch and capture shares one object per stream (torch hands
    out streams from a small pool, so there are few)."""
    init_warp()
    return wp.stream_from_torch(stream)


def torch_stream(device: torch.device):
    """Context that makes Warp utilities (sorting, hash grids) run on torch's current stream of
    ``device`` (no-op on CPU); :func:`launch` picks that stream itself. It does not make that
    stream wait for Warp's own: nothing of this package runs there, and a wait on it inside a CUDA
    graph capture would be an illegal dependency on a stream outside the capture."""
    init_warp()
    if device.type == "cuda":
        return wp.ScopedStream(warp_stream(torch.cuda.current_stream(device)), sync_enter=False)
    return contextlib.nullcontext()


@contextlib.contextmanager
def warp_capture(device: torch.device):
    """Context, inside a torch CUDA graph capture (``torch.cuda.graph``, thread-local mode) on torch's
    current stream of ``device``, that registers the capture with Warp: its utilities then allocate
    their temporary buffers (the radix sort's) as allocations of the graph, released with it,
    instead of leaking one per capture."""
    init_warp()
    stream = warp_stream(torch.cuda.current_stream(device))
    wp.capture_begin(stream=stream, external=True, capture_mode=wp.CaptureMode.THREAD_LOCAL)
    try:
        yield
    finally:
        wp.capture_end(stream=stream)


@functools.cache
def kernel_modules() -> tuple["wp.Module", ...]:
    """Import every module of ``d2gslam_warp.kernels`` and return the Warp modules among them (those
    that define a kernel, function or struct), in import order (found once per process)."""
    package = importlib.import_module("d2gslam_warp.kernels")
    found = {}
    for info in pkgutil.walk_packages(package.__path__, package.__name__ + "."):
        for value in vars(importlib.import_module(info.name)).values():
            module = getattr(value, "module", None)
            if isinstance(module, wp.Module) and module.name == info.name:
                found[info.name] = module
    return tuple(found.values())


def load_kernels(device: torch.device, loaded: Callable[[str], None] | None = None) -> list[str]:
    """Compile (on first use; Warp caches the result in ``WARP_CACHE_PATH``) and load every Warp
    module of ``d2gslam_warp.kernels`` on ``device``, several at once, so that no frame waits for
    it later. ``loaded`` is called with each module's name as it finishes. Returns the modules'
    names."""
    init_warp()
    modules = kernel_modules()
    target = wp.device_from_torch(device)
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as pool:
        jobs = {pool.submit(wp.load_module, module, device=target, max_workers=0): module for module in modules}
        for job in as_completed(jobs):
            job.result()
            if loaded is not None:
                loaded(jobs[job].name)
    return [module.name for module in modules]


def pinhole_camera(intrinsics: Intrinsics) -> PinholeCamera:
    """The kernels' float32 copy of ``intrinsics`` (pixels; ``near`` in metres)."""
    camera = PinholeCamera()
    camera.fx = intrinsics.fx
    camera.fy = intrinsics.fy
    camera.cx = intrinsics.cx
    camera.cy = intrinsics.cy
    camera.width = intrinsics.width
    camera.height = intrinsics.height
    camera.near = intrinsics.near
    return camera


@functools.cache
def _parameters(kernel) -> tuple[tuple[tuple[str, type, bool], ...], frozenset]:
    """The declared parameters of a ``@wp.kernel`` in order as (name, declared type, is an array),
    and their names (computed once per kernel)."""
    params = tuple((a.label, a.type, wp.types.is_array(a.type)) for a in kernel.adj.args)
    return params, frozenset(name for name, _, _ in params)


def _check_names(kernel, names: frozenset, given, where: str) -> None:
    """Raise TypeError naming the kernel and its parameters if ``given`` (from ``where``) names one it lacks."""
    unknown = sorted(set(given) - names)
    if unknown:
        raise TypeError(f"{kernel.key}: {where} name(s) {', '.join(unknown)}, not parameters; it takes "
                        f"{', '.join(a.label for a in kernel.adj.args)}")


def _missing(kernel, name: str, what: str) -> TypeError:
    """The error of a launch that does not give parameter ``name`` (``what`` says where to give it)."""
    return TypeError(f"{kernel.key}: parameter '{name}' is missing ({what})")


def _argument(kernel, name: str, declared: type, is_array: bool, value):
    """The launch value of one argument: a tensor as a view with the declared dtype, else as given."""
    if not is_array:
        return value
    if not isinstance(value, torch.Tensor):
        raise TypeError(f"{kernel.key}: parameter '{name}' takes a torch tensor, got {type(value).__name__}")
    try:
        view = wp.from_torch(value.detach(), dtype=declared.dtype, return_ctype=True)
    except RuntimeError as exc:
        raise ValueError(f"{kernel.key}: parameter '{name}': {exc}") from None
    if view.ndim != declared.ndim:
        raise ValueError(f"{kernel.key}: parameter '{name}' is a {declared.ndim}-d array of "
                         f"{wp.types.type_repr(declared.dtype)}, got a tensor of shape {tuple(value.shape)}")
    return view


def _placement(device: torch.device) -> dict:
    """``wp.launch`` keywords that run a kernel on torch's current stream of ``device``."""
    init_warp()
    if device.type == "cuda":
        return {"stream": warp_stream(torch.cuda.current_stream(device))}
    return {"device": wp.device_from_torch(device)}


def launch(kernel, dim, device: torch.device, /, **args) -> None:
    """Run ``kernel`` over ``dim`` threads (an int or a tuple) on ``device``, every parameter given by name.

    Args:
        kernel: a ``@wp.kernel``.
        dim: launch dimensions.
        device: the torch device of the tensors.
        args: one value per declared parameter: a torch tensor for an array (inputs and outputs
            alike, written in place), a number, a Warp vector or matrix, or a ``@wp.struct``.

    Raises:
        TypeError: a parameter missing or unknown, or a non-tensor given for an array.
        ValueError: a tensor that cannot be viewed with the declared dtype and dimensions.
    """
    params, names = _parameters(kernel)
    if args.keys() != names:
        _check_names(kernel, names, args, "launch's arguments")
        raise _missing(kernel, next(n for n, _, _ in params if n not in args), "give it by name")
    values = [_argument(kernel, name, declared, is_array, args[name]) for name, declared, is_array in params]
    wp.launch(kernel, dim=dim, inputs=values, **_placement(device))


def launch_adjoint(kernel, dim, device: torch.device, /, args: dict, adj: dict) -> None:
    """Run Warp's generated adjoint of ``kernel``: ``adj`` gradients of outputs in, of inputs out.

    The adjoint launch replays the forward computation from ``args`` (it does not write the
    forward's outputs) and then adds, into the gradient tensor of each input named in ``adj``, the
    chain rule of the output gradients named in ``adj``. Everything else it needs is scratch made
    here: zeros in the gradient slot of every array not in ``adj`` (shaped like its tensor in
    ``args``), of every scalar (a zero of its type) and struct (a default struct); and, for the value
    of every output left out of ``args``, an unset tensor shaped like its gradient in ``adj`` (the
    replay neither reads nor writes it; an output the kernel also reads must be given in ``args``).

    Args:
        kernel: a ``@wp.kernel`` with a backward.
        dim: launch dimensions, as in the forward launch.
        device: the torch device of the tensors.
        args: the forward's arguments by name, as given to :func:`launch`; outputs may be left out.
        adj: gradient tensors by parameter name, each shaped like its forward tensor: dL/d output
            (read) and dL/d input (accumulated into; zero them first for a plain gradient).

    Raises:
        TypeError: a name that is not a parameter, or a parameter in neither ``args`` nor ``adj``.
        ValueError: a tensor that cannot be viewed with the declared dtype and dimensions.
    """
    params, names = _parameters(kernel)
    _check_names(kernel, names, args, "launch_adjoint's args")
    _check_names(kernel, names, adj, "launch_adjoint's adj")
    values, grads = [], []
    scratch = []  # the views do not keep their tensors alive: these must outlive the launch
    for name, declared, is_array in params:
        grad = adj.get(name)
        if name in args:
            value = args[name]
        elif is_array and grad is not None:
            value = torch.empty_like(grad)
            scratch.append(value)
        else:
            raise _missing(kernel, name, "give its forward value in args, or an output's gradient in adj")
        if grad is None:
            grad = torch.zeros(value.shape, dtype=value.dtype, device=value.device) if is_array else declared()
            scratch.append(grad)
        values.append(_argument(kernel, name, declared, is_array, value))
        grads.append(_argument(kernel, name, declared, is_array, grad))
    wp.launch(kernel, dim=dim, inputs=values, adj_inputs=grads, adjoint=True, **_placement(device))
