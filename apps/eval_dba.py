"""Dense bundle adjustment of a sequence's ground-truth keyframes: pose noise in, ATE out.

Every ``--every``-th of the first ``--frames`` frames of a sequence with ground-truth poses
becomes a keyframe of the pipeline's keyframe graph (``tracking/graph.py``: DIS flow on the real
images, forward-backward checks, the sequence's ground-truth motion masks where it has them), and
the final pass of ``dba`` (all keyframes, the first held fixed) runs twice: from the
ground-truth poses, where any motion is the error the flow leaves in the solution (its floor),
and from the ground-truth poses moved by random twists (``--sigma-t`` metres and ``--sigma-r``
radians per component, the first keyframe untouched). The first keyframe fixes the gauge at its
ground truth, so the ATE (RMSE of camera centres) needs no alignment; the ATE after an SE(3)
alignment, as the pipeline reports it over a run, is given too.

Prints a table and writes JSON. Usage:
``python apps/eval_dba.py --data SEQ [--config configs/synthetic.yaml] [--set dba.stride=4] --out eval_dba.json``
"""

import argparse
import sys
import time

import torch

from d2gslam_warp.cli import report
from d2gslam_warp.config import load_config
from d2gslam_warp.data.open import open_sequence
from d2gslam_warp.device import check_device
from d2gslam_warp.errors import InputError
from d2gslam_warp.eval.trajectory import align_trajectory
from d2gslam_warp.geometry.se3 import se3_exp
from d2gslam_warp.tracking.adjust import BundleAdjuster


def camera_rmse(T_a: torch.Tensor, T_b: torch.Tensor) -> float:
    """RMSE of the camera centres of two pose sets [K, 4, 4] (camera-to-world), metres."""
    return float(torch.sqrt(((T_a[:, :3, 3] - T_b[:, :3, 3]) ** 2).sum(1).mean()))


def aligned_rmse(T_est: torch.Tensor, T_gt: torch.Tensor) -> float:
    """:func:`camera_rmse` after the SE(3) alignment of the estimate onto the ground truth (as the
    pipeline's ATE over a run)."""
    aligned = align_trajectory(T_est.double().cpu().numpy(), T_gt.double().cpu().numpy(), "se3")[0]
    return camera_rmse(torch.from_numpy(aligned), T_gt.double().cpu())


def perturb(T_wc: torch.Tensor, sigma_t: float, sigma_r: float, seed: int) -> torch.Tensor:
    """``exp(xi_k) T_wc_k`` with ``xi_k = (rho, phi)`` drawn with std (sigma_t, sigma_r) per
    component; keyframe 0 unchanged. ``T_wc``: [K, 4, 4] float32."""
    g = torch.Generator().manual_seed(seed)
    k = T_wc.shape[0]
    xi = torch.cat([torch.randn(k, 3, generator=g) * sigma_t, torch.randn(k, 3, generator=g) * sigma_r], dim=1)
    xi[0] = 0.0
    return se3_exp(xi.double()).float().to(T_wc.device) @ T_wc


def evaluate(args: argparse.Namespace) -> dict:
    check_device(args.device, "--device")
    for flag, value in (("--every", args.every), ("--frames", args.frames)):
        if value < 1:
            raise InputError(f"{flag}: must be >= 1, got {value}")
    for flag, value in (("--sigma-t", args.sigma_t), ("--sigma-r", args.sigma_r)):
        if not value >= 0.0:
            raise InputError(f"{flag}: must be >= 0, got {value}")
    cfg = load_config(args.config, args.set)
    cfg.data.max_frames = args.frames
    seq = open_sequence(args.data, cfg.data, cfg.camera)
    picks = list(range(0, len(seq), args.every))
    if len(picks) < 2:
        raise InputError(f"--data {args.data}: {len(seq)} frames give fewer than 2 keyframes at --every {args.every}")
    adjuster = BundleAdjuster(cfg.dba, seq.intrinsics)
    poses = []
    t0 = time.perf_counter()
    for k in picks:
        frame = seq[k]
        if frame.T_wc_gt is None:
            raise InputError(f"--data {args.data}: frame {k} (t = {frame.timestamp:.6f}) has no ground-truth pose")
        poses.append(torch.as_tensor(frame.T_wc_gt, dtype=torch.float32))
        static = None if frame.motion_mask_gt is None else torch.from_numpy(~frame.motion_mask_gt)
        adjuster.add_keyframe(torch.from_numpy(frame.rgb).float() / 255.0, torch.from_numpy(frame.depth), static,
                              torch.stack(poses).to(args.device))
    graph_s = time.perf_counter() - t0
    T_gt = torch.stack(poses).to(args.device)
    starts = {"ground truth": T_gt, "perturbed": perturb(T_gt, args.sigma_t, args.sigma_r, args.seed)}
    rows = []
    for name, T_init in starts.items():
        t0 = time.perf_counter()
        adj = adjuster.final(T_init)
        solve_s = time.perf_counter() - t0
        T_out = adj.motion @ T_init
        rows.append({"start": name, "ate_before_m": camera_rmse(T_init, T_gt), "ate_after_m": camera_rmse(T_out, T_gt),
                     "ate_after_se3_m": aligned_rmse(T_out, T_gt),
                     "iterations": adj.report.iterations if adj.report else 0,
                     "accepted": adj.report.accepted if adj.report else 0, "solve_s": solve_s})
    corr, pairs = adjuster.graph.correspondences(list(range(len(picks))), torch.device(args.device))
    return {"data": str(args.data), "size": [seq.intrinsics.width, seq.intrinsics.height],
            "keyframes": len(picks), "every": args.every, "edges": len(pairs),
            "correspondences": int(corr.offsets[-1]), "graph_s": graph_s,
            "sigma_t": args.sigma_t, "sigma_r": args.sigma_r, "seed": args.seed, "runs": rows}


def print_table(result: dict) -> None:
    w, h = result["size"]
    print(f"{w}x{h}: {result['keyframes']} keyframes, {result['edges']} edges, "
          f"{result['correspondences']} correspondences (graph built in {result['graph_s']:.1f} s)")
    print(f"{'start':14s} {'ATE before cm':>14s} {'ATE after cm':>13s} {'aligned cm':>10s} {'iterations':>10s} "
          f"{'solve s':>8s}")
    for r in result["runs"]:
        print(f"{r['start']:14s} {100 * r['ate_before_m']:14.3f} {100 * r['ate_after_m']:13.3f} "
              f"{100 * r['ate_after_se3_m']:10.3f} "
              f"{r['iterations']:10d} {r['solve_s']:8.2f}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, help="sequence folder with ground-truth poses")
    parser.add_argument("--config", default=None, help="config file (default: the built-in defaults)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override")
    parser.add_argument("--every", type=int, default=3, help="one keyframe every this many frames")
    parser.add_argument("--frames", type=int, default=24, help="frames read from the start of the sequence")
    parser.add_argument("--sigma-t", type=float, default=0.01, help="translation noise per component, metres")
    parser.add_argument("--sigma-r", type=float, default=0.005, help="rotation noise per component, radians")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--out", default="eval_dba.json")
    args = parser.parse_args(argv)
    return report("eval_dba", lambda: evaluate(args), print_table, args.out)


if __name__ == "__main__":
    sys.exit(main())
