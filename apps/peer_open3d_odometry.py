"""Peer baseline: Open3D RGB-D odometry (hybrid term, frame to frame) on a TUM folder, ATE per scale.

For each ``--scale`` the folder is opened with ``open_tum_sequence`` (the reader the SLAM system
uses, so the same frames, resizing and intrinsics), the frames are registered pairwise with
``d2gslam_warp.eval.peer_odometry.open3d_rgbd_odometry`` and the chained trajectory (first pose
identity) is scored against ``DIR/groundtruth.txt`` with the project's evaluator: ATE after SE(3)
alignment and RPE over consecutive frames, timestamps matched within ``--max-dt`` (the protocol of
``d2gslam eval --gt DIR/groundtruth.txt``).

Prints a table and writes JSON; with ``--traj-dir`` also the trajectories (TUM format).
Times are wall clock on this machine's CPU: ``odo ms`` inside Open3D per registered pair,
``total ms`` per frame including reading and resizing the images.

Usage: ``python apps/peer_open3d_odometry.py --data DIR [--scale 1.0 0.5 0.25] [--out JSON]
[--traj-dir DIR] [--max-frames N] [--depth-max M] [--depth-diff-max M] [--min-overlap F]``
"""

import argparse
import os
import sys
import time
from pathlib import Path

from d2gslam_warp.cli import Parser
from d2gslam_warp.data.tum import open_tum_sequence
from d2gslam_warp.errors import InputError
from d2gslam_warp.eval.peer_odometry import open3d_rgbd_odometry
from d2gslam_warp.eval.trajectory import ate, protocol_sentence, rpe
from d2gslam_warp.io.json_text import json_text
from d2gslam_warp.io.trajectory import read_tum_trajectory, write_text_atomic, write_tum_trajectory
from d2gslam_warp.open3d_loader import import_open3d

PROG = "peer_open3d_odometry"


def build_parser() -> Parser:
    """The command-line options."""
    parser = Parser(prog=PROG, description=__doc__.split("\n")[0])
    parser.add_argument("--data", required=True, help="TUM-layout folder with groundtruth.txt")
    parser.add_argument("--scale", type=float, nargs="+", default=[1.0, 0.5, 0.25],
                        help="image scales in (0, 1] to run at (default 1.0 0.5 0.25)")
    parser.add_argument("--max-frames", type=int, default=None, help="use only the first N frames")
    parser.add_argument("--depth-max", type=float, default=3.0, help="depth truncation, metres")
    parser.add_argument("--depth-diff-max", type=float, default=0.07,
                        help="correspondence depth gate, metres")
    parser.add_argument("--min-overlap", type=float, default=0.05,
                        help="fewest correspondences for a registered pair, as a fraction of the pixels")
    parser.add_argument("--max-dt", type=float, default=0.02, help="timestamp matching tolerance, seconds")
    parser.add_argument("--out", default="peer_open3d_odometry.json", help="JSON file to write")
    parser.add_argument("--traj-dir", default=None, help="folder for the trajectories (TUM format)")
    return parser


def read_groundtruth(folder: Path):
    """``(timestamps [M] float64 s, T_wc [M, 4, 4] float64)`` of ``folder/groundtruth.txt``."""
    gt_file = folder / "groundtruth.txt"
    if not gt_file.is_file():
        raise InputError(f"{gt_file}: ground truth not found (ATE needs it)")
    return read_tum_trajectory(gt_file)


def run_scale(args: argparse.Namespace, scale: float, gt: tuple) -> dict:
    """Odometry and its accuracy at one image scale, as a JSON-ready row.

    The row holds the image ``scale``, size, frame count, failures, iterations, times, the
    :func:`ate` dict under ``"ate"`` and the :func:`rpe` dict under ``"rpe"``.

    Args:
        args: parsed options (data folder, depth settings, max_dt, traj_dir).
        scale: image scale in (0, 1].
        gt: ``(timestamps, T_wc)`` ground truth, camera-to-world.
    """
    start = time.perf_counter()
    seq = open_tum_sequence(args.data, scale=scale, max_frames=args.max_frames)
    result = open3d_rgbd_odometry(seq, depth_max=args.depth_max, depth_diff_max=args.depth_diff_max,
                                  min_overlap=args.min_overlap)
    total_s = time.perf_counter() - start
    t_est, names = seq.timestamps, (f"odometry at scale {scale:g}", f"{args.data}/groundtruth.txt")
    row = {"scale": scale, "width": seq.intrinsics.width, "height": seq.intrinsics.height, "frames": len(seq),
           "failures": result.failures, "iterations_per_level": list(result.iterations),
           "odometry_ms_per_pair": 1e3 * result.odometry_seconds / max(1, len(seq) - 1),
           "total_ms_per_frame": 1e3 * total_s / len(seq)}
    row["ate"] = ate(t_est, result.T_wc, *gt, max_dt=args.max_dt, names=names)
    row["rpe"] = rpe(t_est, result.T_wc, *gt, max_dt=args.max_dt, names=names)
    if args.traj_dir is not None:
        path = Path(args.traj_dir) / f"open3d_odometry_scale{scale:g}.txt"
        write_tum_trajectory(path, t_est, result.T_wc,
                             header=f"Open3D RGB-D odometry (hybrid), frame to frame, scale {scale:g}, "
                                    f"first pose identity")
        row["trajectory"] = str(path)
    return row


def print_table(rows: list[dict]) -> None:
    """One line per scale: size, frames, ATE RMSE, RPE, failures, times."""
    print(f"{'scale':>6}{'size':>10}{'frames':>8}{'ATE cm':>8}{'RPE cm':>8}{'RPE deg':>9}{'fails':>7}"
          f"{'odo ms':>8}{'total ms':>10}")
    for r in rows:
        size = f"{r['width']}x{r['height']}"
        ate_cm, rpe_cm, rpe_deg = 100 * r["ate"]["ate_rmse_m"], 100 * r["rpe"]["rpe_trans_m"], r["rpe"]["rpe_rot_deg"]
        print(f"{r['scale']:>6g}{size:>10}{r['frames']:>8}{ate_cm:>8.2f}{rpe_cm:>8.2f}{rpe_deg:>9.3f}"
              f"{r['failures']:>7}{r['odometry_ms_per_pair']:>8.1f}{r['total_ms_per_frame']:>10.1f}")


def run(args: argparse.Namespace) -> int:
    """Run every requested scale, print the table, write JSON (and trajectories)."""
    folder = Path(args.data)
    if not folder.is_dir():
        raise InputError(f"{folder}: data folder not found")
    gt = read_groundtruth(folder)
    o3d = import_open3d()

    if args.traj_dir is not None:
        Path(args.traj_dir).mkdir(parents=True, exist_ok=True)
    rows = [run_scale(args, scale, gt) for scale in args.scale]
    result = {"method": "Open3D compute_rgbd_odometry, RGBDOdometryJacobianFromHybridTerm, frame to frame "
                        "from identity, poses chained, first pose identity",
              "data": str(folder.resolve()), "open3d": o3d.__version__, "cpu_count": os.cpu_count(),
              "depth_max_m": args.depth_max, "depth_diff_max_m": args.depth_diff_max, "min_overlap": args.min_overlap,
              "protocol": protocol_sentence("se3", args.max_dt), "rows": rows}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(args.out, json_text(result))
    print_table(rows)
    print(f"wrote {args.out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status (2 with a one-line message for bad input)."""
    args = build_parser().parse_args(argv)
    try:
        return run(args)
    except InputError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
