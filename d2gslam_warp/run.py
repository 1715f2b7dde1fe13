"""``d2gslam run``: open and validate the input, then write the run directory.

Run directory contract (filled in as the pipeline grows): ``OUT/config.yaml`` holds the fully
resolved config of the run.
"""

from pathlib import Path

from d2gslam_warp.config import Config, dump_config
from d2gslam_warp.data.open import open_sequence
from d2gslam_warp.errors import InputError
from d2gslam_warp.io.trajectory import write_text_atomic
from d2gslam_warp.progress import track


def check_output_dir(out: Path) -> None:
    """Refuse an output folder that already holds files, so no earlier result is overwritten."""
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise InputError(f"{out}: output folder exists and is not empty; choose another --out or remove it")


def check_device(device: str) -> None:
    """Raise InputError when a CUDA device is asked for but torch sees none."""
    if device.startswith("cuda"):
        import torch

        index = int(device.split(":")[1]) if ":" in device else 0
        if not torch.cuda.is_available() or index >= torch.cuda.device_count():
            raise InputError(f"run.device: {device} requested but torch sees no such CUDA device")


def run(config: Config, data_dir: str | Path, out_dir: str | Path) -> dict:
    """Open the sequence, load and check every frame, then write ``OUT/config.yaml``.

    Nothing is written unless every frame loads, so a bad input leaves ``out_dir`` untouched.

    Returns:
        A JSON-ready summary: sequence name, frame count, image size, intrinsics, ground truth.
    """
    out = Path(out_dir)
    check_output_dir(out)
    check_device(config.run.device)
    sequence = open_sequence(data_dir, config.data, config.camera)
    frames_with_gt = 0
    frames_with_mask = 0
    for frame in track(sequence, len(sequence), "checking frames", enabled=config.run.progress):
        frames_with_gt += frame.T_wc_gt is not None
        frames_with_mask += frame.motion_mask_gt is not None
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / "config.yaml", dump_config(config))
    k = sequence.intrinsics
    return {
        "sequence": sequence.name,
        "frames": len(sequence),
        "size": [k.width, k.height],
        "intrinsics": {"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy},
        "frames_with_gt_pose": frames_with_gt,
        "frames_with_gt_mask": frames_with_mask,
        "out": str(out),
    }
