"""A suite's results: one row per sequence from its run directory's ``metrics.json``, written as
``results.json``, ``results.csv`` and ``results.md`` beside the numbers published for the same
sequences (``published.json``: the D2GSLAM paper's and peers', each with its source).

``results.md`` follows the paper's tables: a row per method, a column per sequence, ATE RMSE in
centimetres, and the mean over the sequences each method has; then time per frame, PSNR and the
failures.
"""

import csv
import io
import json
import statistics
from importlib import resources
from pathlib import Path

from d2gslam_warp.bench.suite import Outcome, Suite
from d2gslam_warp.io.json_text import json_text
from d2gslam_warp.io.trajectory import write_text_atomic

OURS = "d2gslam-warp (this run)"
"""The row of this suite's runs in ``results.md``."""
PAPER = "D2GSLAM"
"""The paper's own row in ``published.json``."""
COLUMNS = ["sequence", "dataset_key", "status", "frames", "ate_rmse_cm", "paper_ate_rmse_cm", "frame_ms",
           "render_psnr_db", "mask_iou", "tracking_failures", "wall_s", "error"]
"""The columns of ``results.csv`` (and the fields of each row in ``results.json``)."""


def published() -> dict:
    """The contents of ``published.json`` (numbers and their sources)."""
    return json.loads(resources.files("d2gslam_warp.bench").joinpath("published.json").read_text(encoding="utf-8"))


def published_for(numbers: dict, key: str | None) -> dict[str, float]:
    """The published ATE [cm] of the sequence ``key`` (``tum/<folder>``) by method; empty for a
    sequence given by folder or one no source has."""
    return numbers["ate_rmse_cm"].get(key or "", {})


def result_row(suite: Suite, outcome: Outcome, out: Path, numbers: dict) -> dict:
    """The row of one sequence: its metrics when it finished, its error when it failed, and the
    D2GSLAM paper's ATE of the same sequence (None where it has none)."""
    job = next(j for j in suite.jobs if j.name == outcome.name)
    key = f"{job.entry.dataset}/{job.entry.folder}" if job.entry is not None else None
    row = dict.fromkeys(COLUMNS)
    row.update({"sequence": outcome.name, "status": outcome.status, "error": outcome.error or None, "dataset_key": key,
                "wall_s": outcome.seconds if outcome.status != "skipped" else None,
                "paper_ate_rmse_cm": published_for(numbers, key).get(PAPER)})
    metrics_path = out / outcome.name / "metrics.json"
    if outcome.status != "failed" and metrics_path.is_file():
        m = json.loads(metrics_path.read_text(encoding="utf-8"))
        ate = m.get("ate_rmse_m")
        row.update({"frames": m.get("frames"), "ate_rmse_cm": None if ate is None else 100.0 * ate,
                    "frame_ms": m.get("timings", {}).get("frame_ms", {}).get("mean"),
                    "render_psnr_db": m.get("render_psnr_db"), "mask_iou": m.get("mask_iou"),
                    "tracking_failures": m.get("tracking_failures")})
    return row


def number(value, digits: int = 1) -> str:
    return "--" if value is None else f"{value:.{digits}f}"


def markdown(suite: Suite, rows: list[dict], numbers: dict) -> str:
    """``results.md``: the ATE table beside the published rows, then the run's other figures."""
    names = [r["sequence"] for r in rows]
    ate = {OURS: {r["sequence"]: r["ate_rmse_cm"] for r in rows}}
    for r in rows:
        for method, value in published_for(numbers, r["dataset_key"]).items():
            ate.setdefault(method, {})[r["sequence"]] = value
    lines = [f"# Suite {suite.name}: ATE RMSE [cm]", "",
             "| method | " + " | ".join(names) + " | mean (sequences) |", "|---" * (len(names) + 2) + "|"]
    for method, values in ate.items():
        have = [values[n] for n in names if values.get(n) is not None]
        mean = f"{statistics.fmean(have):.2f} ({len(have)})" if have else "--"
        lines.append(f"| {method} | " + " | ".join(number(values.get(n)) for n in names) + f" | {mean} |")
    lines += ["", "Sources of the published rows:", ""]
    lines += [f"- {method}: {numbers['sources'][method]}" for method in ate if method in numbers["sources"]]
    lines += ["", "| sequence | status | frames | ATE cm | paper's ATE cm | ms per frame | PSNR dB | mask IoU | "
              "tracking failures |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['sequence']} | {r['status']} | {r['frames'] or '--'} | {number(r['ate_rmse_cm'], 2)} | "
                     f"{number(r['paper_ate_rmse_cm'])} | "
                     f"{number(r['frame_ms'], 0)} | {number(r['render_psnr_db'])} | {number(r['mask_iou'], 3)} | "
                     f"{'--' if r['tracking_failures'] is None else r['tracking_failures']} |")
    failed = [r for r in rows if r["status"] == "failed"]
    if failed:
        lines += ["", "Failed:", ""] + [f"- {r['sequence']}: {r['error']}" for r in failed]
    return "\n".join(lines) + "\n"


def write_results(suite: Suite, outcomes: list[Outcome], out: Path) -> list[dict]:
    """Write ``results.json``, ``results.csv`` and ``results.md`` into ``out``; returns the rows."""
    numbers = published()
    rows = [result_row(suite, o, out, numbers) for o in outcomes]
    write_text_atomic(out / "results.json", json_text({"suite": suite.name, "rows": rows,
                                                       "published": {r["sequence"]: published_for(
                                                           numbers, r["dataset_key"]) for r in rows},
                                                       "sources": numbers["sources"]}))
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows({k: ("" if v is None else v) for k, v in r.items()} for r in rows)
    write_text_atomic(out / "results.csv", text.getvalue())
    write_text_atomic(out / "results.md", markdown(suite, rows, numbers))
    return rows
