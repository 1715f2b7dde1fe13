"""Benchmark of the whole pipeline: time per frame and stage, memory, map sizes and accuracy.

Sequences (``--sequences``, comma-separated):

* ``synthetic``: the synthetic dynamic sequence (seed 1, three movers) at ``--size``;
* ``inserted``: two movers ray-cast into the TUM clip ``--tum`` (seed 0), resized to ``--size``;
* ``tum``: the TUM clip itself, resized to ``--size``.

Each runs through ``d2gslam run`` with its dataset's config (``configs/synthetic.yaml`` or
``configs/tum.yaml``) and the ``--set`` overrides. Per frame (means over the frames after the
first, as the paper's runtime table): motion separation, tracking (both stages), static mapping
(keyframe expansion, optimisation and pruning, spread over all frames), dynamic modelling, dense
bundle adjustment, their total and the frames per second it gives; peak GPU memory (torch's
allocations, per run), the process's peak resident memory so far, static and dynamic Gaussians at
the end; and from the same run ATE, whole-image
PSNR of the final maps and mask IoU, so that speed and accuracy are read together.

Variants (``--variant "NAME KEY=VALUE ..."``, repeatable; ``--ablation`` for the standard set,
:data:`ABLATION`) run every sequence again with their overrides on top of ``--set``, and
``--repeat N`` runs each with ``run.seed`` 0..N-1, so that a difference between variants can be
read against the spread between seeds. A second table gives each run's image quality (whole-image
and moving-region PSNR and SSIM, keyframe PSNR of the static map, the dynamic map's alpha on the
background) with its map sizes, ATE and mask IoU; with repeats, a third gives each variant's mean
and spread (largest minus smallest).

Then (``--count-frames``, 0 to skip) each sequence's first frames run again under torch's
profiler, for a last table: per stage and frame (frames 2..K), the optimisation steps (tracking:
both stages' iterations; static mapping: ``mapping.iterations`` a keyframe; dynamic modelling:
``dynamic.iterations`` a frame with moving content), and on CUDA the kernel launch calls, CUDA
graph replays, kernels the GPU ran and host syncs (:mod:`d2gslam_warp.profiling`); on every device
the host time per step (the stage's time less its time blocked in syncs, under the profiler, so
somewhat inflated).

Prints the tables and writes JSON (every run's full ``metrics.json`` included).

Usage: ``python apps/bench_slam.py --device cuda:0 --size 640x480 --frames 60
[--sequences synthetic,inserted,tum] [--tum ../shared/data/tum_fr1_xyz_37] [--set KEY=VALUE ...]
[--count-frames 6] [--variant "NAME KEY=VALUE ..." | --ablation] [--repeat N] [--work DIR] --out bench_slam.json``
"""

import argparse
import math
import platform
import statistics
import sys
import tempfile
from pathlib import Path

import torch

from d2gslam_warp.cli import parse_size, report
from d2gslam_warp.config import load_config
from d2gslam_warp.data.open import open_sequence
from d2gslam_warp.data.synthetic import generate_insert, generate_synthetic
from d2gslam_warp.data.tum import open_tum_sequence
from d2gslam_warp.errors import InputError
from d2gslam_warp.observation import Observation
from d2gslam_warp.pipeline import Pipeline
from d2gslam_warp.profiling import FRAME_RANGE, spans_of, stage_counts
from d2gslam_warp.run import run

SEQUENCES = ("synthetic", "inserted", "tum")
CONFIGS = Path(__file__).resolve().parents[1] / "configs"
STAGES = {"separation": "separation_ms", "tracking": "tracking_ms", "mapping": "mapping_ms",
          "dynamic": "dynamic_ms", "dba": "dba_ms"}
"""Table column -> ``metrics.json`` ``timings`` key."""
TARGET_TOTAL_MS = 100.0
TARGET_SEPARATION_MS = 10.0
"""Issue targets per 640x480 frame on an H100."""
ABLATION = {
    "default": [],
    "no_static_densification": ["mapping.densify_every=0"],
    "no_split": ["mapping.split_pixels=0"],
    "no_dynamic_restriction": ["dynamic.preserve_background=false"],
    "no_birth_bound": ["dynamic.birth_bound=false"],
    "no_replay": ["dynamic.retrospective=false"],
    "no_motion_consistency": ["dynamic.lambda_motion=0"],
    "no_dynamic_map": ["dynamic.enabled=false"],
}
"""``--ablation``: variant name -> its overrides."""
QUALITY = {"psnr_db": "render_psnr_db", "ssim": "render_ssim", "moving_psnr_db": "render_dynamic_psnr_db",
           "moving_ssim": "render_dynamic_ssim", "keyframe_psnr_db": "keyframe_psnr_db",
           "background_dynamic_alpha": "render_background_dynamic_alpha"}
"""Row key -> ``metrics.json`` key of the image-quality scores."""
SUMMARY = ("psnr_db", "ssim", "moving_psnr_db", "moving_ssim", "keyframe_psnr_db", "background_dynamic_alpha",
           "ate_cm", "mask_iou", "dynamic_gaussians", "total_ms")
"""Row keys averaged over the seeds of a variant."""


def parse_variants(texts: list[str], ablation: bool) -> dict[str, list[str]]:
    """``--variant`` texts (``"NAME KEY=VALUE ..."``) and ``--ablation`` -> name -> overrides; only
    ``default`` (no overrides) when neither is given."""
    if ablation and texts:
        raise InputError("--variant: give variants or --ablation, not both")
    if ablation:
        return dict(ABLATION)
    variants = {}
    for text in texts:
        name, *overrides = text.split()
        if not name.replace("_", "").replace("-", "").isalnum() or name in variants:
            raise InputError(f"--variant {text!r}: start with a new name of letters, digits, '_' or '-'")
        if any("=" not in o for o in overrides):
            raise InputError(f"--variant {text!r}: overrides are KEY=VALUE")
        load_config(None, overrides)
        variants[name] = overrides
    return variants or {"default": []}


def sequence_names(text: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    unknown = [n for n in names if n not in SEQUENCES]
    if unknown or not names:
        what = f"unknown {unknown[0]!r}" if unknown else "none given"
        raise InputError(f"--sequences: {what} (choose from {', '.join(SEQUENCES)})")
    return names


def prepare(name: str, args, work: Path, width: int, height: int) -> tuple[Path, str, list[str]]:
    """The data folder, config file and extra overrides of one sequence."""
    if name == "synthetic":
        data = generate_synthetic(work / "synthetic", width, height, args.frames, seed=1, progress=False)
        return data, "synthetic.yaml", []
    tum = Path(args.tum)
    if not (tum / "rgb.txt").is_file():
        raise InputError(f"--tum {tum}: not a TUM folder (needed by the '{name}' sequence)")
    k = open_tum_sequence(tum).intrinsics
    scale = width / k.width
    if round(k.height * scale) != height:
        raise InputError(f"--size {width}x{height}: the '{name}' sequence is {k.width}x{k.height}; choose the same "
                         "aspect ratio")
    overrides = [f"data.scale={scale}", f"data.max_frames={args.frames}"]
    if name == "inserted":
        data = generate_insert(tum, work / "inserted", seed=0, objects=2, progress=False, max_frames=args.frames)
        return data, "synthetic.yaml", overrides
    return tum, "tum.yaml", overrides


def row(name: str, metrics: dict) -> dict:
    t = metrics["timings"]
    stages = {column: t[key]["mean"] for column, key in STAGES.items()}
    total = t["frame_ms"]["mean"]
    return {"sequence": name, "frames": metrics["frames"], "size": metrics["size"], "ms": stages, "total_ms": total,
            "total_ms_median": t["frame_ms"]["median"], "fps": 1000.0 / total if total > 0 else None,
            "dynamic_ms_per_dynamic_frame": t["dynamic_ms_per_dynamic_frame"],
            "gpu_peak_mib": metrics["memory"]["gpu_peak_mib"], "ram_peak_mib": metrics["memory"]["ram_peak_mib"],
            "gaussians": metrics["gaussians"], "dynamic_gaussians": metrics["dynamic_gaussians"],
            "keyframes": metrics["keyframes"], "ate_cm": 100.0 * metrics["ate_rmse_m"] if "ate_rmse_m" in metrics
            else None, "mask_iou": metrics.get("mask_iou"),
            "tracking_iterations": metrics.get("tracking_iterations_mean"),
            **{key: metrics.get(source) for key, source in QUALITY.items()}}


def stage_steps(config, stats: list) -> dict[str, float]:
    """Optimisation steps per frame of each stage with steps, over ``stats`` (FrameStats)."""
    n = len(stats)
    return {"tracking": sum(s.tracking_iterations + (s.joint_iterations or 0) for s in stats) / n,
            "mapping": config.mapping.iterations * sum(s.keyframe for s in stats) / n,
            "dynamic": config.dynamic.iterations * sum(s.dynamic_mapped for s in stats) / n}


def count_stages(config, data: Path) -> dict:
    """Run the sequence of ``config`` (already cut to the counted frames) under torch's profiler;
    per stage and frame after the first: steps, launches, graph replays, kernels, syncs (None on
    the CPU) and host milliseconds per step (per frame for stages without steps)."""
    device = torch.device(config.run.device)
    sequence = open_sequence(data, config.data, config.camera)
    pipeline = Pipeline(config, device)
    activities = [torch.profiler.ProfilerActivity.CPU]
    if device.type == "cuda":
        activities.append(torch.profiler.ProfilerActivity.CUDA)
    stats = []
    with torch.profiler.profile(activities=activities) as profile:
        for frame in sequence:
            with torch.profiler.record_function(FRAME_RANGE):
                stats.append(pipeline.process(Observation.from_frame(frame, sequence.intrinsics, device)).stats)
    counted = stats[1:]
    steps = stage_steps(config, counted)
    counts = stage_counts(spans_of(profile), tuple(STAGES))
    out = {}
    for stage, c in counts.items():
        per_frame = {key: getattr(c, key) / len(counted) if device.type == "cuda" else None
                     for key in ("launches", "graph_launches", "kernels", "syncs")}
        n_steps = steps.get(stage)
        host_ms = None if stage == "other" else c.host_ms / len(counted)  # no range: time not measured
        out[stage] = per_frame | {"steps": n_steps, "host_ms": host_ms,
                                  "host_ms_per_step": host_ms / n_steps if n_steps else None}
    return {"frames": len(counted), "stages": out}


def bench(args) -> dict:
    width, height = parse_size(args.size)
    names = sequence_names(args.sequences)
    if args.frames < 3:
        raise InputError(f"--frames: at least 3, got {args.frames}")
    if args.count_frames < 0 or args.count_frames == 1:
        raise InputError(f"--count-frames: 0 (none) or at least 2, got {args.count_frames}")
    if args.repeat < 1:
        raise InputError(f"--repeat: at least 1, got {args.repeat}")
    load_config(None, args.set)  # a bad override is named before any data is generated
    variants = parse_variants(args.variant, args.ablation)
    seeds = range(args.repeat)
    single = len(variants) == 1 and args.repeat == 1
    temporary = None if args.work else tempfile.TemporaryDirectory(prefix="bench_slam_")
    work = Path(args.work or temporary.name)
    work.mkdir(parents=True, exist_ok=True)
    try:
        prepared = {name: prepare(name, args, work / "data", width, height) for name in names}
        rows, runs, counts = [], {}, {}
        for name, (data, config_file, overrides) in prepared.items():
            for variant, changes in variants.items():
                for seed in seeds:
                    label = name if single else f"{name}/{variant}/seed{seed}"
                    settings = [f"run.device={args.device}", *overrides, *args.set, *changes, f"run.seed={seed}"]
                    config = load_config(CONFIGS / config_file, settings)
                    if args.device.startswith("cuda"):
                        torch.cuda.init()
                        torch.cuda.reset_peak_memory_stats(torch.device(args.device))
                    metrics = run(config, data, work / "runs" / label)
                    rows.append(row(name, metrics) | {"variant": variant, "seed": seed})
                    runs[label] = metrics
                    print(f"{label}: {metrics['frames']} frames, {rows[-1]['total_ms']:.1f} ms per frame",
                          file=sys.stderr)
                    if args.count_frames and name not in counts:  # the first variant's first seed
                        cut = [f"data.max_frames={min(args.count_frames, args.frames)}", "run.progress=false"]
                        counts[name] = count_stages(load_config(CONFIGS / config_file, [*settings, *cut]), data)
    finally:
        if temporary is not None:
            temporary.cleanup()
    return {"device": args.device, "gpu": torch.cuda.get_device_name(args.device) if args.device.startswith("cuda")
            else platform.processor() or platform.machine(), "size": [width, height], "frames": args.frames,
            "overrides": list(args.set), "variants": variants, "seeds": list(seeds),
            "targets": {"total_ms": TARGET_TOTAL_MS, "separation_ms": TARGET_SEPARATION_MS},
            "rows": rows, "counts": counts, "metrics": runs}


def cell(value, digits: int = 1) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def print_table(result: dict) -> None:
    w, h = result["size"]
    print(f"whole pipeline, {w}x{h}, {result['gpu']} ({result['device']}); ms per frame, means over frames 2..N"
          + (f"; overrides: {' '.join(result['overrides'])}" if result["overrides"] else ""))
    head = ["sequence", "variant", "seed", "frames", *STAGES, "total", "fps", "GPU MiB", "Gaussians", "dynamic G",
            "track it", "ATE cm", "PSNR dB", "moving PSNR", "mask IoU"]
    print_rows(head, ([r["sequence"], r["variant"], str(r["seed"]), str(r["frames"]),
                       *(cell(r["ms"][s]) for s in STAGES), cell(r["total_ms"]), cell(r["fps"], 2),
                       cell(r["gpu_peak_mib"], 0), str(r["gaussians"]),
                       str(r["dynamic_gaussians"]), cell(r["tracking_iterations"]), cell(r["ate_cm"], 2),
                       cell(r["psnr_db"], 2), cell(r["moving_psnr_db"], 2), cell(r["mask_iou"], 3)]
                      for r in result["rows"]))
    t = result["targets"]
    print(f"targets at 640x480 on an H100: total <= {t['total_ms']:.0f} ms, separation <= {t['separation_ms']:.0f} ms")
    print("\nimage quality of every frame rendered from the final maps (moving: over the ground-truth masks); "
          "keyframe PSNR of the static map alone; bg alpha: the dynamic map's alpha alone on the background")
    head = ["sequence", "variant", "seed", "PSNR dB", "SSIM", "moving PSNR", "moving SSIM", "keyframe PSNR",
            "bg alpha", "Gaussians", "dynamic G", "ATE cm", "mask IoU"]
    print_rows(head, ([r["sequence"], r["variant"], str(r["seed"]), cell(r["psnr_db"], 2), cell(r["ssim"], 3),
                       cell(r["moving_psnr_db"], 2), cell(r["moving_ssim"], 3), cell(r["keyframe_psnr_db"], 2),
                       cell(r["background_dynamic_alpha"], 4), str(r["gaussians"]), str(r["dynamic_gaussians"]),
                       cell(r["ate_cm"], 2), cell(r["mask_iou"], 3)]
                      for r in result["rows"]))
    if len(result["seeds"]) > 1:
        print_summary(summarise(result["rows"]), len(result["seeds"]))
    if result["counts"]:
        print_counts(result["counts"])


def print_rows(head: list[str], rows) -> None:
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for cells in rows:
        print("| " + " | ".join(cells) + " |")


def summarise(rows: list[dict]) -> list[dict]:
    """Per (sequence, variant) the mean and the spread (largest minus smallest) over its seeds of
    each :data:`SUMMARY` key (None where a run has no value)."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        groups.setdefault((r["sequence"], r["variant"]), []).append(r)
    out = []
    for (sequence, variant), group in groups.items():
        entry = {"sequence": sequence, "variant": variant, "runs": len(group)}
        for key in SUMMARY:
            values = [r[key] for r in group]
            missing = None in values or any(isinstance(v, float) and math.isnan(v) for v in values)
            entry[key] = None if missing else {"mean": statistics.fmean(values), "spread": max(values) - min(values)}
        out.append(entry)
    return out


def print_summary(summary: list[dict], seeds: int) -> None:
    print(f"\nmean (spread: largest minus smallest) over {seeds} seeds")
    digits = {"ssim": 3, "moving_ssim": 3, "mask_iou": 3, "background_dynamic_alpha": 4, "dynamic_gaussians": 0,
              "total_ms": 0}

    def both(value, key):
        d = digits.get(key, 2)
        return "-" if value is None else f"{value['mean']:.{d}f} ({value['spread']:.{d}f})"

    print_rows(["sequence", "variant", *SUMMARY], ([e["sequence"], e["variant"], *(both(e[k], k) for k in SUMMARY)]
                                                   for e in summary))


def print_counts(counts: dict) -> None:
    frames = next(iter(counts.values()))["frames"]
    print(f"\nper stage and frame, frames 2..{frames + 1} run again under torch's profiler (launches, graph "
          "replays, kernels and syncs counted on CUDA only); host ms per step (per frame without steps)")
    head = ["sequence", "stage", "steps", "launches", "graph replays", "kernels", "syncs", "host ms", "host ms/step"]
    print_rows(head, ([name, stage, cell(c["steps"]), cell(c["launches"]), cell(c["graph_launches"]),
                       cell(c["kernels"]), cell(c["syncs"]), cell(c["host_ms"], 2), cell(c["host_ms_per_step"], 3)]
                      for name, count in counts.items() for stage, c in count["stages"].items()))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda:0" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--size", default="640x480")
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--sequences", default=",".join(SEQUENCES))
    parser.add_argument("--tum", default="../shared/data/tum_fr1_xyz_37", help="TUM folder of 'inserted' and 'tum'")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override, repeatable")
    parser.add_argument("--count-frames", type=int, default=6,
                        help="frames of each sequence (at most --frames) run again under the profiler for the counts "
                             "(0: none)")
    parser.add_argument("--variant", action="append", default=[], metavar='"NAME KEY=VALUE ..."',
                        help="a variant: every sequence runs again with these overrides (repeatable)")
    parser.add_argument("--ablation", action="store_true", help="the standard variants (ABLATION in this file)")
    parser.add_argument("--repeat", type=int, default=1, help="runs of each variant, with run.seed 0..N-1")
    parser.add_argument("--work", help="keep the generated data and run directories here (default: a temporary folder)")
    parser.add_argument("--out", default="bench_slam.json")
    args = parser.parse_args(argv)
    return report("bench_slam", lambda: bench(args), print_table, args.out)


if __name__ == "__main__":
    sys.exit(main())
