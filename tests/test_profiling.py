"""Launches, kernels and syncs charged to the stages of a profiler trace: a hand-made trace with
known answers, and on CUDA a real trace of known work (torch and Warp kernels, one readback)."""

import pytest
import torch
import warp as wp

from d2gslam_warp.profiling import FRAME_RANGE, STAGE_RANGE, Span, spans_of, stage_counts
from d2gslam_warp.timing import Clock
from d2gslam_warp.warp_interop import launch


def call(name: str, start: float, end: float | None = None, thread: int = 1) -> Span:
    return Span(name, start, start + 1.0 if end is None else end, thread, "cuda_runtime")


def test_a_hand_made_trace_is_charged_to_its_stages():
    """Frame 1 (skipped) and frame 2, whose tracking range holds two launches, a kernel, a graph
    replay and a 300 us sync of its own thread, and whose mapping range holds a sync of another
    thread; a launch between the ranges goes to "other", events outside frame 2 to nobody; the
    ranges' copies on the GPU timeline are not ranges again."""
    spans = [
        Span(FRAME_RANGE, 0.0, 900.0, 1, "user_annotation"),
        Span(STAGE_RANGE + "tracking", 10.0, 800.0, 1, "user_annotation"),
        call("cudaLaunchKernel", 20.0),
        Span(FRAME_RANGE, 1000.0, 3000.0, 1, "user_annotation"),
        Span(STAGE_RANGE + "tracking", 1000.0, 2000.0, 1, "user_annotation"),
        Span(STAGE_RANGE + "tracking", 1000.0, 2000.0, 0, "gpu_user_annotation"),
        Span(STAGE_RANGE + "tracking.level", 1100.0, 1200.0, 1, "user_annotation"),
        call("cudaLaunchKernel", 1100.0),
        Span("cuLaunchKernel", 1150.0, 1160.0, 1, "cuda_driver"),
        Span("some_kernel", 1170.0, 1180.0, 0, "kernel"),
        call("cudaGraphLaunch", 1300.0),
        call("cudaStreamSynchronize", 1500.0, 1800.0),
        call("cudaMemcpyAsync", 1850.0),
        Span("aten::add", 1900.0, 1950.0, 1, "cpu_op"),
        call("cudaLaunchKernel", 2100.0),
        Span(STAGE_RANGE + "mapping", 2200.0, 2600.0, 1, "user_annotation"),
        call("cudaStreamSynchronize", 2300.0, 2400.0, thread=2),
        call("cudaLaunchKernel", 3500.0),
    ]
    counts = stage_counts(spans, ("tracking", "mapping", "dynamic"))
    tracking, mapping, other = counts["tracking"], counts["mapping"], counts["other"]
    assert (tracking.launches, tracking.kernels, tracking.graph_launches, tracking.syncs) == (2, 1, 1, 1)
    assert tracking.host_ms == pytest.approx((1000.0 - 300.0) / 1e3)
    assert (mapping.launches, mapping.syncs, mapping.host_ms) == (0, 1, pytest.approx(0.4))
    assert (other.launches, other.kernels, other.syncs) == (1, 0, 0)
    assert counts["dynamic"] == type(counts["dynamic"])()


def test_without_frame_ranges_nothing_counts():
    counts = stage_counts([call("cudaLaunchKernel", 5.0)], ("tracking",))
    assert counts["tracking"].launches == 0 and counts["other"].launches == 0


@wp.kernel
def double_kernel(x: wp.array(dtype=float), y: wp.array(dtype=float)):
    i = wp.tid()
    y[i] = 2.0 * x[i]


@pytest.mark.cuda
def test_a_profiled_cuda_stage_counts_its_torch_and_warp_kernels_and_its_readback():
    """In the second of two profiled frames, a synchronised "tracking" stage runs two elementwise
    torch kernels, one Warp kernel and a sum read back with ``float`` (one more kernel, one sync);
    an empty "mapping" stage counts nothing."""
    device = torch.device("cuda:0")
    x = torch.arange(1024, dtype=torch.float32, device=device)
    y = torch.empty_like(x)
    launch(double_kernel, 1024, device, x=x, y=y)  # loads the Warp module before profiling
    clock = Clock(device, synchronise=True)
    values = []
    with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU,
                                            torch.profiler.ProfilerActivity.CUDA]) as profile:
        for _ in range(2):
            with torch.profiler.record_function(FRAME_RANGE):
                with clock.stage("tracking"):
                    z = (x + 1.0) * 3.0
                    launch(double_kernel, 1024, device, x=z, y=y)
                    values.append(float(y.sum()))
                with clock.stage("mapping"):
                    pass
    assert values[0] == values[1] == pytest.approx(6.0 * (1023 * 1024 / 2 + 1024))
    counts = stage_counts(spans_of(profile), ("tracking", "mapping"))
    tracking, mapping = counts["tracking"], counts["mapping"]
    assert (tracking.launches, tracking.kernels, tracking.syncs, tracking.graph_launches) == (4, 4, 1, 0)
    assert 0.0 < tracking.host_ms
    assert (mapping.launches, mapping.kernels, mapping.syncs) == (0, 0, 0)


def test_events_without_an_activity_type_are_told_apart():
    """Events of torch versions that do not carry the activity type: ranges on the host and their
    copies on the GPU, kernels and copies on the GPU, the host's CUDA calls and its operators."""
    from types import SimpleNamespace

    from torch.autograd import DeviceType

    from d2gslam_warp.profiling import kind_of

    def event(name, device, annotation=False):
        return SimpleNamespace(name=name, device_type=device, is_user_annotation=annotation)

    cpu, gpu = DeviceType.CPU, DeviceType.CUDA
    assert kind_of(event("d2gslam:tracking", cpu, True)) == "user_annotation"
    assert kind_of(event("d2gslam:tracking", gpu, True)) == "gpu_user_annotation"
    assert kind_of(event("void add_kernel<float>(...)", gpu)) == "kernel"
    assert kind_of(event("Memcpy DtoH (Device -> Pageable)", gpu)) == "gpu_memcpy"
    assert kind_of(event("cuLaunchKernel", cpu)) == "cuda_runtime"
    assert kind_of(event("cudaStreamSynchronize", cpu)) == "cuda_runtime"
    assert kind_of(event("aten::add", cpu)) == "cpu_op"
