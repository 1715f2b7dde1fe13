"""Hostile inputs for every ``d2gslam`` subcommand, each run as its own process.

Every case must end either with exit status 2 and one line ``d2gslam: error: ...`` on stderr (no
traceback), or with exit status 0; within ``--timeout`` seconds (a hang is a failure); and leave
no non-finite number in any file it wrote or changed (JSON read strictly, text files searched for
nan/inf, map files read back with numpy). The cases are generated from a small valid sequence (64x48, 4
frames, ``d2gslam generate``) and a valid run directory made from it, by breaking one thing at a
time: image lists, intrinsics, ground truth, configs and ``--set`` values, numeric options of
every subcommand, the files of a run directory read by ``render``, ``mesh`` and ``view``, output
paths, trajectories for ``eval``, degenerate sequences that do run (all black, no depth, a
camera that never moves), and ``download`` / ``suite`` with bad names, folders, servers, suite
files and options.

Prints one line per failing case and a table (class, cases, result), and writes every case's
outcome as JSON.

Usage: ``python apps/fuzz_cli.py [--work DIR] [--timeout 120] [--jobs 2] [--only CLASS] --out fuzz.json``
"""

import argparse
import json
import re
import shutil
import subprocess
import sys
import tempfile
from collections import Counter
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from d2gslam_warp.cli import report

FAST = ["--set", "tracking.iterations=3", "--set", "mapping.iterations=3", "--set", "dynamic.iterations=3",
        "--set", "run.progress=false"]
"""Few optimisation steps for the runs a case lets through."""
CONFIG = Path(__file__).resolve().parents[1] / "configs" / "synthetic.yaml"
VIEW_TIMEOUT = 45.0
"""Seconds a ``view`` case is given to fail or to start serving."""
NON_FINITE_TEXT = re.compile(r"(?<![a-z])(nan|inf|infinity)(?![a-z])", re.IGNORECASE)


@dataclass
class Case:
    """One hostile input: ``make(folder)`` prepares it in an empty folder and returns the command's
    arguments (after ``d2gslam``)."""

    kind: str
    name: str
    make: Callable[[Path], list[str]]


SERVING = "viewer of "
"""What ``d2gslam view`` prints once it serves: a viewer that got there ran (it serves until stopped)."""


def d2gslam(args: list[str], cwd: Path, timeout: float) -> subprocess.CompletedProcess | None:
    """Run the command as a process; None when it ran past ``timeout`` (a viewer that started
    serving by then counts as having run, exit status 0)."""
    try:
        return subprocess.run([sys.executable, "-m", "d2gslam_warp.cli", *map(str, args)], cwd=cwd,
                              capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired as exc:
        stdout = exc.stdout.decode() if isinstance(exc.stdout, bytes) else exc.stdout or ""
        stderr = exc.stderr.decode() if isinstance(exc.stderr, bytes) else exc.stderr or ""
        if args[0] == "view" and SERVING in stdout:
            return subprocess.CompletedProcess(args, 0, stdout, stderr)
        return None


def printed_non_finite(stdout: str) -> bool:
    """Whether printed JSON holds NaN or Infinity."""
    text = stdout.strip()
    if not text.startswith("{"):
        return False
    try:
        json.loads(text, parse_constant=refuse_constant)
    except ValueError as exc:
        return "in JSON" in str(exc)
    return False


def refuse_constant(name: str):
    """``json.loads`` hook for NaN, Infinity and -Infinity, which are not JSON."""
    raise ValueError(f"{name} in JSON")


def file_states(folder: Path) -> dict[Path, tuple[int, int]]:
    """(size, modification time) of every file under ``folder``."""
    return {p: (p.stat().st_size, p.stat().st_mtime_ns) for p in folder.rglob("*") if p.is_file()}


def non_finite_files(folder: Path, before: dict[Path, tuple[int, int]] | None = None) -> list[str]:
    """The files under ``folder`` that hold a non-finite number, among those not in ``before``
    (the case's own inputs) or changed since."""
    bad = []
    before = before or {}
    for path, state in sorted(file_states(folder).items()):
        if before.get(path) == state:
            continue
        try:
            if path.suffix == ".json":
                json.loads(path.read_text(encoding="utf-8"), parse_constant=refuse_constant)
            elif path.suffix in (".txt", ".yaml"):
                if path.name != "rgb.txt" and NON_FINITE_TEXT.search(path.read_text(encoding="utf-8",
                                                                                     errors="replace")):
                    bad.append(str(path))
            elif path.suffix == ".npz":
                with np.load(path) as data:
                    if any(np.issubdtype(data[k].dtype, np.floating) and not np.isfinite(data[k]).all()
                           for k in data.files):
                        bad.append(str(path))
            elif path.suffix == ".ply" and path.name == "static.ply":
                raw = path.read_bytes()
                body = raw[raw.index(b"end_header\n") + len(b"end_header\n"):]
                if not np.isfinite(np.frombuffer(body[: len(body) // 4 * 4], "<f4")).all():
                    bad.append(str(path))
        except ValueError:
            bad.append(str(path))
    return bad


def judge(case: Case, root: Path, timeout: float) -> dict:
    """Run one case in its own folder under ``root``; its outcome."""
    folder = root / f"{case.kind}-{case.name}"
    folder.mkdir()
    args = case.make(folder)
    inputs = file_states(folder)
    result = d2gslam(args, folder, min(timeout, VIEW_TIMEOUT) if args[0] == "view" else timeout)
    outcome = {"kind": case.kind, "name": case.name, "args": [str(a) for a in args]}
    if result is None:
        return outcome | {"result": "hang", "detail": f"still running after {timeout} s"}
    lines = [line for line in result.stderr.strip().splitlines() if line.strip()]
    errors = [line for line in lines if "error" in line.lower() or "Traceback" in line]
    if "Traceback" in result.stderr:
        verdict, detail = "traceback", result.stderr.strip().splitlines()[-1]
    elif result.returncode == 2 and errors == lines[-1:] and lines[-1].startswith("d2gslam: error: "):
        verdict, detail = "one-line error", lines[-1]
    elif result.returncode == 0:
        verdict, detail = "ran", ""
    else:
        verdict, detail = f"exit status {result.returncode}", (lines or [""])[-1]
    bad = non_finite_files(folder, inputs) + (["stdout"] if printed_non_finite(result.stdout) else [])
    if bad and verdict in ("one-line error", "ran"):
        verdict, detail = "non-finite output", ", ".join(bad)
    return outcome | {"result": verdict, "detail": detail}


# --- the valid starting points ---------------------------------------------------------------

def make_base(work: Path, timeout: float) -> tuple[Path, Path]:
    """A valid 64x48 sequence of 4 frames and a run directory made from it."""
    seq, run = work / "base_seq", work / "base_run"
    if not (seq / "rgb.txt").is_file():
        shutil.rmtree(seq, ignore_errors=True)
        done = d2gslam(["generate", "synthetic", "--out", seq, "--size", "64x48", "--frames", "4", "--quiet"], work,
                       timeout)
        if done is None or done.returncode != 0:
            raise SystemExit(f"fuzz_cli: could not generate the base sequence: {done and done.stderr}")
    if not (run / "metrics.json").is_file():
        shutil.rmtree(run, ignore_errors=True)
        done = d2gslam(["run", "--config", CONFIG, "--data", seq, "--out", run, *FAST], work, 10 * timeout)
        if done is None or done.returncode != 0:
            raise SystemExit(f"fuzz_cli: could not run on the base sequence: {done and done.stderr}")
    return seq, run


def copy(source: Path, folder: Path, name: str) -> Path:
    target = folder / name
    shutil.copytree(source, target)
    return target


def rewrite(path: Path, edit: Callable[[str], str]) -> None:
    path.write_text(edit(path.read_text()))


def run_args(data: Path, folder: Path, *extra: str) -> list[str]:
    return ["run", "--config", CONFIG, "--data", data, "--out", folder / "out", *FAST, *extra]


# --- the cases -------------------------------------------------------------------------------

def list_cases(seq: Path) -> list[Case]:
    """Image lists: each mutation of each list, then a run."""
    def first_stamp(text: str) -> str:
        return next(line for line in text.splitlines() if line and not line.startswith("#")).split()[0]

    mutations = {
        "duplicate_timestamp": lambda t: t + f"{first_stamp(t)} {t.splitlines()[-1].split()[1]}\n",
        "timestamps_within_a_microsecond": lambda t: t + f"{float(first_stamp(t)) + 4e-7:.7f} "
                                                         f"{t.splitlines()[-1].split()[1]}\n",
        "nan_timestamp": lambda t: t.replace(first_stamp(t), "nan", 1),
        "inf_timestamp": lambda t: t.replace(first_stamp(t), "inf", 1),
        "huge_timestamp": lambda t: t.replace(first_stamp(t), "1e300", 1),
        "negative_timestamp": lambda t: t.replace(first_stamp(t), "-5", 1),
        "no_path_column": lambda t: t + "1234.5\n",
        "words_not_numbers": lambda t: t + "abc def\n",
        "empty": lambda t: "",
        "comments_only": lambda t: "# nothing\n",
        "missing_image": lambda t: t + "2000.0 rgb/none.png\n",
        "image_is_a_folder": lambda t: t.replace(t.splitlines()[-1].split()[1], ".", 1),
    }
    cases = []
    for listing in ("rgb.txt", "depth.txt", "masks.txt"):
        for name, edit in mutations.items():
            def make(folder, listing=listing, edit=edit):
                data = copy(seq, folder, "seq")
                rewrite(data / listing, edit)
                return run_args(data, folder)
            cases.append(Case("lists", f"{listing}:{name}", make))

        def not_utf8(folder, listing=listing):
            data = copy(seq, folder, "seq")
            (data / listing).write_bytes((data / listing).read_bytes() + b"# \xff\xfe\n")
            return run_args(data, folder)

        def missing(folder, listing=listing):
            data = copy(seq, folder, "seq")
            (data / listing).unlink()
            return run_args(data, folder)
        cases += [Case("lists", f"{listing}:not_utf8", not_utf8), Case("lists", f"{listing}:missing", missing)]
    return cases


def image_cases(seq: Path) -> list[Case]:
    """The second frame's colour, depth or mask image: unreadable, empty, cut short, of another
    size, of another pixel type."""
    import cv2

    def other_size(path: Path):
        shape = (24, 32, 3) if path.parent.name == "rgb" else (24, 32)
        cv2.imwrite(str(path), np.zeros(shape, np.uint16 if path.parent.name == "depth" else np.uint8))

    def other_type(path: Path):
        cv2.imwrite(str(path), np.zeros((48, 64), np.uint8) if path.parent.name == "depth"
                    else np.zeros((48, 64, 3), np.uint16))

    writers = {"garbage": lambda p: p.write_bytes(b"not an image"), "empty": lambda p: p.write_bytes(b""),
               "truncated": lambda p: p.write_bytes(p.read_bytes()[: len(p.read_bytes()) // 2]),
               "other_size": other_size, "other_type": other_type}
    cases = []
    for kind in ("rgb", "depth", "masks"):
        for name, write in writers.items():
            def make(folder, kind=kind, write=write):
                data = copy(seq, folder, "seq")
                write(sorted((data / kind).iterdir())[1])
                return run_args(data, folder)
            cases.append(Case("images", f"{kind}:{name}", make))
    return cases


def replaced_file_cases(seq: Path, kind: str, filename: str, contents: dict[str, str | bytes]) -> list[Case]:
    """One case per entry of ``contents``: the sequence with ``filename`` holding that text (or
    those bytes), then a run."""
    def make(folder, content):
        data = copy(seq, folder, "seq")
        (data / filename).write_bytes(content.encode() if isinstance(content, str) else content)
        return run_args(data, folder)
    return [Case(kind, name, lambda folder, c=content: make(folder, c)) for name, content in contents.items()]


def intrinsics_cases(seq: Path) -> list[Case]:
    good = json.loads((seq / "intrinsics.json").read_text())
    texts = {
        "nan_fx": json.dumps(good | {"fx": float("nan")}), "inf_fy": json.dumps(good | {"fy": float("inf")}),
        "negative_fx": json.dumps(good | {"fx": -5.0}), "zero_fy": json.dumps(good | {"fy": 0}),
        "nan_cx": json.dumps(good | {"cx": float("nan")}), "huge_width": json.dumps(good | {"width": 10 ** 12}),
        "inf_width": json.dumps(good | {"width": float("inf")}), "text_width": json.dumps(good | {"width": "wide"}),
        "other_width": json.dumps(good | {"width": 80}), "missing_fx": json.dumps({k: v for k, v in good.items()
                                                                                   if k != "fx"}),
        "nan_distortion": json.dumps(good | {"distortion": [float("nan")] * 5}),
        "a_list": "[1, 2, 3]", "not_json": "fx = 5", "empty": "", "null": "null",
    }
    texts["not_utf8"] = b'{"fx": 5, "name": "\xff"}'
    return replaced_file_cases(seq, "intrinsics", "intrinsics.json", texts)


def groundtruth_cases(seq: Path) -> list[Case]:
    lines = (seq / "groundtruth.txt").read_text().splitlines()
    body = [line for line in lines if line and not line.startswith("#")]
    texts = {
        "nan_pose": "\n".join(body[:1] + [body[1].rsplit(" ", 1)[0] + " nan"] + body[2:]) + "\n",
        "inf_position": "\n".join([" ".join([body[0].split()[0], "inf", *body[0].split()[2:]])] + body[1:]) + "\n",
        "seven_columns": "\n".join([body[0].rsplit(" ", 1)[0]] + body[1:]) + "\n",
        "zero_quaternion": "\n".join([" ".join(body[0].split()[:4] + ["0", "0", "0", "0"])] + body[1:]) + "\n",
        "only_the_first_two_frames": "\n".join(body[:2]) + "\n",
        "duplicate_line": "\n".join(body + body[:1]) + "\n",
        "empty": "",
    }
    texts["not_utf8"] = b"# \xff\n" + (seq / "groundtruth.txt").read_bytes()
    return replaced_file_cases(seq, "groundtruth", "groundtruth.txt", texts)


def config_cases(seq: Path) -> list[Case]:
    files = {
        "duplicate_key": "mapping:\n  iterations: 3\n  iterations: 4\n",
        "duplicate_section": "data:\n  stride: 1\ndata:\n  scale: 1.0\n",
        "nan_value": "mapping:\n  lr_means: .nan\n", "inf_value": "dynamic:\n  time_sigma: .inf\n",
        "huge_exponent": "mapping:\n  lr_means: 1e400\n", "unknown_key": "mapping:\n  iteratons: 3\n",
        "unknown_section": "maping:\n  iterations: 3\n", "wrong_type": "mapping:\n  iterations: many\n",
        "float_for_int": "mapping:\n  densify_every: 2.5\n", "negative_count": "data:\n  stride: -1\n",
        "list_for_section": "mapping: [1, 2]\n", "top_level_list": "- 1\n- 2\n", "invalid_yaml": "data: [1,\n",
        "tabs": "data:\n\tstride: 2\n", "bool_for_number": "data:\n  scale: yes\n",
    }
    cases = []
    for name, text in files.items():
        def make(folder, text=text):
            (folder / "c.yaml").write_text(text)
            return ["run", "--config", folder / "c.yaml", "--data", seq, "--out", folder / "out", *FAST]
        cases.append(Case("config", name, make))

    def not_utf8(folder):
        (folder / "c.yaml").write_bytes(b"data:\n  stride: 1  # \xe9\n")
        return ["run", "--config", folder / "c.yaml", "--data", seq, "--out", folder / "out", *FAST]
    cases.append(Case("config", "not_utf8", not_utf8))
    sets = ["mapping.iterations", "=3", "mapping.lr_means=nan", "camera.fx=inf", "dynamic.time_sigma=-inf",
            "unknown.key=1", "mapping.nope=1", "data.scale=0", "data.scale=1e-300", "run.device=gpu",
            "run.device=cuda:99", "mapping.lr_means=-1", "tracking.iterations=-5", "data.stride=1e9",
            "data.max_frames=0", "mapping=3", "camera.fx=500", "dynamic.replay_frames=0", "data.max_dt=nan"]
    for value in sets:
        cases.append(Case("set", value, lambda folder, v=value: run_args(seq, folder, "--set", v)))
    return cases


def option_cases(seq: Path, run: Path) -> list[Case]:
    """Numeric and size options of every subcommand."""
    def cmd(*args):
        return lambda folder: [a(folder) if callable(a) else a for a in args]
    out = lambda folder: folder / "out"  # noqa: E731
    traj = run / "trajectory.txt"
    options = {
        "run": [("--scale", v) for v in ("nan", "0", "2", "-1", "abc", "inf")]
               + [("--stride", v) for v in ("0", "-1", "1.5")] + [("--max-frames", v) for v in ("0", "-3", "x")]
               + [("--viewer-port", "70000")],
        "eval": [("--max-dt", v) for v in ("-1", "nan", "inf", "0", "x")],
        "render": [("--time", v) for v in ("nan", "inf", "-inf", "x")] + [("--frame", v) for v in ("-1", "99999",
                                                                                                  "x")],
        "mesh": [("--voxel", v) for v in ("0", "-1", "nan")] + [("--depth-max", v) for v in ("0", "inf")]
                + [("--samples", v) for v in ("0", "-1")],
        "view": [("--port", v) for v in ("-1", "70000", "x")] + [("--fps", v) for v in ("0", "inf", "nan")],
        "generate": [("--size", v) for v in ("0x0", "10x10", "99999x99999", "axb", "64x")]
                    + [("--frames", v) for v in ("0", "-1")] + [("--seed", "-1"), ("--depth-noise", "nan"),
                                                               ("--depth-noise", "-1"), ("--holes", "1"),
                                                               ("--holes", "-0.1"), ("--holes", "nan")],
        "demo": [("--size", "bad"), ("--size", "1x1"), ("--frames", "0"), ("--seed", "-1"), ("--frames", "1.5"),
                 ("--set", "dynamic.iterations=-1"), ("--set", "dynamic.iterationz=3"), ("--set", "dynamic.iterations"),
                 ("--set", "run.device=cuda:99"), ("--movers", "yes")],
    }
    options["generate"] += [("--objects", "x"), ("--seed", "1.5"), ("--frames", "x"), ("--case", "nope")]
    base = {
        "run": lambda f: ["run", "--config", CONFIG, "--data", seq, "--out", out(f), *FAST],
        "eval": lambda f: ["eval", "--traj", traj, "--gt", seq / "groundtruth.txt"],
        "render": lambda f: ["render", "--run", run, "--out", out(f), "--quiet"],
        "mesh": lambda f: ["mesh", "--run", run, "--quiet"],
        "view": lambda f: ["view", run],
        "generate": lambda f: ["generate", "synthetic", "--out", out(f), "--frames", "2", "--size", "64x48",
                               "--quiet"],
        "demo": lambda f: ["demo", "--out", out(f)],
    }
    cases = []
    for command, pairs in options.items():
        for option, value in pairs:
            cases.append(Case("options", f"{command} {option} {value}",
                              lambda f, c=command, o=option, v=value: base[c](f) + [o, v]))
    cases += [Case("options", "generate insert --objects 0",
                   lambda f: ["generate", "insert", "--src", seq, "--out", out(f), "--objects", "0", "--quiet"]),
              Case("options", "generate insert --objects 9",
                   lambda f: ["generate", "insert", "--src", seq, "--out", out(f), "--objects", "9", "--quiet"]),
              Case("options", "generate insert without --src",
                   lambda f: ["generate", "insert", "--out", out(f), "--quiet"])]
    return cases


def run_dir_cases(run: Path) -> list[Case]:
    """Damaged files of a run directory, read by render, mesh and view."""
    def truncate(path: Path):
        path.write_bytes(path.read_bytes()[: len(path.read_bytes()) // 2])

    def nan_ply(path: Path):
        raw = bytearray(path.read_bytes())
        at = raw.index(b"end_header\n") + len(b"end_header\n")
        raw[at:at + 4] = np.float32(np.nan).tobytes()
        path.write_bytes(bytes(raw))

    def nan_npz(path: Path):
        with np.load(path) as data:
            arrays = dict(data)
        arrays["means"] = arrays["means"].copy()
        if arrays["means"].size:
            arrays["means"].flat[0] = np.nan
        else:
            arrays["time_origin"] = np.float64(np.nan)
        np.savez(path, **arrays)

    def nan_first_pose(text: str) -> str:
        lines = text.splitlines()
        first = next(i for i, line in enumerate(lines) if line and not line.startswith("#"))
        words = lines[first].split()
        lines[first] = " ".join([words[0], "nan", *words[2:]])
        return "\n".join(lines) + "\n"

    damage = {
        "static.ply:truncated": ("map/static.ply", truncate), "static.ply:empty": ("map/static.ply",
                                                                                 lambda p: p.write_bytes(b"")),
        "static.ply:garbage": ("map/static.ply", lambda p: p.write_bytes(b"ply\nformat ascii 1.0\n")),
        "static.ply:nan": ("map/static.ply", nan_ply), "static.ply:missing": ("map/static.ply", Path.unlink),
        "dynamic.npz:truncated": ("map/dynamic.npz", truncate),
        "dynamic.npz:garbage": ("map/dynamic.npz", lambda p: p.write_bytes(b"PK\x03\x04 not really")),
        "dynamic.npz:nan": ("map/dynamic.npz", nan_npz),
        "trajectory.txt:nan": ("trajectory.txt", lambda p: rewrite(p, nan_first_pose)),
        "trajectory.txt:not_utf8": ("trajectory.txt", lambda p: p.write_bytes(b"\xff\xfe" + p.read_bytes())),
        "trajectory.txt:empty": ("trajectory.txt", lambda p: p.write_text("")),
        "trajectory.txt:missing": ("trajectory.txt", Path.unlink),
        "intrinsics.json:nan": ("intrinsics.json", lambda p: rewrite(p, lambda t: re.sub(r'"fx": [^,]+', '"fx": NaN',
                                                                                         t))),
        "intrinsics.json:missing": ("intrinsics.json", Path.unlink),
    }
    commands = {
        "render": lambda r, f: ["render", "--run", r, "--out", f / "out", "--quiet"],
        "mesh": lambda r, f: ["mesh", "--run", r, "--quiet"],
        "view": lambda r, f: ["view", r, "--port", "0"],
    }
    cases = []
    for name, (relative, edit) in damage.items():
        for command, args in commands.items():
            def make(folder, relative=relative, edit=edit, args=args):
                damaged = copy(run, folder, "run")
                edit(damaged / relative)
                return args(damaged, folder)
            cases.append(Case("run directory", f"{command} {name}", make))
    return cases


def output_cases(seq: Path, run: Path) -> list[Case]:
    """Output folders that cannot be used."""
    def a_file(folder):
        (folder / "taken").write_text("x")
        return folder / "taken"

    def under_a_file(folder):
        return a_file(folder) / "out"

    def not_empty(folder):
        (folder / "full").mkdir()
        (folder / "full" / "keep.txt").write_text("keep")
        return folder / "full"

    commands = {
        "run": lambda o: ["run", "--config", CONFIG, "--data", seq, "--out", o, *FAST],
        "render": lambda o: ["render", "--run", run, "--out", o, "--quiet"],
        "generate": lambda o: ["generate", "synthetic", "--out", o, "--frames", "2", "--size", "64x48", "--quiet"],
        "demo": lambda o: ["demo", "--out", o],
    }
    cases = [Case("outputs", f"{command} --out {kind.__name__}", lambda f, c=cmd, k=kind: c(k(f)))
             for command, cmd in commands.items() for kind in (a_file, under_a_file, not_empty)]
    cases.append(Case("outputs", "run --resume without a checkpoint",
                      lambda f: ["run", "--config", CONFIG, "--data", seq, "--out", not_empty(f), "--resume", *FAST]))
    cases.append(Case("outputs", "render into the run directory",
                      lambda f: ["render", "--run", copy(run, f, "run"), "--out", f / "run", "--quiet"]))
    return cases


def eval_cases(seq: Path, run: Path) -> list[Case]:
    gt = seq / "groundtruth.txt"

    def traj(text):
        def make(folder):
            (folder / "t.txt").write_text(text)
            return ["eval", "--traj", folder / "t.txt", "--gt", gt]
        return make

    stamps = [line.split()[0] for line in gt.read_text().splitlines() if line and not line.startswith("#")]
    still = "".join(f"{t} 0 0 0 0 0 0 1\n" for t in stamps)
    cases = [Case("eval", "nan", traj(f"{stamps[0]} nan 0 0 0 0 0 1\n")),
             Case("eval", "empty", traj("")),
             Case("eval", "no_overlap", traj("1.0 0 0 0 0 0 0 1\n2.0 0 0 0 0 0 0 1\n")),
             Case("eval", "stationary_sim3", lambda f: traj(still)(f) + ["--alignment", "sim3"]),
             Case("eval", "stationary_against_itself_sim3",
                  lambda f: ["eval", "--traj", traj(still)(f)[2], "--gt", f / "t.txt", "--alignment", "sim3"])]

    def not_utf8(folder):
        (folder / "t.txt").write_bytes(b"\xff" + gt.read_bytes())
        return ["eval", "--traj", folder / "t.txt", "--gt", gt]
    return cases + [Case("eval", "not_utf8", not_utf8)]


def degenerate_cases(seq: Path) -> list[Case]:
    """Sequences that are valid but say nothing: they must run (or refuse) with finite outputs."""
    import cv2

    def edit_images(kind, image):
        def make(folder):
            data = copy(seq, folder, "seq")
            for path in (data / kind).iterdir():
                cv2.imwrite(str(path), image(cv2.imread(str(path), cv2.IMREAD_UNCHANGED)))
            return run_args(data, folder)
        return make

    def stationary(folder):
        data = copy(seq, folder, "seq")
        rgb = sorted((data / "rgb").iterdir())
        depth = sorted((data / "depth").iterdir())
        for r, d in zip(rgb[1:], depth[1:]):
            shutil.copy(rgb[0], r)
            shutil.copy(depth[0], d)
        lines = [line for line in (data / "groundtruth.txt").read_text().splitlines() if not line.startswith("#")]
        pose = " ".join(lines[0].split()[1:])
        (data / "groundtruth.txt").write_text("".join(f"{line.split()[0]} {pose}\n" for line in lines))
        return run_args(data, folder)

    def rgb_without_depth(folder):
        data = copy(seq, folder, "seq")
        lines = (data / "depth.txt").read_text().splitlines()
        last = max(i for i, line in enumerate(lines) if line and not line.startswith("#"))
        (data / "depth.txt").write_text("\n".join(lines[:last]) + "\n")
        return run_args(data, folder)

    return [Case("degenerate", "rgb_without_depth", rgb_without_depth),
            Case("degenerate", "all_black", edit_images("rgb", np.zeros_like)),
            Case("degenerate", "no_valid_depth", edit_images("depth", np.zeros_like)),
            Case("degenerate", "all_saturated", edit_images("rgb", lambda a: np.full_like(a, 255))),
            Case("degenerate", "stationary_camera", stationary)]


def benchmark_cases(seq: Path) -> list[Case]:
    """``download`` and ``suite`` with bad names, folders, servers, suite files and options."""
    def suite_file(text: str | bytes):
        def make(folder):
            path = folder / "suite.yaml"
            (path.write_bytes if isinstance(text, bytes) else path.write_text)(text)
            return ["suite", path, "--out", folder / "out", "--quiet"]
        return make

    def a_file(folder):
        (folder / "taken").write_text("x")
        return folder / "taken"

    return [Case("benchmarks", "download an unknown dataset", lambda f: ["download", "kitti", "00", "--root", f]),
            Case("benchmarks", "download an unknown sequence", lambda f: ["download", "tum", "walkin", "--root", f]),
            Case("benchmarks", "download an ambiguous name", lambda f: ["download", "bonn", "", "--root", f]),
            Case("benchmarks", "download --root a file", lambda f: ["download", "tum", "fr1/xyz", "--root",
                                                                    a_file(f), "--quiet"]),
            Case("benchmarks", "download from no server", lambda f: ["download", "tum", "fr1/xyz", "--root", f / "r",
                                                                     "--base-url", "http://127.0.0.1:1", "--quiet"]),
            Case("benchmarks", "download from a malformed URL", lambda f: ["download", "tum", "fr1/xyz", "--root",
                                                                           f / "r", "--base-url", "::", "--quiet"]),
            Case("benchmarks", "suite unknown", lambda f: ["suite", "tum-dinamic", "--out", f / "out"]),
            Case("benchmarks", "suite file not YAML", suite_file("sequences: [\n")),
            Case("benchmarks", "suite file not UTF-8", suite_file(b"sequences:\n  - {data: \xff}\n")),
            Case("benchmarks", "suite file without sequences", suite_file("root: x\n")),
            Case("benchmarks", "suite file with an unknown key",
                 suite_file(f"sequences:\n  - {{data: {seq}}}\nfoo: 1\n")),
            Case("benchmarks", "suite file with a bad set",
                 suite_file(f"set: [nope=1]\nsequences:\n  - {{data: {seq}}}\n")),
            Case("benchmarks", "suite --out a file", lambda f: ["suite", "tum-dynamic", "--out", a_file(f)]),
            Case("benchmarks", "suite --num-cpus 0", lambda f: ["suite", "tum-dynamic", "--out", f / "o", "--num-cpus",
                                                                "0"]),
            Case("benchmarks", "suite --set without =", lambda f: ["suite", "tum-dynamic", "--out", f / "o", "--set",
                                                                   "tracking.iterations"])]


def all_cases(seq: Path, run: Path) -> list[Case]:
    return (list_cases(seq) + image_cases(seq) + intrinsics_cases(seq) + groundtruth_cases(seq) + config_cases(seq)
            + option_cases(seq, run) + run_dir_cases(run) + output_cases(seq, run) + eval_cases(seq, run)
            + degenerate_cases(seq) + benchmark_cases(seq))


def fuzz(args: argparse.Namespace) -> dict:
    work = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="d2gslam_fuzz_"))
    work.mkdir(parents=True, exist_ok=True)
    seq, run = make_base(work, args.timeout)
    cases = [c for c in all_cases(seq, run) if args.only is None or c.kind == args.only]
    root = Path(tempfile.mkdtemp(prefix="cases_", dir=work))
    with ThreadPoolExecutor(args.jobs) as pool:
        outcomes = list(pool.map(lambda c: judge(c, root, args.timeout), cases))
    passed = {"one-line error", "ran"}
    table = Counter((o["kind"], o["result"]) for o in outcomes)
    return {"cases": len(outcomes), "failures": sum(o["result"] not in passed for o in outcomes),
            "table": [{"kind": k, "result": r, "cases": n} for (k, r), n in sorted(table.items())],
            "outcomes": outcomes, "work": str(work)}


def show(result: dict) -> None:
    for o in result["outcomes"]:
        if o["result"] not in ("one-line error", "ran"):
            print(f"FAIL {o['kind']}: {o['name']}: {o['result']}: {o['detail'][:200]}")
    print(f"{'class':<16}{'result':<20}{'cases':>6}")
    for row in result["table"]:
        print(f"{row['kind']:<16}{row['result']:<20}{row['cases']:>6}")
    print(f"{result['cases']} cases, {result['failures']} failures (tracebacks, hangs, other exit statuses, "
          "non-finite outputs)")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--work", help="keep the base data and every case's folder here (default: a temporary one)")
    parser.add_argument("--timeout", type=float, default=120.0, help="seconds a case may take before it is a hang")
    parser.add_argument("--jobs", type=int, default=2, help="cases run at a time")
    parser.add_argument("--only", help="run only the cases of this class (e.g. lists, options, 'run directory')")
    parser.add_argument("--out", default="fuzz_cli.json")
    args = parser.parse_args(argv)
    return report("fuzz_cli", lambda: fuzz(args), show, args.out)


if __name__ == "__main__":
    sys.exit(main())
