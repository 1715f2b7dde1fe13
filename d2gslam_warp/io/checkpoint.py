"""``OUT/checkpoint/state.pt``: what an interrupted ``d2gslam run`` needs to go on (``--resume``).

The file holds the whole pipeline state after a frame (the maps, keyframes, poses, buffers and
random generators of :class:`~d2gslam_warp.slam.StaticSlam`), the per-frame statistics and the
recent masks collected so far, the index of the next frame, the global torch and numpy random states, and
the resolved config it was written with. It is written to a temporary file and renamed, so a run
killed at any moment leaves either the previous checkpoint or the new one, never a partial file;
the finished run removes it.
"""

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import yaml

from d2gslam_warp.errors import InputError
from d2gslam_warp.io.atomic import replaced_atomically

CHECKPOINT = Path("checkpoint") / "state.pt"
"""Path of the checkpoint inside the run directory."""


@dataclass
class RunState:
    """Everything the run loop carries from one frame to the next.

    Attributes:
        slam: the pipeline (``StaticSlam``).
        reports: ``run_summary.FrameStats`` of every frame processed.
        masks: the motion masks so far (``io.mask_store.MaskStore``; the settled ones are files
            in ``OUT/checkpoint/masks``).
        online: mask scores of each frame as it was tracked.
        next_frame: index of the first frame not yet processed.
        config_yaml: the resolved config of the run (``config.dump_config``).
        rng: global random states (``torch``, ``numpy``) at the checkpoint.
    """

    slam: object
    reports: list
    masks: object
    online: list
    next_frame: int
    config_yaml: str
    rng: dict = field(default_factory=dict)


def first_difference(a: dict, b: dict, prefix: str = "") -> str:
    """Dotted name of the first key whose value differs between two nested config dicts."""
    for key in sorted(set(a) | set(b)):
        x, y = a.get(key), b.get(key)
        if isinstance(x, dict) and isinstance(y, dict):
            found = first_difference(x, y, f"{prefix}{key}.")
            if found:
                return found
        elif x != y:
            return f"{prefix}{key}"
    return ""


def save_checkpoint(out: Path, state: RunState) -> None:
    """Write ``state`` to ``out / CHECKPOINT`` atomically, with the current global random states."""
    path = out / CHECKPOINT
    path.parent.mkdir(parents=True, exist_ok=True)
    state.rng = {"torch": torch.get_rng_state(), "numpy": np.random.get_state()}
    with replaced_atomically(path) as tmp:
        torch.save(state, tmp)


def load_checkpoint(out: Path, config_yaml: str) -> RunState:
    """Read the checkpoint of the run directory ``out`` and restore the global random states.

    Raises:
        InputError: no checkpoint, an unreadable one, or one written with another config.
    """
    path = out / CHECKPOINT
    if not path.is_file():
        raise InputError(f"{path}: no checkpoint to resume from (the run finished, or never reached one)")
    try:
        state = torch.load(path, weights_only=False)
    except Exception as exc:  # a damaged file surfaces as one of many unpickling errors
        raise InputError(f"{path}: unreadable checkpoint ({type(exc).__name__})") from None
    if not isinstance(state, RunState):
        raise InputError(f"{path}: not a d2gslam checkpoint")
    if state.config_yaml != config_yaml:
        key = first_difference(yaml.safe_load(state.config_yaml), yaml.safe_load(config_yaml))
        raise InputError(f"{path}: written with a different config ({key} differs); resume with the same "
                         "--config and --set options")
    torch.set_rng_state(state.rng["torch"])
    np.random.set_state(state.rng["numpy"])
    return state
