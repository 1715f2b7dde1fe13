"""Peak memory: never below a sample of the resident size taken during the run."""

import resource
import sys

import pytest
import torch

from d2gslam_warp.timing import current_memory, peak_memory

CPU = torch.device("cpu")


@pytest.mark.skipif(sys.platform != "linux", reason="ru_maxrss is in KiB and /proc/self/statm exists on Linux")
def test_the_peak_is_the_high_water_mark_or_the_largest_sample():
    mark = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    assert peak_memory(CPU, [1.0, None])["ram_peak_mib"] >= mark
    assert peak_memory(CPU, [1.0, None])["ram_peak_mib"] < mark + 64  # the mark itself, not a sample
    above = 10 * mark
    assert peak_memory(CPU, [above, None, 2.0])["ram_peak_mib"] == above  # a sample the mark lags behind
    assert peak_memory(CPU)["gpu_peak_mib"] is None


@pytest.mark.skipif(sys.platform != "linux", reason="/proc/self/statm exists on Linux")
def test_a_sample_after_allocating_grows_and_stays_below_the_peak():
    before, gpu = current_memory(CPU)
    block = torch.ones(64 * 2 ** 20 // 4)  # 64 MiB, touched
    after, _ = current_memory(CPU)
    assert gpu is None and after - before > 48
    assert peak_memory(CPU, [before, after])["ram_peak_mib"] >= after
    del block
