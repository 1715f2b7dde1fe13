"""The operation-count bench: bad arguments are one-line errors; a tiny run counts what its calls issue."""

import json

import pytest
import torch
from conftest import load_app

FEW = ["--set", "tracking.iterations=3", "--set", "mapping.iterations=3", "--set", "dynamic.iterations=3"]


@pytest.fixture(scope="module")
def bench():
    return load_app("bench_ops")


@pytest.mark.parametrize("argv, key", [(["--size", "64by48"], "--size"), (["--frames", "4", "--skip", "3"], "--frames"),
                                       (["--set", "separation.reachh=3"], "separation.reachh")])
def test_bad_arguments_exit_2_naming_the_flag(bench, tmp_path, capsys, argv, key):
    assert bench.main([*argv, "--out", str(tmp_path / "o.json")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("bench_ops: error:") and key in err and len(err.splitlines()) == 1
    assert not (tmp_path / "o.json").exists()


def test_counts_every_call_and_restores_the_stages(bench, tmp_path, capsys):
    """Frames 2..5 of a 64x48 run: one prealignment and one alignment per frame, each issuing
    operations; the separation's mask is computed at least once a frame; afterwards the stage
    methods are the originals again, and a tally counts a boolean index as a readback."""
    from d2gslam_warp.separation.stage import SeparationStage
    from d2gslam_warp.tracking.stage import TrackingStage

    methods = (SeparationStage.mask, SeparationStage.accept, TrackingStage.prealign, TrackingStage.track)
    out = tmp_path / "ops.json"
    assert bench.main(["--size", "64x48", "--frames", "6", "--skip", "2", *FEW, "--out", str(out)]) == 0
    rows = {r["call"]: r for r in json.loads(out.read_text())["rows"]}
    assert rows["tracking.prealign"]["calls"] == 4 and rows["tracking.track"]["calls"] == 4
    assert rows["separation.accept"]["calls"] == 4 and rows["separation.mask"]["calls"] >= 4
    assert all(r["ops_per_call"] > 10 for r in rows.values())
    assert "| tracking.track | 4 |" in capsys.readouterr().out
    assert (SeparationStage.mask, SeparationStage.accept, TrackingStage.prealign, TrackingStage.track) == methods
    counts, sites = bench.collections.Counter(), bench.collections.Counter()
    x = torch.arange(5.0)
    with bench.Tally(counts, sites):
        x[x > 2].sum()
        (x + 1).view(5, 1)
    assert counts == {"ops": 4, "readbacks": 1}  # gt, the boolean index, sum, add; the view is not counted
