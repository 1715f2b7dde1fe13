"""The ``d2gslam`` command: generate data, run the system, render its maps, evaluate trajectories, a demo.

Every user error (missing file, bad config key, bad value) ends the command with one line
``d2gslam: error: <message>`` on stderr and exit status 2.
"""

import argparse
import logging
import math
import os
import sys
import threading
from collections.abc import Callable
from pathlib import Path

from d2gslam_warp.errors import InputError
from d2gslam_warp.io.json_text import json_text


class Parser(argparse.ArgumentParser):
    """argparse with one-line usage errors (exit status 2), prefixed by the program's name.

    Attributes:
        options: every argument added, in order (read by the tests that feed each option hostile
            values).
        commands: the subcommands' parsers by name (empty until :meth:`add_subparsers`).
    """

    def __init__(self, *args, **kwargs):
        self.options: list[argparse.Action] = []  # before argparse's own __init__ adds --help
        self.commands: dict[str, Parser] = {}
        super().__init__(*args, **kwargs)

    def add_argument(self, *args, **kwargs) -> argparse.Action:
        action = super().add_argument(*args, **kwargs)
        self.options.append(action)
        return action

    def add_subparsers(self, **kwargs):
        action = super().add_subparsers(**kwargs)
        self.commands = action.choices
        return action

    def error(self, message: str):
        self.exit(2, f"{self.prog.split()[0]}: error: {message} (see '{self.prog} --help')\n")


def report(prog: str, compute: Callable[[], dict], show: Callable[[dict], None], out: str | None) -> int:
    """The tail of a benchmark or evaluation app: check that ``out``'s folder exists, run
    ``compute``, print its result with ``show`` and write it as JSON to ``out`` (None: not written).
    Bad input (an :class:`InputError`) is one line on stderr, ``prog: error: ...``, exit status 2,
    and no file."""
    try:
        if out and not Path(out).resolve().parent.is_dir():
            raise InputError(f"--out {out}: folder {Path(out).resolve().parent} not found")
        result = compute()
    except InputError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    show(result)
    if out:
        Path(out).write_text(json_text(result))
    return 0


def finite_number(text: str) -> float:
    """argparse type: a finite number."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def positive_number(text: str) -> float:
    """argparse type: a finite number > 0."""
    value = finite_number(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {text!r}")
    return value


def count_at_least(minimum: int) -> Callable[[str], int]:
    """argparse type: an integer >= ``minimum``."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be at least {minimum}, got {value}")
        return value
    return parse


def port_number(text: str) -> int:
    """argparse type: a TCP port, 0 (any free one) to 65535."""
    value = count_at_least(0)(text)
    if value > 65535:
        raise argparse.ArgumentTypeError(f"must be 0 to 65535, got {value}")
    return value


def parse_size(text: str) -> tuple[int, int]:
    """``"WxH"`` -> (W, H)."""
    w, sep, h = text.lower().partition("x")
    if not sep or not w.isdigit() or not h.isdigit():
        raise InputError(f"--size: expected WxH such as 320x240, got {text!r}")
    return int(w), int(h)


def cmd_generate(args: argparse.Namespace) -> int:
    from d2gslam_warp.data.synthetic import generate_insert, generate_synthetic

    if args.kind == "synthetic":
        width, height = parse_size(args.size)
        frames = 60 if args.frames is None else args.frames
        out = generate_synthetic(args.out, width=width, height=height, frames=frames, seed=args.seed,
                                 depth_noise=args.depth_noise, hole_fraction=args.holes,
                                 progress=not args.quiet, movers=not args.no_movers, case=args.case)
    else:
        if args.src is None:
            raise InputError("generate insert: --src TUM_DIR is required")
        out = generate_insert(args.src, args.out, seed=args.seed, objects=args.objects, max_frames=args.frames,
                              progress=not args.quiet, case=args.case)
    print(f"wrote {out}")
    return 0


def cmd_eval(args: argparse.Namespace) -> int:
    from d2gslam_warp.eval.trajectory import evaluate_files

    result = evaluate_files(args.traj, args.gt, max_dt=args.max_dt, alignment=args.alignment)
    print(json_text(result), end="")
    return 0


def run_overrides(args: argparse.Namespace) -> list[str]:
    """The ``--set`` assignments implied by the shortcut flags, then the explicit ones."""
    shortcuts = [("run.device", args.device), ("data.max_frames", args.max_frames),
                 ("data.stride", args.stride), ("data.scale", args.scale)]
    return [f"{key}={value}" for key, value in shortcuts if value is not None] + list(args.set)


def cmd_run(args: argparse.Namespace) -> int:
    from d2gslam_warp.config import load_config
    from d2gslam_warp.run import run

    config = load_config(args.config, run_overrides(args))
    if not args.viewer:
        print(json_text(run(config, args.data, args.out, resume=args.resume)), end="")
        return 0
    from d2gslam_warp.view.live import LiveView
    from d2gslam_warp.view.server import listen

    server = listen(args.viewer_host, args.viewer_port, "--viewer-port")
    print(f"live viewer at http://{args.viewer_host}:{server.get_port()}", file=sys.stderr, flush=True)
    try:
        print(json_text(run(config, args.data, args.out, resume=args.resume, viewer=LiveView(server))), end="")
        print("run finished; the viewer stays open (Ctrl-C stops it)", file=sys.stderr, flush=True)
        threading.Event().wait()
    finally:
        server.stop()
    return 0


def cmd_render(args: argparse.Namespace) -> int:
    from d2gslam_warp.replay import render_run

    count = render_run(args.run, args.out, frame=args.frame, time=args.time, data_dir=args.data,
                       device=args.device, progress=not args.quiet)
    print(f"rendered {count} frame{'s' if count != 1 else ''} into {args.out}")
    return 0


def cmd_mesh(args: argparse.Namespace) -> int:
    from d2gslam_warp.tsdf import mesh_run

    scores = mesh_run(args.run, args.data, args.voxel, args.depth_max, args.samples, args.device,
                      progress=not args.quiet)
    print(f"wrote {Path(args.run) / 'mesh.ply'}")
    if scores:
        print(json_text(scores), end="")
    return 0


def cmd_view(args: argparse.Namespace) -> int:
    from d2gslam_warp.view.server import open_viewer

    server, viewer = open_viewer(args.run, args.data, args.host, args.port, args.device, args.points, args.fps)
    print(f"viewer of {args.run} at http://{args.host}:{server.get_port()} (Ctrl-C stops it)", flush=True)
    try:
        threading.Event().wait()
    finally:
        viewer.close()
        server.stop()
    return 0


def cmd_download(args: argparse.Namespace) -> int:
    from d2gslam_warp.bench.catalog import find
    from d2gslam_warp.bench.download import download, run_command

    entries = [find(args.dataset, name) for name in args.sequences]  # every name checked before any download
    for entry in entries:
        folder = download(entry, args.root, base_url=args.base_url, progress=not args.quiet)
        print(f"{entry.short}: {folder}\n  run it: {run_command(entry, folder)}")
    return 0


def cmd_suite(args: argparse.Namespace) -> int:
    from d2gslam_warp.bench.download import make_folder, require
    from d2gslam_warp.bench.suite import load_suite, run_suite
    from d2gslam_warp.bench.tables import write_results
    from d2gslam_warp.config import load_config
    from d2gslam_warp.device import check_device

    require("ray")
    check_device(args.device, "--device")
    suite = load_suite(args.suite, Path(args.root))
    load_config(None, suite.overrides + args.set)  # a bad assignment is one line before anything runs
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: is a file, not a folder")
    make_folder(out, "--out")
    outcomes = run_suite(suite, out, args.device, args.ray, args.set, fetch=args.download, progress=not args.quiet,
                         num_cpus=args.num_cpus)
    rows = write_results(suite, outcomes, out)
    failed = [r for r in rows if r["status"] == "failed"]
    for r in failed:
        print(f"{r['sequence']}: failed: {r['error']}", file=sys.stderr)
    print(f"{len(rows) - len(failed)} of {len(rows)} sequences done ({sum(r['status'] == 'skipped' for r in rows)} "
          f"finished before); tables: {out / 'results.md'}, {out / 'results.csv'}, {out / 'results.json'}")
    return 0 if not failed else 1


def cmd_demo(args: argparse.Namespace) -> int:
    from d2gslam_warp.demo import DemoOptions, demo_summary, run_demo

    width, height = parse_size(args.size)
    out, metrics = run_demo(DemoOptions(out=None if args.out is None else Path(args.out), width=width, height=height,
                                        frames=args.frames, movers=args.movers, seed=args.seed, device=args.device,
                                        overrides=tuple(args.set)))
    print(demo_summary(metrics, out))
    return 0


def build_parser() -> Parser:
    from d2gslam_warp.demo import DEMO_FRAMES, DEMO_SETTINGS

    parser = Parser(prog="d2gslam", description="D2GSLAM: dense RGB-D SLAM for dynamic scenes.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)

    gen = sub.add_parser("generate", help="write a synthetic dynamic sequence, or insert movers into a TUM clip")
    gen.add_argument("kind", choices=["synthetic", "insert"])
    gen.add_argument("--out", required=True, help="output folder (must not exist or be empty)")
    gen.add_argument("--src", help="insert: the TUM folder to insert moving objects into")
    gen.add_argument("--size", default="320x240", help="synthetic: image size WxH, 64x48 to 640x480")
    gen.add_argument("--frames", type=count_at_least(1), default=None,
                     help="number of frames (synthetic default 60; insert default: all of --src)")
    gen.add_argument("--seed", type=count_at_least(0), default=0)
    gen.add_argument("--objects", type=count_at_least(1), default=2, help="insert: number of moving objects, 1 to 4")
    gen.add_argument("--depth-noise", type=finite_number, default=0.0,
                     help="synthetic: depth noise std at 1 m, metres (grows with depth squared)")
    gen.add_argument("--holes", type=finite_number, default=0.0, help="synthetic: fraction of invalid depth pixels")
    gen.add_argument("--no-movers", action="store_true", help="synthetic: the same room and camera, no movers")
    gen.add_argument("--case", default="default",
                     help="synthetic: the scene: default, contact (movers touching the floor, a table, a wall), "
                          "occlusion (a static pillar), clutter (static boxes, no movers); insert: the movers: "
                          "default (floating), contact (boxes sliding on the real desk or floor), slow (the same, "
                          "3 mm per frame), border (entering from the image borders)")
    gen.add_argument("--quiet", action="store_true", help="no progress bars")
    gen.set_defaults(func=cmd_generate)

    ev = sub.add_parser("eval", help="ATE/RPE of an estimated trajectory against ground truth (JSON)")
    ev.add_argument("--traj", required=True, help="estimated trajectory, TUM format")
    ev.add_argument("--gt", required=True, help="ground-truth trajectory, TUM format")
    ev.add_argument("--max-dt", type=positive_number, default=0.02, help="timestamp matching tolerance, seconds")
    ev.add_argument("--alignment", choices=["se3", "sim3", "none"], default="se3")
    ev.set_defaults(func=cmd_eval)

    run = sub.add_parser("run", help="run the system on an RGB-D folder")
    run.add_argument("--config", required=True, help="YAML config (see configs/README.md)")
    run.add_argument("--data", required=True, help="input folder (TUM layout)")
    run.add_argument("--out", required=True, help="run directory to write")
    run.add_argument("--device", help="shortcut for --set run.device=...")
    run.add_argument("--max-frames", type=count_at_least(1), help="shortcut for --set data.max_frames=...")
    run.add_argument("--stride", type=count_at_least(1), help="shortcut for --set data.stride=...")
    run.add_argument("--scale", type=positive_number, help="shortcut for --set data.scale=...")
    run.add_argument("--viewer", action="store_true", help="show the map live in a web browser (viser)")
    run.add_argument("--viewer-host", default="127.0.0.1", help="--viewer: address to listen on")
    run.add_argument("--viewer-port", type=port_number, default=8080, help="--viewer: port (0: any free one)")
    run.add_argument("--resume", action="store_true",
                     help="continue an interrupted run from OUT/checkpoint (same --config and --set options)")
    run.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                     help="override a config key, e.g. --set data.max_dt=0.03 (repeatable, applied last)")
    run.set_defaults(func=cmd_run)

    ren = sub.add_parser("render", help="render a run's static and dynamic maps at any frame's pose and time")
    ren.add_argument("--run", required=True, help="run directory written by 'd2gslam run'")
    ren.add_argument("--out", required=True, help="folder for rgb/, depth/ (and video.mp4); must not hold files")
    ren.add_argument("--frame", type=count_at_least(0),
                     help="render only this frame (index into trajectory.txt); default: all")
    ren.add_argument("--time", type=finite_number,
                     help="slice the dynamic Gaussians at this time, seconds since the first frame (default: "
                          "each frame's own time)")
    ren.add_argument("--data", help="the run's input folder: also write video.mp4, input beside render")
    ren.add_argument("--device", default="cpu")
    ren.add_argument("--quiet", action="store_true", help="no progress bars")
    ren.set_defaults(func=cmd_render)

    mesh = sub.add_parser("mesh",
                          help="TSDF mesh of a run's static map (OUT/mesh.ply), scored against a ground-truth mesh")
    mesh.add_argument("--run", required=True, help="run directory written by 'd2gslam run'")
    mesh.add_argument("--data", help="the run's input folder with mesh.ply (synthetic sequences): score the mesh")
    mesh.add_argument("--voxel", type=positive_number, default=0.02, help="TSDF voxel size, metres")
    mesh.add_argument("--depth-max", type=positive_number, default=5.0, help="fuse rendered depth up to this, metres")
    mesh.add_argument("--samples", type=count_at_least(1), default=200000,
                      help="points sampled on each mesh for the scores")
    mesh.add_argument("--device", default="cpu", help="where the static map is rendered")
    mesh.add_argument("--quiet", action="store_true", help="no progress bars")
    mesh.set_defaults(func=cmd_mesh)

    view = sub.add_parser("view", help="browse a run directory in a web browser (viser)")
    view.add_argument("run", help="run directory written by 'd2gslam run'")
    view.add_argument("--data", help="the run's input folder: frame images and the ground-truth trajectory")
    view.add_argument("--host", default="127.0.0.1", help="address to listen on (0.0.0.0 exposes the viewer)")
    view.add_argument("--port", type=port_number, default=8080, help="port to listen on (0: any free one)")
    view.add_argument("--points", action="store_true", help="draw Gaussians as points instead of splats")
    view.add_argument("--fps", type=positive_number, default=10.0, help="frames per second while playing")
    view.add_argument("--device", default="cpu", help="where the dynamic map is sliced")
    view.set_defaults(func=cmd_view)

    demo = sub.add_parser("demo", help="generate a synthetic room with moving objects and run the system on it",
                          description="Write a synthetic RGB-D sequence (a textured room, a moving camera, three "
                                      "moving objects, exact depth, poses and motion masks) into OUT/data, run the "
                                      "system on it into OUT/run, and print the trajectory error, the render "
                                      "quality, the motion masks' agreement with the truth and the command that "
                                      "shows the result in a browser.")
    demo.add_argument("--out", help="folder for data/ and run/ (default: d2gslam_demo, or d2gslam_demo_2, ... "
                                    "when that exists)")
    demo.add_argument("--size", default="64x48", help="image size WxH, 64x48 to 640x480 (default: %(default)s)")
    demo.add_argument("--frames", type=count_at_least(1), default=DEMO_FRAMES,
                      help="number of frames (default: %(default)s)")
    demo.add_argument("--movers", action=argparse.BooleanOptionalAction, default=True,
                      help="the moving objects (separated from the room and mapped with 4D Gaussians); "
                           "--no-movers: the room alone (default: with them)")
    demo.add_argument("--seed", type=count_at_least(0), default=0,
                      help="random seed of the sequence (default: %(default)s)")
    demo.add_argument("--device", default="cpu",
                      help="where the system runs: cpu, cuda:0, ... (default: %(default)s)")
    demo.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                      help="override a config key as in 'd2gslam run' (the demo's own setting: "
                           f"{', '.join(DEMO_SETTINGS)}; --set dynamic.iterations=100 restores the default)")
    demo.set_defaults(func=cmd_demo)
    down = sub.add_parser("download", help="fetch TUM RGB-D or Bonn RGB-D Dynamic sequences by name and unpack them")
    down.add_argument("dataset", choices=["tum", "bonn"])
    down.add_argument("sequences", nargs="+", metavar="SEQUENCE",
                      help="the dataset's name (rgbd_dataset_freiburg3_walking_xyz, rgbd_bonn_balloon) or a short "
                           "one (fr3/walking_xyz, walking_xyz, balloon)")
    down.add_argument("--root", default="datasets", help="folder for the archives and sequences (default: %(default)s)")
    down.add_argument("--base-url", help="fetch from this server instead of the dataset's (a mirror)")
    down.add_argument("--quiet", action="store_true", help="no progress bars")
    down.set_defaults(func=cmd_download)

    suite = sub.add_parser("suite", help="run a benchmark suite (each sequence a Ray task) and tabulate it")
    suite.add_argument("suite", help="tum-dynamic, bonn, tum-static, or a YAML suite file")
    suite.add_argument("--out", required=True, help="folder for the run directories and results.{json,csv,md}")
    suite.add_argument("--root", default="datasets", help="where named sequences are (default: %(default)s)")
    suite.add_argument("--download", action="store_true", help="download the named sequences that are missing first")
    suite.add_argument("--device", default="cpu", help="cpu, or cuda:0 (each run then asks Ray for one GPU)")
    suite.add_argument("--ray", metavar="ADDRESS", help="join this Ray cluster (default: Ray embedded on this machine)")
    suite.add_argument("--num-cpus", type=count_at_least(1),
                       help="embedded Ray: CPUs it may use (default: all; a CPU run takes one)")
    suite.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                       help="override a config key in every run (repeatable)")
    suite.add_argument("--quiet", action="store_true", help="no progress bars")
    suite.set_defaults(func=cmd_suite)
    return parser


def quiet_warp() -> None:
    """Keep Warp's start-up and module-load messages out of the command's output (warnings stay)."""
    import warp

    warp.config.log_level = logging.WARNING


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``d2gslam`` console script; returns the exit status."""
    args = build_parser().parse_args(argv)
    quiet_warp()
    try:
        return args.func(args)
    except InputError as exc:
        print(f"d2gslam: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("d2gslam: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader of the output went away (``d2gslam eval ... | head``): stop quietly, and
        # keep Python from failing again when it flushes stdout at exit.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141


if __name__ == "__main__":
    sys.exit(main())
