"""Wall-clock timing of pipeline stages that is honest on the GPU (waits for queued work), and
the memory a run holds."""

import os
import time

import torch


def synchronize(device: torch.device) -> None:
    """Wait for queued GPU work so wall-clock stage timings are honest."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)


class StageClock:
    """Milliseconds per named stage: ``lap(name)`` charges the time since the previous lap (or
    since construction) to ``name``, after waiting for the device."""

    def __init__(self, device: torch.device | str):
        self.device = torch.device(device)
        self.ms: dict[str, float] = {}
        synchronize(self.device)
        self.last = time.perf_counter()

    def restart(self) -> "StageClock":
        """Start the next lap now, charging the time since the last one to no stage."""
        synchronize(self.device)
        self.last = time.perf_counter()
        return self

    def lap(self, name: str) -> None:
        synchronize(self.device)
        now = time.perf_counter()
        self.ms[name] = self.ms.get(name, 0.0) + (now - self.last) * 1e3
        self.last = now


def peak_memory(device: torch.device) -> dict[str, float | None]:
    """Peak resident memory of this process and, on a CUDA device, peak memory torch allocated
    there, MiB (``gpu_peak_mib`` None on the CPU)."""
    import resource

    rss_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
    gpu = torch.cuda.max_memory_allocated(device) / 2 ** 20 if device.type == "cuda" else None
    return {"ram_peak_mib": rss_kib / 1024.0, "gpu_peak_mib": gpu}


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
