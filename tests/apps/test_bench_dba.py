"""The bundle-adjustment benchmark: bad arguments are one-line errors; a tiny run times exact graphs."""

import json

import pytest
import torch
from conftest import load_app

from d2gslam_warp.geometry.camera import Intrinsics
from d2gslam_warp.tracking.dba import normal_equations


@pytest.fixture(scope="module")
def bench():
    return load_app("bench_dba")


@pytest.mark.parametrize("argv, key", [(["--keyframes", "1"], "--keyframes"), (["--size", "64by48"], "--size"),
                                       (["--device", "cuda:99"], "--device"),
                                       (["--out", "/nonexistent-folder/b.json"], "--out")])
def test_bad_arguments_exit_2_naming_the_flag(bench, tmp_path, capsys, argv, key):
    out = tmp_path / "b.json"
    assert bench.main(["--device", "cpu", "--size", "64x48", "--out", str(out), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and key in err[0]
    assert not out.exists()


def test_the_benchmark_graph_is_exact_and_timed(bench, tmp_path):
    """Its correspondences are exact projections: zero cost at the poses they were made with."""
    intr = Intrinsics(fx=52.5, fy=52.5, cx=31.5, cy=23.5, width=64, height=48)
    T_wc, corr = bench.window_graph(4, 2, intr, 4, "cpu")
    assert corr.edges == 2 * (3 + 2) and int(corr.offsets[-1]) == corr.edges * 16 * 12
    eq = normal_equations(T_wc, corr, intr, scale=2.0)
    assert eq.cost / eq.pixels < 1e-6 and eq.pixels == int(corr.offsets[-1])
    assert torch.isfinite(eq.H).all()
    out = tmp_path / "b.json"
    assert bench.main(["--device", "cpu", "--size", "64x48", "--stride", "4", "--keyframes", "4", "--neighbours", "2",
                       "--iterations", "2", "--warmup", "1", "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["edges"] == 10 and len(result["iteration_ms"]["all"]) == 2
    assert result["iteration_ms"]["median"] > 0
