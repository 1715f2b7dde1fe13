"""Wall-clock timing of pipeline stages that is honest on the GPU (waits for queued work), and
the memory a run holds."""

import contextlib
import os
import time

import torch

from d2gslam_warp.profiling import STAGE_RANGE


def synchronize(device: torch.device) -> None:
    """Wait for queued GPU work so wall-clock stage timings are honest."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)


class Clock:
    """Wall-clock milliseconds of named stages: ``with clock.stage("tracking"):`` charges the
    block's time to ``ms["tracking"]`` (blocks of one name add up), and marks the block as a
    profiler range for the counts of :mod:`d2gslam_warp.profiling`.

    With ``synchronise`` the device is waited for at both ends of a block, so that the time is
    the GPU's work and not only its launches; without it nothing waits (the times are then host
    times on CUDA, and exact on the CPU, where work is never queued).

    Args:
        device: the compute device.
        synchronise: wait for the device around every block.
        prefix: put before every name (see :meth:`scoped`).
        ms: the dict to charge (shared with the clock this one was scoped from).
    """

    def __init__(self, device: torch.device | str, synchronise: bool, prefix: str = "",
                 ms: dict[str, float] | None = None):
        self.device = torch.device(device)
        self.synchronise = synchronise
        self.prefix = prefix
        self.ms: dict[str, float] = {} if ms is None else ms

    @contextlib.contextmanager
    def stage(self, name: str):
        """Charge the time the block takes to ``prefix + name``."""
        key = self.prefix + name
        self._wait()
        start = time.perf_counter()
        try:
            with torch.profiler.record_function(STAGE_RANGE + key):
                yield
        finally:
            self._wait()
            self.ms[key] = self.ms.get(key, 0.0) + (time.perf_counter() - start) * 1e3

    def scoped(self, prefix: str) -> "Clock":
        """A clock charging the same dict under ``prefix.name`` (the parts of a stage)."""
        return Clock(self.device, self.synchronise, f"{self.prefix}{prefix}.", self.ms)

    def _wait(self) -> None:
        if self.synchronise:
            synchronize(self.device)


def peak_memory(device: torch.device, samples_mib: list[float | None] = ()) -> dict[str, float | None]:
    """Peak resident memory of this process and, on a CUDA device, peak memory torch allocated
    there, MiB (``gpu_peak_mib`` None on the CPU).

    The resident peak is the kernel's high-water mark or the largest of ``samples_mib`` (resident
    sizes measured earlier with :func:`current_memory`), whichever is larger: the kernel updates
    its per-thread page counts lazily, so a sample can exceed the high-water mark it reports by a
    few hundred KiB."""
    import resource

    rss_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # ru_maxrss: KiB on Linux
    rss_mib = max([rss_mib, *(s for s in samples_mib if s is not None)])
    gpu = torch.cuda.max_memory_allocated(device) / 2 ** 20 if device.type == "cuda" else None
    return {"ram_peak_mib": rss_mib, "gpu_peak_mib": gpu}


def current_memory(device: torch.device) -> tuple[float | None, float | None]:
    """(resident memory of this process, memory torch holds allocated on ``device``) now, MiB;
    the first is None where ``/proc/self/statm`` is missing, the second None on the CPU."""
    try:
        with open("/proc/self/statm") as f:
            ram = int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2 ** 20
    except (OSError, ValueError, IndexError):
        ram = None
    gpu = torch.cuda.memory_allocated(device) / 2 ** 20 if device.type == "cuda" else None
    return ram, gpu
