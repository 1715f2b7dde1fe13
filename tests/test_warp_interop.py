"""The kernel-launch boundary: arguments by name, declared dtypes, and adjoint launches that make
their own scratch."""

import re
import sys
from pathlib import Path

import pytest
import torch
from conftest import DEVICES
from d2gslam_warp.kernels.raster import gaussians

from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.render._torch_impl import static_covariances
from d2gslam_warp.warp_interop import launch, launch_adjoint, load_kernels, pinhole_camera, warp_stream

KERNEL = gaussians.static_gaussians_kernel
"""(log_scales [N] vec3, quats [N] vec4, opacity_logits [N]) -> (covs [N] mat33, opacities [N])."""


def inputs(device, n: int = 5) -> dict:
    g = torch.Generator().manual_seed(0)
    return {"log_scales": (torch.randn(n, 3, generator=g) - 2.0).to(device),
            "quats": torch.randn(n, 4, generator=g).to(device),
            "opacity_logits": torch.randn(n, generator=g).to(device)}


@pytest.mark.parametrize("device", DEVICES)
def test_launch_by_name_views_tensors_with_the_declared_dtypes(device):
    x = inputs(device)
    covs, opacities = torch.full((5, 3, 3), float("nan"), device=device), torch.full((5,), float("nan"), device=device)
    launch(KERNEL, 5, torch.device(device), opacities=opacities, covs=covs, **x)
    torch.testing.assert_close(opacities, torch.sigmoid(x["opacity_logits"]))
    torch.testing.assert_close(covs, static_covariances(x["log_scales"], x["quats"]))


def test_launch_names_the_missing_or_unknown_parameter():
    x = inputs("cpu")
    covs, opacities = torch.empty(5, 3, 3), torch.empty(5)
    with pytest.raises(TypeError, match="static_gaussians_kernel: parameter 'opacities' is missing"):
        launch(KERNEL, 5, torch.device("cpu"), covs=covs, **x)
    with pytest.raises(TypeError, match="static_gaussians_kernel: .* extra, not parameters"):
        launch(KERNEL, 5, torch.device("cpu"), covs=covs, opacities=opacities, extra=covs, **x)


def test_launch_rejects_a_tensor_that_does_not_fit_the_declared_array():
    x = inputs("cpu")
    with pytest.raises(ValueError, match="parameter 'covs'"):
        launch(KERNEL, 5, torch.device("cpu"), covs=torch.empty(5, 9), opacities=torch.empty(5), **x)
    with pytest.raises(ValueError, match="parameter 'opacities' is a 1-d array"):
        launch(KERNEL, 5, torch.device("cpu"), covs=torch.empty(5, 3, 3), opacities=torch.empty(5, 1), **x)
    with pytest.raises(TypeError, match="parameter 'opacities' takes a torch tensor"):
        launch(KERNEL, 5, torch.device("cpu"), covs=torch.empty(5, 3, 3), opacities=0.5, **x)


@pytest.mark.parametrize("device", DEVICES)
def test_adjoint_launch_makes_the_scratch_it_is_not_given(device):
    """Only the gradients named in ``adj`` are given; outputs are left out of ``args``. The opacity
    gradient is the seed times sigmoid'(logit), and the covariance seed of zero adds nothing."""
    x = inputs(device)
    seed = torch.linspace(0.5, 1.5, 5, device=device)
    grad = torch.zeros(5, device=device)
    launch_adjoint(KERNEL, 5, torch.device(device), x,
                   {"opacities": seed, "covs": torch.zeros(5, 3, 3, device=device), "opacity_logits": grad})
    s = torch.sigmoid(x["opacity_logits"])
    torch.testing.assert_close(grad, seed * s * (1 - s))


def test_adjoint_launch_leaves_the_forward_outputs_it_is_given_unchanged():
    x = inputs("cpu")
    covs, opacities = torch.full((5, 3, 3), 7.0), torch.full((5,), 7.0)
    launch_adjoint(KERNEL, 5, torch.device("cpu"), {**x, "covs": covs, "opacities": opacities},
                   {"opacities": torch.ones(5)})
    assert bool((covs == 7.0).all() and (opacities == 7.0).all())


def test_adjoint_launch_names_an_output_with_neither_value_nor_gradient():
    with pytest.raises(TypeError, match="parameter 'covs' is missing"):
        launch_adjoint(KERNEL, 5, torch.device("cpu"), inputs("cpu"), {"opacities": torch.ones(5)})
    with pytest.raises(TypeError, match="launch_adjoint's adj name"):
        launch_adjoint(KERNEL, 5, torch.device("cpu"), inputs("cpu"), {"opacity": torch.ones(5)})


def test_pinhole_camera_holds_the_intrinsics_as_float32():
    camera = pinhole_camera(Intrinsics(525.5, 520.25, 319.5, 239.5, 640, 480, near=0.05))
    assert (camera.fx, camera.fy, camera.cx, camera.cy, camera.width, camera.height) == (
        525.5, 520.25, 319.5, 239.5, 640.0, 480.0)
    assert camera.near == pytest.approx(0.05, rel=1e-7)


@pytest.mark.cuda
def test_a_torch_stream_has_one_warp_stream():
    """Every call for torch's current stream (a new Python object each time) gives the same
    ``wp.Stream``, on that CUDA stream; another torch stream gets its own."""
    device = torch.device("cuda:0")
    first = warp_stream(torch.cuda.current_stream(device))
    assert warp_stream(torch.cuda.current_stream(device)) is first
    assert first.cuda_stream == torch.cuda.current_stream(device).cuda_stream
    side = torch.cuda.Stream(device)
    assert warp_stream(side) is not first and warp_stream(side).cuda_stream == side.cuda_stream


def test_load_kernels_names_every_kernel_file():
    """Every Python file under kernels/ is imported, and those that define Warp code (a kernel,
    function or struct decorator in their text) are the modules ``load_kernels`` loaded."""
    root = Path(__file__).resolve().parents[1] / "kernels"
    files = {".".join(("d2gslam_warp.kernels", *p.relative_to(root).with_suffix("").parts)): p
             for p in root.rglob("*.py") if p.name != "__init__.py"}
    warp_code = {name for name, path in files.items()
                 if re.search(r"^@wp\.(kernel|func|struct)", path.read_text(), re.MULTILINE)}
    loaded = []
    names = load_kernels(torch.device("cpu"), loaded.append)
    assert set(names) == warp_code and sorted(loaded) == sorted(names)
    assert all(name in sys.modules for name in files)
