"""``d2gslam demo``: a synthetic room with moving objects, the whole pipeline on it, and a summary.

The demo writes ``OUT/data`` (``data/synthetic``) and ``OUT/run`` (``run.py``). Without ``--out``
it takes ``d2gslam_demo``, or, when that already holds an earlier demo, the first of
``d2gslam_demo_2``, ``d2gslam_demo_3``, ... that does not exist yet, so that running the demo
again never meets a "folder not empty" refusal.

The pipeline's modules (torch, Warp) are imported only when the demo runs, so that the command
line parser, which reads this module's settings, starts fast.
"""

import math
from dataclasses import dataclass
from pathlib import Path

DEFAULT_OUT = Path("d2gslam_demo")
"""The demo's folder when none is given (in the current folder)."""

DEMO_FRAMES = 30
"""Frames of the demo's sequence (the generator's camera path is the same for any length)."""

DEMO_SETTINGS = ("dynamic.iterations=30",)
"""Where the demo departs from the default config, so that it ends in about four minutes on a
2-core CPU: 30 retrospective steps of the dynamic map per frame instead of 100 (on the demo's
sequence 1.1 dB less whole-image PSNR, 1.7 dB less in the moving regions; README, Quick start).
The demo's ``--set`` options come after these."""


@dataclass(frozen=True)
class DemoOptions:
    """What ``d2gslam demo`` was asked for.

    Attributes:
        out: the folder for ``data/`` and ``run/``; None: :func:`demo_folder` picks one.
        width, height: image size, pixels.
        frames: number of frames.
        movers: with the moving objects (and their ground-truth masks).
        seed: the sequence's random seed.
        device: where the pipeline runs (``cpu``, ``cuda:0``).
        overrides: ``KEY=VALUE`` config assignments applied after :data:`DEMO_SETTINGS`.
    """

    out: Path | None
    width: int
    height: int
    frames: int
    movers: bool
    seed: int
    device: str
    overrides: tuple[str, ...] = ()


def demo_folder(out: Path | None) -> Path:
    """``out`` when given; else :data:`DEFAULT_OUT`, or its first numbered sibling
    (``d2gslam_demo_2``, ...) that does not exist."""
    if out is not None:
        return out
    return next_free(DEFAULT_OUT) if DEFAULT_OUT.exists() else DEFAULT_OUT


def next_free(out: Path) -> Path:
    """The first of ``out_2``, ``out_3``, ... that does not exist."""
    number = 2
    while out.with_name(f"{out.name}_{number}").exists():
        number += 1
    return out.with_name(f"{out.name}_{number}")


def run_demo(options: DemoOptions) -> tuple[Path, dict]:
    """Generate the sequence and run the pipeline on it; returns the demo's folder and the run's
    metrics.

    Raises:
        InputError: the folder given holds files (the message names a fresh one to use) or cannot
            be written.
    """
    from d2gslam_warp.config import load_config
    from d2gslam_warp.data.synthetic import generate_synthetic
    from d2gslam_warp.io.claim import claim_folder
    from d2gslam_warp.run import run

    out = demo_folder(options.out)
    config = load_config(None, [*DEMO_SETTINGS, f"run.device={options.device}", *options.overrides])
    with claim_folder(out, "demo", fresh=True, hint=f" (or: d2gslam demo --out {next_free(out)})"):
        data_dir = generate_synthetic(out / "data", width=options.width, height=options.height,
                                      frames=options.frames, seed=options.seed, progress=True,
                                      movers=options.movers)
        metrics = run(config, data_dir, out / "run")
    return out, metrics


def demo_summary(metrics: dict, out: Path) -> str:
    """The demo's result: trajectory error, map sizes, the quality of the maps' renders, the
    motion masks against the truth, where the files are and how to look at them."""
    if "ate_rmse_m" in metrics:
        ate = f"ATE {100 * metrics['ate_rmse_m']:.2f} cm over {metrics['frames_matched']} frames"
    else:
        ate = metrics.get("protocol", "no ATE: the sequence has no ground truth")
    lines = [f"{ate}, {metrics['tracking_failures']} tracking failures; {metrics['gaussians']} static and "
             f"{metrics['dynamic_gaussians']} dynamic Gaussians",
             f"renders of the maps at every frame: PSNR {decibels(metrics['render_psnr_db'])}, SSIM "
             f"{metrics['render_ssim']:.3f}"]
    if metrics.get("mask_frames"):
        lines[-1] += f"; in the moving regions: PSNR {decibels(metrics.get('render_dynamic_psnr_db'))}"
        lines.append(f"motion masks against the ground truth: IoU {metrics['mask_iou']:.2f} (precision "
                     f"{metrics['mask_precision']:.2f}, recall {metrics['mask_recall']:.2f}) over "
                     f"{metrics['mask_frames']} frames")
    lines.append(f"run directory: {out / 'run'} (metrics.json holds every figure)")
    lines.append(f"look at it: d2gslam view {out / 'run'} --data {out / 'data'}")
    return "\n".join(lines)


def decibels(value: float | None) -> str:
    """``"25.8 dB"``, or ``"undefined"`` for a PSNR that is None or not finite (an exact render)."""
    return f"{value:.1f} dB" if value is not None and math.isfinite(value) else "undefined"
