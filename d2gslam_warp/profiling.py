"""Kernel launches, kernels run and host syncs per pipeline stage, counted from a torch profiler trace.

Every timed stage marks its block with a profiler range named :data:`STAGE_RANGE` + its name
(:class:`d2gslam_warp.timing.Clock`), which costs nothing measurable while no profiler runs. Under
``torch.profiler.profile`` with CUDA activity the trace also holds each CUDA runtime and driver
call the host made (torch's kernels are launched through the runtime, Warp's through the driver)
and each kernel the GPU ran, CUDA graph replays included. :func:`stage_counts` charges them to
the stage whose range holds them:

* a launch or a sync call by the time the host made it;
* a kernel by the time it started on the GPU, which places it in its stage only when the stages
  wait for the device at both ends (``run.timings``, the default).

Host time of a stage is the time its ranges span less the time the host spent blocked in sync
calls within them, on the same thread: the Python and launch cost, inflated by the profiler's own.
"""

import bisect
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

STAGE_RANGE = "d2gslam:"
"""Prefix of a stage's profiler range name."""
FRAME_RANGE = "d2gslam:frame"
"""Name of the range a caller puts around each frame it profiles."""
LAUNCHES = frozenset({"cudaLaunchKernel", "cudaLaunchKernelExC", "cudaLaunchCooperativeKernel", "cuLaunchKernel",
                      "cuLaunchKernelEx", "cuLaunchCooperativeKernel"})
"""Runtime and driver calls that launch one kernel."""
GRAPH_LAUNCHES = frozenset({"cudaGraphLaunch", "cuGraphLaunch"})
"""Calls that replay a CUDA graph (many kernels at once)."""
SYNCS = frozenset({"cudaStreamSynchronize", "cudaDeviceSynchronize", "cudaEventSynchronize", "cudaMemcpy",
                   "cuStreamSynchronize", "cuCtxSynchronize", "cuEventSynchronize", "cuMemcpyDtoH", "cuMemcpyDtoH_v2",
                   "cuMemcpy", "cuMemcpy_v2"})
"""Calls that block the host until the device has finished queued work."""


class Span(NamedTuple):
    """One event of a trace: ``name``, ``start`` and ``end`` in microseconds, the host ``thread``
    that made it and its ``kind`` (the profiler's activity type: "kernel" for a kernel the GPU ran,
    "cuda_runtime" or "cuda_driver" for a host call, "user_annotation" for a range, ...)."""

    name: str
    start: float
    end: float
    thread: int
    kind: str


@dataclass
class StageCount:
    """What one stage issued over the counted frames."""

    launches: int = 0
    """Kernel launch calls (runtime and driver)."""
    graph_launches: int = 0
    """CUDA graph replays."""
    kernels: int = 0
    """Kernels the GPU ran (inside graphs too)."""
    syncs: int = 0
    """Calls that blocked the host on the device."""
    host_ms: float = 0.0
    """Time of the stage's ranges less the time blocked in its syncs, milliseconds."""


HOST_CALLS = ("cuda_runtime", "cuda_driver")
"""Span kinds of the host's CUDA calls."""
RANGE = "user_annotation"
"""Span kind of a ``record_function`` range on the host."""


def spans_of(profile) -> list[Span]:
    """The events of a finished ``torch.profiler.profile`` as spans."""
    return [Span(e.name, e.time_range.start, e.time_range.end, e.thread, kind_of(e)) for e in profile.events()]


def kind_of(event) -> str:
    """A profiler event's activity type; for torch versions whose events do not carry it, told
    from where it ran, whether it is a range, and (host calls, GPU copies) its name."""
    kind = getattr(event, "activity_type", None)
    if kind:
        return kind
    from torch.autograd import DeviceType

    on_gpu = event.device_type == DeviceType.CUDA
    if event.is_user_annotation:
        return "gpu_user_annotation" if on_gpu else RANGE
    if on_gpu:
        return "gpu_memcpy" if event.name.startswith(("Memcpy", "Memset")) else "kernel"
    return "cuda_runtime" if event.name in LAUNCHES | GRAPH_LAUNCHES | SYNCS else "cpu_op"


def stage_counts(spans: Iterable[Span], stages: Sequence[str], skip_frames: int = 1) -> dict[str, StageCount]:
    """Charge the launches, kernels and syncs of ``spans`` to ``stages`` (module docstring).

    Only events that start within the :data:`FRAME_RANGE` ranges after the first ``skip_frames``
    count; those in no stage's range are charged to ``"other"``.

    Returns:
        stage name (each of ``stages``, then ``"other"``) -> its counts over the counted frames.
    """
    spans = list(spans)
    marks = [s for s in spans if s.kind == RANGE]  # not their copies on the GPU's timeline
    frames = sorted((s for s in marks if s.name == FRAME_RANGE), key=lambda s: s.start)[skip_frames:]
    counts = {name: StageCount() for name in (*stages, "other")}
    wanted = {STAGE_RANGE + name: name for name in stages}
    frame_starts = [f.start for f in frames]

    def counted(t: float) -> bool:
        i = bisect.bisect_right(frame_starts, t) - 1
        return i >= 0 and t <= frames[i].end

    ranges = sorted((s for s in marks if s.name in wanted and counted(s.start)), key=lambda s: s.start)
    starts = [r.start for r in ranges]
    for r in ranges:
        counts[wanted[r.name]].host_ms += (r.end - r.start) / 1e3
    for s in spans:
        kernel, call = s.kind == "kernel", s.kind in HOST_CALLS
        if not (kernel or call) or not counted(s.start):
            continue
        i = bisect.bisect_right(starts, s.start) - 1
        within = ranges[i] if i >= 0 and s.start <= ranges[i].end else None
        count = counts["other"] if within is None else counts[wanted[within.name]]
        if kernel:
            count.kernels += 1
        elif s.name in LAUNCHES:
            count.launches += 1
        elif s.name in GRAPH_LAUNCHES:
            count.graph_launches += 1
        elif s.name in SYNCS:
            count.syncs += 1
            if within is not None and within.thread == s.thread:
                count.host_ms -= (min(s.end, within.end) - s.start) / 1e3
    return counts
