"""Gauss-Newton alignment: its gradient against finite differences of its own cost, its 6x6 solve
against numpy, and frame-to-frame alignment against the synthetic sequence's exact poses."""

import numpy as np
import pytest
import torch
import warp as wp
from conftest import DEVICES
from d2gslam_warp.kernels.odometry import solve_spd

from d2gslam_warp.data.tum import open_tum_sequence
from d2gslam_warp.geometry.se3 import se3_exp
from d2gslam_warp.observation import Observation
from d2gslam_warp.tracking.gauss_newton import GaussNewtonAligner, Noise
from d2gslam_warp.tracking.pyramid import level_sizes, moving_pyramid, reference_pyramid, surface_pyramid
from d2gslam_warp.warp_interop import launch

NOISE = Noise(sigma_color=0.05, sigma_depth=0.01, max_depth_gap=0.1, damping=1e-4, min_pixels=50)


def pair(sequence, a: int, b: int, device: str, levels: int):
    """Frame ``b`` as the reference, frame ``a`` as the image (and surface) moved onto it, and the
    true motion from ``b``'s camera to ``a``'s (float64)."""
    fa, fb = sequence[a], sequence[b]
    oa = Observation.from_frame(fa, sequence.intrinsics, device)
    ob = Observation.from_frame(fb, sequence.intrinsics, device)
    sizes = level_sizes(oa.intrinsics.width, oa.intrinsics.height, levels, 16)
    reference = reference_pyramid(ob.rgb, ob.depth, ob.intrinsics, sizes)
    moving = moving_pyramid(oa.rgb, None, oa.intrinsics, sizes)
    surface = surface_pyramid(oa.depth, None, oa.intrinsics, sizes)
    return reference, moving, surface, np.linalg.inv(fa.T_wc_gt) @ fb.T_wc_gt


@pytest.mark.parametrize("device", DEVICES)
def test_photometric_gradient_matches_finite_differences_of_the_cost(static_synthetic, device):
    """J^T W r of the photometric residuals is the derivative of their summed robust cost along
    each twist direction (left perturbation in the moved camera), away from the minimum. (The
    point-to-plane cost jumps where a point's nearest pixel changes, so it has no finite
    difference to compare with; the alignment tests below check that term.)"""
    reference, moving, surface, M_true = pair(open_tum_sequence(static_synthetic), 10, 11, device, 1)
    aligner = GaussNewtonAligner(Noise(0.05, 1e6, 0.1, 1e-4, 50))
    identity = torch.eye(4, device=device)
    xi0 = torch.tensor([0.004, -0.003, 0.005, 0.002, 0.003, -0.002], device=device)
    M0 = se3_exp(xi0) @ torch.tensor(M_true, dtype=torch.float32, device=device)

    def evaluate(M):
        _, gradient, stats = aligner.normal_equations(reference[0], moving[0], surface[0], M, identity)
        return gradient.double().cpu(), float(stats[0])

    gradient, _ = evaluate(M0)
    step = 2e-5
    numeric = torch.zeros(6, dtype=torch.float64)
    for k in range(6):
        e = torch.zeros(6, device=device)
        e[k] = step
        numeric[k] = (evaluate(se3_exp(e) @ M0)[1] - evaluate(se3_exp(-e) @ M0)[1]) / (2 * step)
    assert float((gradient - numeric).norm() / numeric.norm()) < 0.05, (gradient, numeric)


def test_the_six_by_six_solve_matches_numpy():
    @wp.kernel
    def solve(A: wp.array(dtype=wp.spatial_matrix), b: wp.array(dtype=wp.spatial_vector),
              x: wp.array(dtype=wp.spatial_vector)):
        x[0] = solve_spd(A[0], b[0])

    rng = np.random.default_rng(0)
    B = rng.normal(size=(6, 6))
    A = B @ B.T + 0.1 * np.eye(6)
    b = rng.normal(size=6)
    x = torch.zeros(1, 6)
    launch(solve, 1, torch.device("cpu"), A=torch.tensor(A[None], dtype=torch.float32),
           b=torch.tensor(b[None], dtype=torch.float32), x=x)
    np.testing.assert_allclose(x[0].numpy(), np.linalg.solve(A, b), rtol=1e-3, atol=1e-4)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("gap", [1, 5])
def test_aligns_frames_to_their_exact_relative_pose(static_synthetic, device, gap):
    """Frames 1 and 5 apart (0.8 to 5.6 cm of camera motion), started from no motion: the
    alignment lands within 6 mm (0.15 pixel at the scene's 2 m at this size) and 0.3 degrees of the
    true motion, and within 40 % of it."""
    sequence = open_tum_sequence(static_synthetic)
    aligner = GaussNewtonAligner(NOISE)
    for a in (10, 30):
        reference, moving, surface, M_true = pair(sequence, a, a + gap, device, 3)
        identity = torch.eye(4, device=device)
        result = aligner.align(reference, moving, surface, identity, identity, [6, 5, 4])
        E = np.linalg.inv(M_true) @ result.M.double().cpu().numpy()
        motion = np.linalg.norm(M_true[:3, 3])
        angle = np.degrees(np.arccos(np.clip((np.trace(E[:3, :3]) - 1) / 2, -1, 1)))
        error = np.linalg.norm(E[:3, 3])
        assert error < min(0.006, 0.4 * motion), (a, error, motion)
        assert angle < 0.3
        assert result.pixels > 0.5 * reference[0].depth.numel()


@pytest.mark.cuda
def test_the_alignment_runs_without_a_host_sync(static_synthetic):
    """On CUDA, the alignment of a frame to another (three pyramids of three levels built, then 15
    iterations) runs with torch's sync debug mode set to raise on any host synchronisation, and
    the pose it leaves on the device is as good as the tested alignment's; ``.item()`` under the
    same mode raises, so the mode is on and the check can fail."""
    device = "cuda:0"
    sequence = open_tum_sequence(static_synthetic)
    aligner = GaussNewtonAligner(NOISE)
    identity = torch.eye(4, device=device)
    warm = pair(sequence, 10, 11, device, 3)
    aligner.align(*warm[:3], identity, identity, [6, 5, 4])
    moved, aligned = (Observation.from_frame(sequence[i], sequence.intrinsics, device) for i in (30, 31))
    sizes = level_sizes(moved.intrinsics.width, moved.intrinsics.height, 3, 16)
    torch.cuda.synchronize()
    torch.cuda.set_sync_debug_mode("error")
    try:
        reference = reference_pyramid(aligned.rgb, aligned.depth, aligned.intrinsics, sizes)
        moving = moving_pyramid(moved.rgb, None, moved.intrinsics, sizes)
        surface = surface_pyramid(moved.depth, None, moved.intrinsics, sizes)
        best, _, iterations = aligner.iterate(reference, moving, surface, identity, identity, [6, 5, 4])
        with pytest.raises(RuntimeError):
            best.sum().item()
    finally:
        torch.cuda.set_sync_debug_mode("default")
    M_true = np.linalg.inv(sequence[30].T_wc_gt) @ sequence[31].T_wc_gt
    E = np.linalg.inv(M_true) @ best[0].double().cpu().numpy()
    assert iterations == 15
    assert np.linalg.norm(E[:3, 3]) < min(0.006, 0.4 * np.linalg.norm(M_true[:3, 3]))
