"""A step replayed as a CUDA graph: eager calls first, then one capture, replays after it; Warp
launches and Warp's radix sort inside the captured step."""

import pytest
import torch
import warp as wp
from d2gslam_warp.kernels.raster import gaussians

from d2gslam_warp.cuda_graph import WARMUP, StepGraph
from d2gslam_warp.render._torch_impl import static_covariances
from d2gslam_warp.warp_interop import launch, torch_stream


def test_a_step_graph_needs_a_cuda_device():
    with pytest.raises(ValueError, match="CUDA graphs need a CUDA device, got cpu"):
        StepGraph(lambda: torch.zeros(()), torch.device("cpu"))


@pytest.mark.cuda
def test_replays_run_the_warp_kernels_and_the_sort_on_the_inputs_copied_in(capfd):
    """Each call reads the inputs copied into fixed tensors: a Warp kernel (the static Gaussians'
    covariances, checked against the torch reference) and Warp's radix sort of keys derived from
    them (checked against torch.sort); the eager calls and the replays give the same as a direct
    computation, and the graph is captured after ``WARMUP`` calls. The capture is registered with
    Warp: its sort buffer is the graph's, so Warp does not warn of a leaked one."""
    device = torch.device("cuda:0")
    n = 64
    log_scales = torch.zeros((n, 3), device=device)
    quats = torch.zeros((n, 4), device=device)
    opacity_logits = torch.zeros((n,), device=device)

    def step() -> torch.Tensor:
        covs = torch.empty((n, 3, 3), device=device)
        opacities = torch.empty((n,), device=device)
        launch(gaussians.static_gaussians_kernel, n, device, log_scales=log_scales, quats=quats,
               opacity_logits=opacity_logits, covs=covs, opacities=opacities)
        keys = torch.empty((2 * n,), dtype=torch.int32, device=device)
        keys[:n] = (opacities * 1e6).to(torch.int32)
        values = torch.empty((2 * n,), dtype=torch.int32, device=device)
        values[:n] = torch.arange(n, dtype=torch.int32, device=device)
        with torch_stream(device):
            wp.utils.radix_sort_pairs(wp.from_torch(keys), wp.from_torch(values), n)
        return torch.cat([covs.reshape(n, 9), keys[:n, None].float(), values[:n, None].float()], dim=1)

    graph = StepGraph(step, device)
    generator = torch.Generator().manual_seed(0)
    for call in range(WARMUP + 3):
        inputs = (torch.randn(n, 3, generator=generator) - 2.0, torch.randn(n, 4, generator=generator),
                  torch.randn(n, generator=generator))
        for fixed, value in zip((log_scales, quats, opacity_logits), inputs):
            fixed.copy_(value)
        out = graph().clone()
        assert graph.captured == (call >= WARMUP)
        keys = (torch.sigmoid(inputs[2].to(device)) * 1e6).to(torch.int32)
        sorted_keys, order = torch.sort(keys, stable=True)
        torch.testing.assert_close(out[:, :9].reshape(n, 3, 3),
                                   static_covariances(inputs[0].to(device), inputs[1].to(device)))
        torch.testing.assert_close(out[:, 9], sorted_keys.float(), rtol=0, atol=0)
        torch.testing.assert_close(out[:, 10], order.float(), rtol=0, atol=0)
    assert "sort warning" not in capfd.readouterr().err
