"""``d2gslam suite``: run a list of sequences, each as a Ray task, and tabulate the results.

A suite is a built-in name (:data:`BUILTIN`) or a YAML file::

    root: datasets              # where named sequences are (default: --root); paths are relative
                                # to the suite file
    set: [tracking.iterations=50]   # applied to every run (before the command's --set)
    sequences:
      - {dataset: tum, sequence: fr3/walking_xyz}      # a catalogue name (catalog.py)
      - {data: my/folder, config: configs/tum.yaml, name: mine}   # any folder

Each sequence runs ``d2gslam run`` in its own process inside a Ray task that asks for one GPU
(``--device cuda:0``; Ray sets ``CUDA_VISIBLE_DEVICES``) or one CPU (``--device cpu``). Without
``--ray`` Ray runs embedded on this machine; ``--ray ADDRESS`` joins a cluster (``ray start
--head`` there). ``OUT/<name>/`` is each run directory: one holding ``metrics.json`` is finished
and skipped on a re-run, one holding a checkpoint is resumed. A sequence that fails is reported
with its one-line error and the others go on.
"""

import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import yaml

from d2gslam_warp.bench.catalog import BONN, TUM_DYNAMIC, Entry, find
from d2gslam_warp.bench.download import download, require
from d2gslam_warp.errors import InputError

REPO_CONFIGS = Path(__file__).resolve().parents[2] / "configs"
"""The shipped configs (``configs/`` of the source tree)."""

PAPER_BONN = [name for name in BONN if name not in ("moving_obstructing_box", "moving_obstructing_box2", "static",
                                                    "static_close_far")]
"""The 22 Bonn sequences of the paper's Tables I and II."""
BUILTIN = {"tum-dynamic": [("tum", f"fr3/{name}") for name in TUM_DYNAMIC],
           "bonn": [("bonn", name) for name in PAPER_BONN],
           "tum-static": [("tum", name) for name in ("fr1/xyz", "fr1/rpy", "fr1/desk", "fr2/xyz",
                                                     "fr3/long_office_household")]}
"""The built-in suites: the paper's dynamic TUM table, its two Bonn tables, its static TUM table."""


@dataclass(frozen=True)
class Job:
    """One sequence of a suite.

    Attributes:
        name: the run directory's name under ``OUT`` (and the tables' row).
        data: the sequence's folder.
        config: the YAML config to run it with.
        entry: the catalogue entry, for named sequences (None for a folder given by path).
    """

    name: str
    data: Path
    config: Path
    entry: Entry | None = None


@dataclass
class Suite:
    """A resolved suite: its jobs and the ``--set`` assignments for all of them."""

    name: str
    jobs: list[Job]
    overrides: list[str] = field(default_factory=list)


def shipped_config(name: str) -> Path:
    path = REPO_CONFIGS / f"{name}.yaml"
    if not path.is_file():
        raise InputError(f"{path}: shipped config not found (run from a clone of the project, or give 'config:' "
                         "in a suite file)")
    return path


def named_job(dataset: str, sequence: str, root: Path) -> Job:
    entry = find(dataset, sequence)
    return Job(entry.folder, root / entry.dataset / entry.folder, shipped_config(entry.config), entry)


def load_suite(spec: str, root: Path) -> Suite:
    """The suite named ``spec`` (:data:`BUILTIN`) or written in the YAML file ``spec``."""
    if spec in BUILTIN:
        return Suite(spec, [named_job(d, s, root) for d, s in BUILTIN[spec]])
    path = Path(spec)
    if not path.is_file():
        raise InputError(f"suite {spec!r}: neither a built-in suite ({', '.join(BUILTIN)}) nor a file")
    try:
        text = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, yaml.YAMLError) as exc:
        raise InputError(f"{path}: not a YAML suite file ({str(exc).splitlines()[0]})") from None
    if not isinstance(text, dict) or not isinstance(text.get("sequences"), list) or not text["sequences"]:
        raise InputError(f"{path}: expected a mapping with a non-empty 'sequences' list")
    unknown = set(text) - {"root", "set", "sequences"}
    if unknown:
        raise InputError(f"{path}: unknown key(s) {', '.join(sorted(unknown))} (known: root, set, sequences)")
    base = path.parent
    root = base / str(text["root"]) if "root" in text else root
    overrides = text.get("set", [])
    if not isinstance(overrides, list) or not all(isinstance(o, str) for o in overrides):
        raise InputError(f"{path}: 'set' must be a list of KEY=VALUE strings")
    jobs = []
    for i, item in enumerate(text["sequences"]):
        where = f"{path}: sequences[{i}]"
        if not isinstance(item, dict):
            raise InputError(f"{where}: expected a mapping")
        extra = set(item) - {"dataset", "sequence", "data", "config", "name"}
        if extra:
            raise InputError(f"{where}: unknown key(s) {', '.join(sorted(extra))}")
        if "data" in item:
            data = base / str(item["data"])
            config = base / str(item["config"]) if "config" in item else shipped_config("tum")
            jobs.append(Job(str(item.get("name", data.name)), data, config))
        elif "dataset" in item and "sequence" in item:
            job = named_job(str(item["dataset"]), str(item["sequence"]), root)
            jobs.append(Job(str(item.get("name", job.name)), job.data, base / str(item["config"]) if "config" in item
                            else job.config, job.entry))
        else:
            raise InputError(f"{where}: give 'data' (a folder) or 'dataset' and 'sequence'")
    names = [j.name for j in jobs]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise InputError(f"{path}: two sequences share the name {twice[0]!r} (give one a 'name')")
    return Suite(path.stem, jobs, overrides)


@dataclass
class Outcome:
    """What became of one job: ``status`` is ``done`` (ran now), ``skipped`` (finished before) or
    ``failed`` (``error``: the run's last stderr line)."""

    name: str
    status: str
    error: str = ""
    seconds: float = 0.0


def end_with_parent() -> None:
    """In the child, before it runs: on Linux, ask for SIGTERM when the Ray worker that started it
    ends (a suite stopped with Ctrl-C must not leave runs going that still hold their folders);
    elsewhere nothing."""
    if sys.platform.startswith("linux"):
        import ctypes

        PR_SET_PDEATHSIG = 1
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


def run_job(job: Job, out: Path, device: str, overrides: list[str]) -> Outcome:
    """Run one sequence with ``d2gslam run`` in a process of its own (inside a Ray task)."""
    run_dir = out / job.name
    command = [sys.executable, "-m", "d2gslam_warp.cli", "run", "--config", str(job.config), "--data", str(job.data),
               "--out", str(run_dir), "--device", device, "--set", "run.progress=false"]
    command += [arg for o in overrides for arg in ("--set", o)]
    if (run_dir / "checkpoint").is_dir():
        command.append("--resume")
    start = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True, preexec_fn=end_with_parent)
    seconds = time.perf_counter() - start
    (out / "logs").mkdir(exist_ok=True)
    (out / "logs" / f"{job.name}.stderr.txt").write_text(done.stderr)
    if done.returncode != 0:
        lines = [line for line in done.stderr.strip().splitlines() if line.strip()]
        error = lines[-1] if lines else f"exit status {done.returncode}"
        return Outcome(job.name, "failed", error.removeprefix("d2gslam: error: "), seconds)
    return Outcome(job.name, "done", "", seconds)


def start_ray(address: str | None, device: str, num_cpus: int | None = None):
    """Ray, embedded on this machine with ``num_cpus`` (default: all) when ``address`` is None,
    else joined to the cluster there."""
    ray = require("ray")
    import logging

    if address is None:
        ray.init(num_cpus=num_cpus or os.cpu_count() or 1, include_dashboard=False, log_to_driver=False,
                 object_store_memory=256 * 2 ** 20, logging_level=logging.WARNING)
    else:
        try:
            ray.init(address=address, log_to_driver=False, logging_level=logging.WARNING)
        except ConnectionError as exc:
            raise InputError(f"--ray {address}: no Ray cluster there ({exc})") from None
    if device.startswith("cuda") and ray.cluster_resources().get("GPU", 0) < 1:
        ray.shutdown()
        raise InputError(f"--device {device}: the Ray cluster has no GPU (use --device cpu, or start Ray on GPU "
                         "machines)")
    return ray


def run_suite(suite: Suite, out: Path, device: str, address: str | None, overrides: list[str],
              fetch: bool, progress: bool = True, num_cpus: int | None = None) -> list[Outcome]:
    """Run every job of ``suite`` into ``out`` (finished ones skipped) and return what became of each.

    Named sequences not downloaded yet are fetched first with ``fetch``, else reported failed with
    the command that downloads them."""
    from d2gslam_warp.progress import Bar

    out.mkdir(parents=True, exist_ok=True)
    outcomes, todo = [], []
    for job in suite.jobs:
        if (out / job.name / "metrics.json").is_file():
            outcomes.append(Outcome(job.name, "skipped"))
            continue
        if job.entry is not None and not job.data.is_dir():
            if not fetch:
                outcomes.append(Outcome(job.name, "failed", f"{job.data}: not downloaded (d2gslam download "
                                        f"{job.entry.dataset} {job.entry.short} --root {job.data.parents[1]}, or "
                                        "--download)"))
                continue
            try:
                download(job.entry, job.data.parents[1], progress=progress)
            except InputError as exc:
                outcomes.append(Outcome(job.name, "failed", str(exc)))
                continue
        todo.append(job)
    order = {job.name: i for i, job in enumerate(suite.jobs)}
    if not todo:
        return sorted(outcomes, key=lambda o: order[o.name])
    ray = start_ray(address, device, num_cpus)
    try:
        resources = {"num_gpus": 1} if device.startswith("cuda") else {"num_cpus": 1}
        task = ray.remote(**resources)(run_job)
        run_device = "cuda:0" if device.startswith("cuda") else device  # Ray picks the GPU
        pending = {task.remote(replace(job, data=job.data.resolve(), config=job.config.resolve()), out.resolve(),
                               run_device, suite.overrides + list(overrides)): job for job in todo}
        with Bar(len(pending), f"suite {suite.name}", unit="sequence", enabled=progress) as bar:
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1)
                job = pending.pop(ready[0])
                try:
                    outcome = ray.get(ready[0])
                except ray.exceptions.RayError as exc:
                    outcome = Outcome(job.name, "failed", str(getattr(exc, "cause", exc)).splitlines()[0])
                outcomes.append(outcome)
                bar.step(f"{outcome.name}: {outcome.status}")
    finally:
        ray.shutdown()
    return sorted(outcomes, key=lambda o: order[o.name])
