"""The separation benchmark: bad arguments are one-line errors; a tiny run writes its table's JSON."""

import json

import pytest
from conftest import load_app


@pytest.fixture(scope="module")
def bench():
    return load_app("bench_separation")


@pytest.mark.parametrize("argv, key", [(["--frames", "5"], "--frames"), (["--size", "64by48"], "--size")])
def test_bad_arguments_exit_2_naming_the_flag(bench, tmp_path, capsys, argv, key):
    out = tmp_path / "b.json"
    assert bench.main(["--device", "cpu", "--size", "64x48", "--frames", "12", "--out", str(out), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and key in err[0]
    assert not out.exists()


def test_a_short_run_times_every_stage_and_scores_the_masks(bench, tmp_path):
    out = tmp_path / "b.json"
    assert bench.main(["--device", "cpu", "--size", "64x48", "--frames", "12", "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["frames_timed"] == 12 - 2 - bench.WARMUP
    assert result["frames_masked"] > 0 and result["frames_scored"] > 0
    assert 0.0 <= result["mask_iou"] <= 1.0
    for stage in ("r_g", "detector_ccl", "r_p", "prompts", "refiner"):
        assert result["stages_ms"][stage]["median"] >= 0.0


def test_a_harder_case_without_movers_reports_the_masked_share(bench, tmp_path):
    out = tmp_path / "c.json"
    assert bench.main(["--device", "cpu", "--size", "64x48", "--frames", "12", "--case", "clutter", "--out",
                       str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["case"] == "clutter" and result["frames_scored"] == 0 and result["mask_iou"] is None
    shares = [f["masked_share"] for f in result["frames"]]
    assert all(0.0 <= s <= 1.0 for s in shares)
    assert result["masked_share"] == pytest.approx(sum(shares) / len(shares))


def test_the_real_clip_without_movers_reports_the_masked_share(bench, tmp_path, tum_clip):
    """``--insert CLIP --case none`` separates the clip as it is: nothing to score, every frame's
    masked share; ``--case none`` needs ``--insert``."""
    out = tmp_path / "n.json"
    assert bench.main(["--device", "cpu", "--size", "64x48", "--frames", "10", "--insert", str(tum_clip), "--case",
                       "none", "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["frames_timed"] == 10 - 2 - bench.WARMUP and result["frames_scored"] == 0
    assert result["mask_iou"] is None and 0.0 <= result["masked_share"] <= 1.0
    assert bench.main(["--device", "cpu", "--size", "64x48", "--frames", "10", "--case", "none", "--out",
                       str(tmp_path / "m.json")]) == 2
