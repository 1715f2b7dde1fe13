"""Count the torch operations and device readbacks that each call of the per-frame stages issues.

On a GPU the separation and tracking stages of a 640x480 frame are bound by the host: their time
is mostly the Python and launch cost of each operation, and every readback (a boolean index, an
``item``, ``int`` or ``bool`` of a tensor) waits for the device. This bench counts both, on any
device, without timing anything: it runs the synthetic mover sequence (seed 1) at ``--size`` and
counts, from frame ``--skip`` on, every torch operation that is not a view (about one kernel each
on CUDA; Warp launches are not torch operations and are not counted) and every readback, per call
of the separation stage's ``mask`` and ``accept`` and the tracking stage's ``prealign`` and
``track``, with the source lines that issue the most. Counting slows the run several times over.

Usage: ``python apps/bench_ops.py [--device cpu] [--size 640x480] [--frames 12] [--skip 4]
[--set KEY=VALUE ...] --out bench_ops.json``
"""

import argparse
import collections
import tempfile
import traceback
from pathlib import Path

import torch
from torch.utils._python_dispatch import TorchDispatchMode

from d2gslam_warp.cli import parse_size, report
from d2gslam_warp.config import load_config
from d2gslam_warp.data.open import open_sequence
from d2gslam_warp.data.synthetic import generate_synthetic
from d2gslam_warp.errors import InputError
from d2gslam_warp.observation import Observation
from d2gslam_warp.pipeline import Pipeline
from d2gslam_warp.separation.stage import SeparationStage
from d2gslam_warp.tracking.stage import TrackingStage

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "synthetic.yaml"
CALLS = {"separation.mask": (SeparationStage, "mask"), "separation.accept": (SeparationStage, "accept"),
         "tracking.prealign": (TrackingStage, "prealign"), "tracking.track": (TrackingStage, "track")}
"""Counted call -> (class, method)."""
VIEWS = {"view", "reshape", "as_strided", "slice", "select", "unsqueeze", "squeeze", "detach", "alias", "expand",
         "t", "permute", "empty", "empty_strided", "empty_like", "_unsafe_view", "unbind", "split", "lift_fresh",
         "_reshape_alias", "view_as", "split_with_sizes", "new_empty", "new_empty_strided"}
"""Operations that launch no kernel (views and allocations)."""
READBACKS = {"nonzero", "_local_scalar_dense", "masked_select", "unique", "_unique2", "unique_consecutive"}
"""Operations whose result needs a value from the device (boolean indexing is counted as well)."""
TOP_SITES = 8


def boolean_index(op: str, args: tuple) -> bool:
    """Whether an indexing operation indexes with a boolean mask (it reads the mask's count back)."""
    return op in ("index", "index_put", "index_put_") and any(
        isinstance(i, torch.Tensor) and i.dtype == torch.bool for a in args if isinstance(a, (list, tuple)) for i in a)


class Tally(TorchDispatchMode):
    """Counts the operations and readbacks run inside it into ``counts`` and the package source
    line that issued each into ``sites``."""

    def __init__(self, counts: collections.Counter, sites: collections.Counter):
        super().__init__()
        self.counts, self.sites = counts, sites

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        op = func.overloadpacket.__name__
        if op not in VIEWS:
            self.counts["ops"] += 1
            if op in READBACKS or boolean_index(op, args):
                self.counts["readbacks"] += 1
            frames = [f for f in traceback.extract_stack()[:-1] if "d2gslam_warp" in f.filename]
            if frames:
                self.sites[f"{frames[-1].filename.split('d2gslam_warp/')[-1]}:{frames[-1].lineno}"] += 1
        return func(*args, **(kwargs or {}))


class Counting:
    """Wraps the methods of ``CALLS`` so that each call made while ``on`` is counted; ``close``
    restores them."""

    def __init__(self):
        self.on = False
        self.counts = {name: collections.Counter() for name in CALLS}
        self.sites = {name: collections.Counter() for name in CALLS}
        self._originals = {name: getattr(cls, method) for name, (cls, method) in CALLS.items()}
        for name, (cls, method) in CALLS.items():
            setattr(cls, method, self._counted(name, self._originals[name]))

    def _counted(self, name: str, method):
        def call(*args, **kwargs):
            if not self.on:
                return method(*args, **kwargs)
            self.counts[name]["calls"] += 1
            with Tally(self.counts[name], self.sites[name]):
                return method(*args, **kwargs)
        return call

    def close(self) -> None:
        for name, (cls, method) in CALLS.items():
            setattr(cls, method, self._originals[name])


def bench(args) -> dict:
    width, height = parse_size(args.size)
    if args.frames < args.skip + 2 or args.skip < 1:
        raise InputError(f"--frames {args.frames} --skip {args.skip}: need 1 <= skip and frames >= skip + 2")
    config = load_config(CONFIG, [f"run.device={args.device}", "run.progress=false", *args.set])
    device = torch.device(args.device)
    counting = Counting()
    try:
        with tempfile.TemporaryDirectory(prefix="bench_ops_") as work:
            data = generate_synthetic(Path(work) / "synthetic", width, height, args.frames, seed=1, progress=False)
            sequence = open_sequence(data, config.data, config.camera)
            pipeline = Pipeline(config, device)
            for i, frame in enumerate(sequence):
                counting.on = i >= args.skip
                pipeline.process(Observation.from_frame(frame, sequence.intrinsics, device))
    finally:
        counting.close()
    rows = []
    for name, counts in counting.counts.items():
        calls = counts["calls"]
        rows.append({"call": name, "calls": calls,
                     "ops_per_call": counts["ops"] / calls if calls else None,
                     "readbacks_per_call": counts["readbacks"] / calls if calls else None,
                     "top_sites": [[site, n / calls] for site, n in counting.sites[name].most_common(TOP_SITES)]})
    return {"device": args.device, "size": [width, height], "frames": args.frames, "counted_from_frame": args.skip,
            "overrides": list(args.set), "rows": rows}


def print_table(result: dict) -> None:
    w, h = result["size"]
    print(f"torch operations per call, synthetic movers {w}x{h}, frames {result['counted_from_frame']}.."
          f"{result['frames'] - 1} ({result['device']})")
    print("| call | calls | ops per call | readbacks per call | most ops from |")
    print("|---|---|---|---|---|")
    for r in result["rows"]:
        if not r["calls"]:
            print(f"| {r['call']} | 0 | - | - | - |")
            continue
        sites = ", ".join(f"{site} ({n:.0f})" for site, n in r["top_sites"][:3])
        print(f"| {r['call']} | {r['calls']} | {r['ops_per_call']:.1f} | {r['readbacks_per_call']:.1f} | {sites} |")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--size", default="640x480")
    parser.add_argument("--frames", type=int, default=12)
    parser.add_argument("--skip", type=int, default=4, help="frames run before the counting starts")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override, repeatable")
    parser.add_argument("--out", default="bench_ops.json")
    args = parser.parse_args(argv)
    return report("bench_ops", lambda: bench(args), print_table, args.out)


if __name__ == "__main__":
    raise SystemExit(main())
