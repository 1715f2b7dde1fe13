"""Benchmark of the motion separation (paper Sec. 3.B): time per stage and mask quality per frame.

Scene: the synthetic dynamic sequence (seed 1; ``--case`` picks one of the harder scenes of
``data/synthetic/cases.py``) and its twin without movers (static objects kept). The static map is
seeded from four frames of the twin (the first, the last and two between; one Gaussian per 4
pixels at 640x480, scaled with the image area) at their true poses, so the benchmark times real
renders of a real map without running SLAM; with ``--map ghosts`` the movers' first frame is
mapped whole too, as a run maps frame 0 (movers at rest there are in the map, moving ones leave a
ghost where they were). With ``--insert CLIP`` the scene is instead a real static TUM clip with
movers inserted (``d2gslam generate insert --case``; ``--case`` one of ``insert_cases.py``), its
twin the clip itself, both resampled to ``--size`` (a 4:3 size); ``--case none`` separates the
clip itself (no mover: only the masked share is measured). Every frame from the third on
is separated by the separation stage at the true poses (the detector's hold, the carried mask,
the reference frame and the revision of the recent frames' masks as in the pipeline, where
tracking at the true poses never fails). Stages, as ``motion_mask`` charges them: ``r_g``
(geometry residual), ``detector_ccl`` (its connected components and area test), ``r_p``
(static-map render + prediction residual + tau_d), ``prompts`` (coarse components, box detector
when the segmenter has one, filtering), ``refiner`` (surfaces, gone surfaces of the reference,
evidence, segmenter, union), ``carry`` (the held mask carried into the frame), and the
stage's ``revise``. The first three frames are warm-up (kernel loading) and are not timed.

Prints a table (median and mean ms per stage over the frames where the mask was generated) and
writes JSON with every frame's times, IoU/precision/recall against the generator's masks (means over
the frames with a mover) and the share of the image masked (mean over all timed frames), each
twice: of the mask a frame got when it was separated (online: what tracking used) and of its
final mask, after the later frames revised it (what a run writes and maps with).

Usage: ``python apps/bench_separation.py --device cuda:0 --size 640x480 --out bench_separation.json
[--case contact] [--map ghosts] [--insert ../shared/data/tum_fr1_xyz_37 --frames 37 --case slow]
[--segmenter yolox_selfie --models ../shared/models]``
"""

import argparse
import platform
import statistics
import sys
import tempfile
from pathlib import Path

import torch

from d2gslam_warp.cli import parse_size, report
from d2gslam_warp.config import SeparationConfig, load_config
from d2gslam_warp.data.synthetic import generate_insert, generate_synthetic
from d2gslam_warp.data.synthetic.cases import CASES
from d2gslam_warp.data.synthetic.insert_cases import INSERT_CASES
from d2gslam_warp.data.tum import open_tum_sequence
from d2gslam_warp.errors import InputError
from d2gslam_warp.eval.masks import mask_scores
from d2gslam_warp.gaussians.static import StaticMap
from d2gslam_warp.geometry.se3 import se3_inverse
from d2gslam_warp.io.image import write_mask_atomic
from d2gslam_warp.mapping.expansion import add_pixels
from d2gslam_warp.observation import Observation
from d2gslam_warp.render import render
from d2gslam_warp.resolution import area_at_resolution
from d2gslam_warp.separation.stage import SeparationStage
from d2gslam_warp.timing import Clock

STAGES = ("r_g", "detector_ccl", "r_p", "prompts", "refiner", "carry", "revise")
WARMUP = 3
MIN_FRAMES = 8
TARGET_MS = 10.0
"""Issue target: detector + mask generation per 640x480 frame on an H100, default refiner."""
NO_MOVERS = "none"
"""``--case`` with ``--insert``: the clip as it is."""


def seeded_map(static_seq, movers, ghosts: bool, device: str) -> StaticMap:
    """A static map from four frames of the mover-free twin at their true poses and, with
    ``ghosts``, the movers' first frame whole (as a run maps frame 0, movers included)."""
    k = static_seq.intrinsics
    gt = static_seq.gt_poses()
    static = StaticMap(device)
    generator = torch.Generator().manual_seed(0)
    count = len(static_seq)
    frames = [static_seq[i] for i in sorted({0, count // 3, 2 * count // 3, count - 1})]
    poses = [gt[i] for i in sorted({0, count // 3, 2 * count // 3, count - 1})]
    if ghosts:
        frames, poses = frames + [movers[0]], poses + [gt[0]]
    for frame, pose in zip(frames, poses):
        obs = Observation.from_frame(frame, k, device)
        T_wc = torch.tensor(pose, dtype=torch.float32, device=device)
        add_pixels(static, obs, T_wc, obs.depth > 0, area_at_resolution(4, k.width, k.height), 0.9, generator)
    return static


def separation_config(args) -> SeparationConfig:
    """The ``separation`` section: defaults, ``--set`` overrides, ``--segmenter``, ``--models``."""
    cfg = load_config(None, [f"separation.{a}" for a in args.set]).separation
    cfg.enabled, cfg.segmenter = True, args.segmenter
    if args.models:
        cfg.yolox_model = str(Path(args.models) / "yolox_nano.onnx")
        cfg.selfie_model = str(Path(args.models) / "selfie_segmentation.onnx")
    return cfg


def bench(args) -> dict:
    """The benchmark's result; the generated scenes live in a temporary folder removed afterwards."""
    with tempfile.TemporaryDirectory(prefix="bench_separation_") as work:
        return bench_in(args, Path(work))


def bench_in(args, work: Path) -> dict:
    width, height = parse_size(args.size)
    if args.frames < MIN_FRAMES:
        raise InputError(f"--frames: at least {MIN_FRAMES} (the first {WARMUP} are warm-up), got {args.frames}")
    if args.insert:
        if args.case not in (*INSERT_CASES, NO_MOVERS):
            raise InputError(f"--case: with --insert one of {', '.join(INSERT_CASES)} or {NO_MOVERS}, "
                             f"got {args.case!r}")
        clip = open_tum_sequence(args.insert, max_frames=args.frames)
        scale = width / clip.intrinsics.width
        if round(clip.intrinsics.height * scale) != height:
            raise InputError(f"--size: {args.size} is not the aspect of {args.insert} "
                             f"({clip.intrinsics.width}x{clip.intrinsics.height})")
        static_seq = open_tum_sequence(args.insert, max_frames=args.frames, scale=scale)
        if args.case == NO_MOVERS:
            movers = static_seq
        else:
            movers_dir = generate_insert(args.insert, work / "movers", seed=1, progress=False,
                                         max_frames=args.frames, case=args.case)
            movers = open_tum_sequence(movers_dir, scale=scale)
    else:
        if args.case not in CASES:
            raise InputError(f"--case: one of {', '.join(CASES)} (or --insert), got {args.case!r}")
        movers_dir = generate_synthetic(work / "movers", width, height, args.frames, seed=1, progress=False,
                                        case=args.case)
        static_dir = generate_synthetic(work / "static", width, height, args.frames, seed=1, progress=False,
                                        movers=False, case=args.case)
        movers, static_seq = open_tum_sequence(movers_dir), open_tum_sequence(static_dir)
    if args.masks:
        Path(args.masks).mkdir(parents=True, exist_ok=True)
    k = movers.intrinsics
    gt = movers.gt_poses()
    static = seeded_map(static_seq, movers, args.map == "ghosts", args.device)
    cfg = separation_config(args)
    frames, final, truth = [], {}, {}
    separation = SeparationStage(cfg, torch.device(args.device))
    T_wc = [torch.tensor(pose, dtype=torch.float32, device=args.device) for pose in gt]
    separation.start(Observation.from_frame(movers[1], k, args.device), se3_inverse(T_wc[1]))
    for i in range(2, len(movers)):
        frame = movers[i]
        obs = Observation.from_frame(frame, k, args.device)
        T_cw = se3_inverse(T_wc[i])

        def render_static(T_cw=T_cw, obs=obs):
            with torch.no_grad():
                return render(obs.camera(T_cw), static.gaussians())

        clock = Clock(args.device, synchronise=True)
        mask = separation.mask(obs, T_cw, T_wc[i - 1], render_static, clock)
        for revised in separation.accept(obs, T_cw, mask, True, clock):
            final[revised.index] = revised.mask
        final[i], truth[i] = mask.moving, frame.motion_mask_gt
        record = {"frame": i, "detected": mask.detected, "generated": "refiner" in clock.ms,
                  "ms": clock.ms, "total_ms": sum(clock.ms.values()),
                  "masked_share": float(mask.moving.float().mean())}
        if frame.motion_mask_gt is not None and frame.motion_mask_gt.any():
            record.update(mask_scores(mask.moving.cpu().numpy(), frame.motion_mask_gt))
        if i - 2 >= WARMUP:
            frames.append(record)
    for record in frames:
        i = record["frame"]
        record["final_masked_share"] = float(final[i].float().mean())
        if "iou" in record:
            record["final"] = mask_scores(final[i].cpu().numpy(), truth[i])
    if args.masks:
        for i, moving in final.items():
            write_mask_atomic(Path(args.masks) / f"{movers.timestamps[i]:.6f}.png", moving.cpu().numpy())
    masked = [f for f in frames if f["generated"]]
    quiet = [f for f in frames if not f["generated"]]
    scored = [f for f in frames if "iou" in f]

    def summary(values: list[float]) -> dict:
        return {"median": statistics.median(values), "mean": statistics.fmean(values)} if values else {}

    return {
        "device": args.device, "gpu": torch.cuda.get_device_name(args.device) if args.device.startswith("cuda")
        else platform.processor() or platform.machine(),
        "size": [width, height], "case": args.case, "insert": args.insert, "map": args.map, "settings": args.set,
        "segmenter": args.segmenter, "frames_timed": len(frames),
        "frames_masked": len(masked), "map_gaussians": len(static),
        "stages_ms": {s: summary([f["ms"][s] for f in masked if s in f["ms"]]) for s in STAGES},
        "total_ms_masked": summary([f["total_ms"] for f in masked]),
        "total_ms_quiet": summary([f["total_ms"] for f in quiet]),
        "mask_iou": statistics.fmean(f["iou"] for f in scored) if scored else None,
        "mask_precision": statistics.fmean(f["precision"] for f in scored) if scored else None,
        "mask_recall": statistics.fmean(f["recall"] for f in scored) if scored else None,
        "masked_share": statistics.fmean(f["masked_share"] for f in frames),
        "final_mask_iou": statistics.fmean(f["final"]["iou"] for f in scored) if scored else None,
        "final_mask_precision": statistics.fmean(f["final"]["precision"] for f in scored) if scored else None,
        "final_mask_recall": statistics.fmean(f["final"]["recall"] for f in scored) if scored else None,
        "final_masked_share": statistics.fmean(f["final_masked_share"] for f in frames),
        "frames_scored": len(scored), "target_ms": TARGET_MS, "frames": frames,
    }


def print_table(result: dict) -> None:
    print(f"motion separation, {result['case']} scene, {result['map']} map, {result['size'][0]}x{result['size'][1]}, "
          f"{result['segmenter']}, "
          f"{result['gpu']} "
          f"({result['device']}), {result['frames_masked']} of {result['frames_timed']} frames masked, "
          f"map {result['map_gaussians']} Gaussians")
    print(f"{'stage':<14}{'median ms':>11}{'mean ms':>10}")
    for stage, s in result["stages_ms"].items():
        if s:
            print(f"{stage:<14}{s['median']:>11.2f}{s['mean']:>10.2f}")
    t = result["total_ms_masked"]
    if t:
        print(f"{'total':<14}{t['median']:>11.2f}{t['mean']:>10.2f}   (target <= {result['target_ms']:.0f} ms at "
              f"640x480 on an H100: median / target = {t['median'] / result['target_ms']:.2f})")
    quiet = result["total_ms_quiet"]
    if quiet:
        print(f"{'quiet frames':<14}{quiet['median']:>11.2f}{quiet['mean']:>10.2f}   (detector only)")
    for name, key in (("online", ""), ("final", "final_")):
        if result["mask_iou"] is not None:
            print(f"{name} mask over {result['frames_scored']} frames with a mover: "
                  f"IoU {result[key + 'mask_iou']:.3f}, precision {result[key + 'mask_precision']:.3f}, "
                  f"recall {result[key + 'mask_recall']:.3f}")
        print(f"{name} masked share of the image over all timed frames: {100 * result[key + 'masked_share']:.2f} %")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda:0" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--size", default="640x480")
    parser.add_argument("--frames", type=int, default=60, help="sequence length (the motion spans it whole)")
    parser.add_argument("--case", default="default", choices=sorted(set(CASES) | set(INSERT_CASES) | {NO_MOVERS}),
                        help="the synthetic scene, or with --insert the inserted movers")
    parser.add_argument("--insert", metavar="CLIP", help="a static TUM clip to insert the movers into "
                                                         "(e.g. ../shared/data/tum_fr1_xyz_37)")
    parser.add_argument("--map", default="twin", choices=["twin", "ghosts"],
                        help="twin: the static map of the mover-free twin; ghosts: and the movers' first frame whole, "
                             "as a run maps frame 0 (movers at rest there stay mapped, moving ones leave ghosts)")
    parser.add_argument("--segmenter", default="geometric", choices=["geometric", "yolox_selfie"])
    parser.add_argument("--models", help="folder with yolox_nano.onnx and selfie_segmentation.onnx")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a separation setting, e.g. --set evidence_share=0.3 (repeatable)")
    parser.add_argument("--masks", help="also write every frame's final mask here (8-bit PNG, 255 = moving)")
    parser.add_argument("--out", default="bench_separation.json")
    args = parser.parse_args(argv)
    return report("bench_separation", lambda: bench(args), print_table, args.out)


if __name__ == "__main__":
    sys.exit(main())
