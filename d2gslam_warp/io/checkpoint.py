"""``OUT/checkpoint/state.pt``: what an interrupted ``d2gslam run`` needs to go on (``--resume``).

The file is a dictionary of plain tensors, numbers, strings and lists (``torch.load(path,
weights_only=True)`` reads it; no object is pickled):

* ``format_version``: ``FORMAT_VERSION``; a file of another version is refused.
* ``config``: the resolved config it was written with (YAML); resuming needs the same one.
* ``input``: the run's input, ``{"data": resolved folder, "fingerprint": Sequence.fingerprint()}``;
  resuming needs the same folder with the same frames.
* ``rng``: the global torch and numpy random states.
* ``state``: what the run loop saves: the index of the next frame, each pipeline stage's
  ``state_dict`` by name, the per-frame statistics and the masks still in memory.

It is written to a temporary file and renamed, so a run killed at any moment leaves either the
previous checkpoint or the new one, never a partial file; the finished run removes it.
"""

from pathlib import Path

import numpy as np
import torch
import yaml

from d2gslam_warp.errors import InputError
from d2gslam_warp.io.atomic import replaced_atomically

CHECKPOINT = Path("checkpoint") / "state.pt"
"""Path of the checkpoint inside the run directory."""

FORMAT_VERSION = 3
"""Version of the checkpoint layout; raise it whenever a stage's ``state_dict`` changes shape."""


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


def random_states() -> dict:
    """The global torch and numpy random states as tensors and numbers."""
    kind, keys, position, has_gauss, cached = np.random.get_state()
    return {"torch": torch.get_rng_state(),
            "numpy": {"kind": kind, "keys": torch.from_numpy(keys.astype(np.int64)), "position": int(position),
                      "has_gauss": int(has_gauss), "cached_gaussian": float(cached)}}


def restore_random_states(rng: dict) -> None:
    n = rng["numpy"]
    torch.set_rng_state(rng["torch"])
    np.random.set_state((n["kind"], n["keys"].numpy().astype(np.uint32), n["position"], n["has_gauss"],
                         n["cached_gaussian"]))


def save_checkpoint(out: Path, state: dict, config_yaml: str, source: dict) -> None:
    """Write the run loop's ``state`` (plain values) to ``out / CHECKPOINT`` atomically, with the
    config, the input ``source`` (``{"data": folder, "fingerprint": hex}``) and the current global
    random states."""
    path = out / CHECKPOINT
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {"format_version": FORMAT_VERSION, "config": config_yaml, "input": source, "rng": random_states(),
               "state": state}
    with replaced_atomically(path) as tmp:
        torch.save(payload, tmp)


def load_checkpoint(out: Path, config_yaml: str, source: dict) -> dict:
    """The run loop's state from the checkpoint of the run directory ``out``, with the global
    random states restored.

    Raises:
        InputError: no checkpoint, an unreadable one, one of another format version, or one
            written with another config or for another input than ``source``.
    """
    path = out / CHECKPOINT
    if not path.is_file():
        raise InputError(f"{path}: no checkpoint to resume from (the run finished, or never reached one)")
    try:
        payload = torch.load(path, weights_only=True)
    except Exception as exc:  # a damaged or foreign file surfaces as one of many unpickling errors
        raise InputError(f"{path}: unreadable checkpoint ({type(exc).__name__}); start the run again "
                         "without --resume") from None
    version = payload.get("format_version") if isinstance(payload, dict) else None
    if version != FORMAT_VERSION:
        raise InputError(f"{path}: checkpoint format {version}, this version of d2gslam reads format "
                         f"{FORMAT_VERSION}; start the run again without --resume")
    if payload["config"] != config_yaml:
        key = first_difference(yaml.safe_load(payload["config"]), yaml.safe_load(config_yaml))
        raise InputError(f"{path}: written with a different config ({key} differs); resume with the same "
                         "--config and --set options")
    written = payload["input"]
    if written["data"] != source["data"]:
        raise InputError(f"{path}: written for the input {written['data']}, not {source['data']}; resume with "
                         f"--data {written['data']}")
    if written["fingerprint"] != source["fingerprint"]:
        raise InputError(f"{path}: the frames of {source['data']} changed since this checkpoint (their list, "
                         "timestamps or file sizes); start the run again without --resume")
    restore_random_states(payload["rng"])
    return payload["state"]
