"""Time interpolation of the dynamic map: how well a run renders the input frames it never saw.

The run maps every other frame (``d2gslam run ... --set data.stride=2``). Every input frame is
then rendered from the run's final maps and scored against its colour image (PSNR and SSIM, over
the whole image and over the ground-truth moving region, ``eval/reconstruction.py``):

* mapped frames: at their estimated pose and their own time;
* skipped frames (not mapped, between the first and the last mapped frame): at the pose
  interpolated between the bracketing mapped frames' estimated ``T_wc`` (translation lerp,
  rotation slerp) and at their own time;
* the nearest-time baseline: the same skipped frames at the same poses, the dynamic Gaussians
  sliced at the time of the nearest mapped frame instead. Only the time differs, so the gap
  between the two skipped rows is what slicing the 4D Gaussians at the frame's own time gains.

Frames outside the mapped time span are left out. The input is read with the run's resolved
``OUT/config.yaml`` (format, camera, scale) at stride 1 and without a frame limit; its image size
must match the run's ``OUT/intrinsics.json``. Times are seconds since the dynamic map's origin.

Prints a table (one row per set above; frames, mean PSNR dB, SSIM, moving-region PSNR dB and
SSIM) and, with ``--out``, writes JSON with every frame's scores, the means, the run and device.

Usage: ``python apps/eval_interpolation.py --run OUT --data DIR [--device cpu|cuda:0]
[--out result.json] [--quiet]``
"""

import math
import sys
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from d2gslam_warp.cli import Parser, quiet_warp, report
from d2gslam_warp.config import load_config
from d2gslam_warp.data.frame import Frame, Sequence
from d2gslam_warp.data.open import open_sequence
from d2gslam_warp.device import check_device
from d2gslam_warp.errors import InputError
from d2gslam_warp.eval.reconstruction import frame_scores, mean_scores
from d2gslam_warp.geometry.interpolation import interpolate_poses
from d2gslam_warp.geometry.se3 import se3_inverse
from d2gslam_warp.observation import Observation
from d2gslam_warp.progress import track
from d2gslam_warp.render import Camera, render
from d2gslam_warp.replay import RunMaps, load_run

MATCH_TOLERANCE_S = 1e-4
"""An input frame is a mapped one when their rgb timestamps differ by at most this, seconds."""
ROWS = (("mapped", "mapped frames"), ("skipped", "skipped, own time"),
        ("skipped_nearest_time", "skipped, nearest mapped time"))
"""Key in the result's ``means`` and label of each table row."""


def nearest_times(t_query: np.ndarray, t_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest reference time of each query time (the earlier one on a tie).

    Args:
        t_query: [M] float64 seconds, any order.
        t_ref: [N] float64 seconds, sorted increasing, N >= 1.

    Returns:
        ``(index, gap)``: [M] int index into ``t_ref`` and [M] float64 ``|t_ref[index] - t_query|``, seconds.
    """
    hi = np.minimum(np.searchsorted(t_ref, t_query), len(t_ref) - 1)
    lo = np.maximum(hi - 1, 0)
    index = np.where(np.abs(t_ref[lo] - t_query) <= np.abs(t_ref[hi] - t_query), lo, hi)
    return index, np.abs(t_ref[index] - t_query)


def split_frames(input_t: np.ndarray, mapped_t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Which input frames the run mapped, and which it skipped inside its time span.

    Args:
        input_t: [M] float64 rgb timestamps of the input frames at stride 1, sorted increasing, seconds.
        mapped_t: [N] float64 rgb timestamps of the run's frames (``trajectory.txt``), sorted increasing.

    Returns:
        ``(mapped, skipped)``: [N] int input index of each run frame (-1 where no input frame lies
        within ``MATCH_TOLERANCE_S``) and [K] int increasing input indices of the frames strictly
        between the first and the last run frame that match no run frame.
    """
    index, gap = nearest_times(mapped_t, input_t)
    mapped = np.where(gap <= MATCH_TOLERANCE_S, index, -1)
    _, gap_to_run = nearest_times(input_t, mapped_t)
    inside = (input_t > mapped_t[0]) & (input_t < mapped_t[-1])
    return mapped, np.flatnonzero(inside & (gap_to_run > MATCH_TOLERANCE_S))


def open_input(run_dir: Path, data_dir: str | Path, maps: RunMaps) -> Sequence:
    """The input sequence read as the run read it (``OUT/config.yaml``), at stride 1, every frame.

    Raises:
        InputError: missing or invalid config, unreadable input, or images of another size than
            the run's ``intrinsics.json``.
    """
    config_path = run_dir / "config.yaml"
    config = load_config(config_path, ["data.stride=1", "data.max_frames=null"])
    sequence = open_sequence(data_dir, config.data, config.camera)
    got, want = sequence.intrinsics, maps.intrinsics
    if (got.width, got.height) != (want.width, want.height):
        raise InputError(f"{run_dir / 'intrinsics.json'}: the run's images are {want.width}x{want.height} but "
                         f"{data_dir} reads as {got.width}x{got.height} with data.scale={config.data.scale} of "
                         f"{config_path} (is --data the run's input folder?)")
    return sequence


def render_color(maps: RunMaps, T_wc: np.ndarray, time: float, device: str) -> Tensor:
    """Colour [H, W, 3] float32 RGB (unclamped) of the static and dynamic maps seen from the
    camera-to-world pose ``T_wc`` [4, 4], the dynamic Gaussians sliced at ``time`` (seconds since
    the dynamic map's origin)."""
    T_cw = se3_inverse(torch.as_tensor(T_wc, dtype=torch.float32, device=device))
    with torch.no_grad():
        return render(Camera(T_cw, maps.intrinsics), maps.static, maps.dynamic, time).color


def score_frame(maps: RunMaps, frame: Frame, T_wc: np.ndarray, time: float, device: str) -> dict[str, float]:
    """``frame_scores`` of ``frame`` rendered at pose ``T_wc`` [4, 4] and ``time`` (seconds); the moving
    region is the frame's ground-truth motion mask (NaN moving scores without one)."""
    rgb = Observation.from_frame(frame, maps.intrinsics, device).rgb
    region = None if frame.motion_mask_gt is None else torch.from_numpy(frame.motion_mask_gt).to(device)
    return frame_scores(render_color(maps, T_wc, time, device), rgb, region)


def finite(scores: dict[str, float]) -> dict[str, float | None]:
    """Scores for JSON: NaN (no moving region) as None."""
    return {key: value if math.isfinite(value) else None for key, value in scores.items()}


def evaluate(run_dir: str | Path, data_dir: str | Path, device: str, progress: bool = True) -> dict:
    """Score the run's mapped frames, its skipped frames and the nearest-time baseline (module docstring).

    Returns:
        ``run``, ``data``, ``device``, ``size`` [W, H], ``dynamic_gaussians``, ``time_origin``
        (seconds), ``means`` (``mean_scores`` of each row of ``ROWS``, unprefixed keys) and
        ``frames``: ``mapped`` (input ``index``, ``timestamp``, ``time_s``, ``scores``) and
        ``skipped`` (the same, plus ``T_wc`` [4][4] interpolated camera-to-world pose,
        ``nearest_time_s`` and ``nearest_time_scores``).

    Raises:
        InputError: bad device, run directory or input folder, or no skipped frame.
    """
    check_device(device, "--device")
    run_dir = Path(run_dir)
    maps = load_run(run_dir, device)
    sequence = open_input(run_dir, data_dir, maps)
    input_t = sequence.timestamps
    mapped, skipped = split_frames(input_t, maps.timestamps)
    if (mapped < 0).any():
        t = maps.timestamps[np.argmax(mapped < 0)]
        raise InputError(f"{data_dir}: no input frame at timestamp {t:.6f} of {run_dir / 'trajectory.txt'} "
                         f"(is --data the run's input folder?)")
    if not len(skipped):
        raise InputError(f"{run_dir / 'trajectory.txt'}: the run mapped every input frame of {data_dir} inside "
                         f"its time span; map with --set data.stride=2 to leave frames to interpolate")
    T_wc, _ = interpolate_poses(input_t[skipped], maps.timestamps, maps.poses_wc, max_gap=math.inf)
    nearest, _ = nearest_times(input_t[skipped], maps.timestamps)
    origin = maps.time_origin

    mapped_scores = [score_frame(maps, sequence[i], maps.poses_wc[j], float(maps.timestamps[j] - origin), device)
                     for j, i in track(list(enumerate(mapped)), len(mapped), "mapped frames", enabled=progress)]
    own_scores, nearest_scores = [], []
    for j, i in track(list(enumerate(skipped)), len(skipped), "skipped frames", enabled=progress):
        frame = sequence[i]
        own_scores.append(score_frame(maps, frame, T_wc[j], float(input_t[i] - origin), device))
        nearest_scores.append(score_frame(maps, frame, T_wc[j], float(maps.timestamps[nearest[j]] - origin), device))
    mapped_frames = [{"index": int(i), "timestamp": float(input_t[i]), "time_s": float(maps.timestamps[j] - origin),
                      "scores": finite(mapped_scores[j])} for j, i in enumerate(mapped)]
    skipped_frames = [{"index": int(i), "timestamp": float(input_t[i]), "time_s": float(input_t[i] - origin),
                       "T_wc": T_wc[j].tolist(), "scores": finite(own_scores[j]),
                       "nearest_time_s": float(maps.timestamps[nearest[j]] - origin),
                       "nearest_time_scores": finite(nearest_scores[j])} for j, i in enumerate(skipped)]
    means = {"mapped": mean_scores(mapped_scores, prefix=""), "skipped": mean_scores(own_scores, prefix=""),
             "skipped_nearest_time": mean_scores(nearest_scores, prefix="")}
    return {"run": str(run_dir), "data": str(data_dir), "device": device,
            "size": [maps.intrinsics.width, maps.intrinsics.height],
            "dynamic_gaussians": 0 if maps.dynamic is None else len(maps.dynamic), "time_origin": origin,
            "means": means, "frames": {"mapped": mapped_frames, "skipped": skipped_frames}}


def print_table(result: dict) -> None:
    """The means of every row of ``ROWS``; '-' where no frame has a moving region."""
    w, h = result["size"]
    print(f"time interpolation of {result['run']}, {w}x{h}, {result['device']}, "
          f"{result['dynamic_gaussians']} dynamic Gaussians")
    print(f"{'':<30}{'frames':>7}{'PSNR dB':>9}{'SSIM':>7}{'moving PSNR dB':>16}{'moving SSIM':>13}")
    for key, label in ROWS:
        m = result["means"][key]
        frames = len(result["frames"]["mapped" if key == "mapped" else "skipped"])

        def cell(name: str, width: int, digits: int) -> str:
            return f"{'-':>{width}}" if m[name] is None else f"{m[name]:>{width}.{digits}f}"

        print(f"{label:<30}{frames:>7}{cell('psnr_db', 9, 2)}{cell('ssim', 7, 3)}"
              f"{cell('dynamic_psnr_db', 16, 2)}{cell('dynamic_ssim', 13, 3)}")
    moving = {key: result["means"][key]["dynamic_frames"] for key, _ in ROWS}
    print(f"moving region: ground-truth motion masks, over the {moving['mapped']} mapped and "
          f"{moving['skipped']} skipped frames that have one")


def main(argv: list[str] | None = None) -> int:
    parser = Parser(prog="eval_interpolation", description=__doc__.splitlines()[0])
    parser.add_argument("--run", required=True, help="run directory written by 'd2gslam run' (e.g. with "
                                                     "--set data.stride=2)")
    parser.add_argument("--data", required=True, help="the run's input folder")
    parser.add_argument("--device", default="cuda:0" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--out", help="write the result as JSON to this file")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    args = parser.parse_args(argv)
    quiet_warp()
    return report("eval_interpolation", lambda: evaluate(args.run, args.data, args.device, progress=not args.quiet),
                  print_table, args.out)


if __name__ == "__main__":
    sys.exit(main())
