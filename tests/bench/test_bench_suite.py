"""``d2gslam suite`` with Ray embedded (2 CPUs) over two tiny synthetic sequences (one found by
its catalogue name) and a broken one: two results, one failure reported, a re-run that skips the
finished two, and tables that hold what the run directories' metrics.json hold."""

import csv
import json
import sys
from pathlib import Path

import pytest
from test_cli import assert_one_line_error, d2gslam

from d2gslam_warp.bench.tables import OURS, published
from d2gslam_warp.data.synthetic import generate_synthetic

pytest.importorskip("ray", reason="ray is in the 'suite' extra: pip install -e '.[suite]'")

REPO = Path(__file__).resolve().parents[2]
NAMED = "rgbd_dataset_freiburg3_walking_xyz"
FAST = ["tracking.iterations=3", "mapping.iterations=3", "dynamic.iterations=3"]


@pytest.fixture(scope="module")
def suite_file(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("suite")
    generate_synthetic(root / "local", width=64, height=48, frames=3, seed=0, progress=False)
    generate_synthetic(root / "datasets" / "tum" / NAMED, width=64, height=48, frames=3, seed=1, progress=False)
    (root / "broken").mkdir()
    (root / "suite.yaml").write_text(
        f"root: datasets\nset: [{', '.join(FAST)}]\nsequences:\n"
        f"  - {{data: local, config: {REPO / 'configs' / 'synthetic.yaml'}}}\n"
        "  - {dataset: tum, sequence: fr3/walking_xyz}\n"
        "  - {data: broken}\n")
    return root / "suite.yaml"


def test_a_suite_runs_reports_the_failure_and_resumes(suite_file, tmp_path):
    out = tmp_path / "out"
    first = d2gslam("suite", suite_file, "--out", out, "--num-cpus", "2", "--quiet")
    assert first.returncode == 1, first.stderr
    assert "2 of 3 sequences done (0 finished before)" in first.stdout
    assert "broken: failed: " in first.stderr and "rgb.txt: list file not found" in first.stderr
    results = json.loads((out / "results.json").read_text())
    rows = {r["sequence"]: r for r in results["rows"]}
    assert [r["sequence"] for r in results["rows"]] == ["local", NAMED, "broken"]
    for name in ("local", NAMED):
        metrics = json.loads((out / name / "metrics.json").read_text())
        assert rows[name]["status"] == "done"
        assert rows[name]["ate_rmse_cm"] == pytest.approx(100 * metrics["ate_rmse_m"])
        assert rows[name]["frames"] == metrics["frames"] == 3
        assert rows[name]["frame_ms"] == pytest.approx(metrics["timings"]["frame_ms"]["mean"])
        assert rows[name]["render_psnr_db"] == pytest.approx(metrics["render_psnr_db"])
    assert rows["broken"]["status"] == "failed" and "rgb.txt: list file not found" in rows["broken"]["error"]
    assert not (out / "broken" / "metrics.json").exists()
    with open(out / "results.csv") as f:
        table = list(csv.DictReader(f))
    assert [r["sequence"] for r in table] == ["local", NAMED, "broken"]
    assert float(table[1]["ate_rmse_cm"]) == pytest.approx(rows[NAMED]["ate_rmse_cm"])
    md = (out / "results.md").read_text()
    paper = published()["ate_rmse_cm"][f"tum/{NAMED}"]["D2GSLAM"]
    assert f"| {OURS} | {rows['local']['ate_rmse_cm']:.1f} | {rows[NAMED]['ate_rmse_cm']:.1f} | -- |" in md
    assert f"| D2GSLAM | -- | {paper:.1f} | -- |" in md and "D2GSLAM paper" in md
    assert results["published"][NAMED]["D2GSLAM"] == paper == 1.4
    assert rows[NAMED]["paper_ate_rmse_cm"] == 1.4 and rows["local"]["paper_ate_rmse_cm"] is None
    assert table[1]["paper_ate_rmse_cm"] == "1.4"

    again = d2gslam("suite", suite_file, "--out", out, "--num-cpus", "2", "--quiet")
    assert again.returncode == 1
    assert "2 of 3 sequences done (2 finished before)" in again.stdout
    rerun = {r["sequence"]: r for r in json.loads((out / "results.json").read_text())["rows"]}
    assert rerun["local"]["status"] == rerun[NAMED]["status"] == "skipped"
    assert rerun["local"]["ate_rmse_cm"] == rows["local"]["ate_rmse_cm"]


def test_suite_input_errors_are_one_line(suite_file, tmp_path, monkeypatch):
    assert_one_line_error(d2gslam("suite", "tum-dinamic", "--out", tmp_path / "o"), "neither a built-in suite")
    bad = tmp_path / "bad.yaml"
    bad.write_text("sequences:\n  - {data: x, colour: red}\n")
    assert_one_line_error(d2gslam("suite", bad, "--out", tmp_path / "o"), "sequences[0]", "colour")
    assert_one_line_error(d2gslam("suite", suite_file, "--out", tmp_path / "o", "--set", "nope=1"), "nope")
    (tmp_path / "a_file").write_text("x")
    assert_one_line_error(d2gslam("suite", suite_file, "--out", tmp_path / "a_file" / "o"), "--out",
                          "cannot make this folder")
    monkeypatch.setitem(sys.modules, "ray", None)
    assert_one_line_error(d2gslam("suite", suite_file, "--out", tmp_path / "o"), "ray is not installed", ".[suite]")
    monkeypatch.undo()
    missing = d2gslam("suite", "tum-static", "--out", tmp_path / "o", "--root", tmp_path / "none", "--quiet")
    assert missing.returncode == 1 and "not downloaded (d2gslam download tum fr1/xyz" in missing.stderr


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_a_run_ends_with_the_worker_that_started_it():
    """A process started with ``end_with_parent`` is ended when its parent is killed (as a suite's
    runs are when Ray's workers go with Ctrl-C)."""
    import subprocess
    import time

    code = ("import subprocess, sys; from d2gslam_warp.bench.suite import end_with_parent; "
            "p = subprocess.Popen(['sleep', '60'], preexec_fn=end_with_parent); print(p.pid, flush=True); "
            "import time; time.sleep(60)")
    parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    child = int(parent.stdout.readline())
    parent.kill()
    parent.wait()
    deadline = time.monotonic() + 10
    state = "running"
    while time.monotonic() < deadline:
        try:
            state = next(line.split()[1] for line in open(f"/proc/{child}/status") if line.startswith("State"))
        except FileNotFoundError:
            state = "gone"
        if state in ("gone", "Z"):  # ended (a zombie where nothing reaps orphans)
            break
        time.sleep(0.1)
    assert state in ("gone", "Z"), state
