"""The pipeline benchmark: bad arguments are one-line errors; a tiny run's table agrees with its runs."""

import json

import pytest
import yaml
from conftest import load_app

FEW = ["--set", "tracking.iterations=3", "--set", "mapping.iterations=3", "--set", "dynamic.iterations=3",
       "--set", "run.progress=false"]


@pytest.fixture(scope="module")
def bench():
    return load_app("bench_slam")


@pytest.mark.parametrize("argv, key", [(["--sequences", "synthetic,bonn"], "--sequences"),
                                       (["--sequences", "tum", "--tum", "/nonexistent"], "--tum"),
                                       (["--size", "64by48"], "--size"), (["--frames", "2"], "--frames"),
                                       (["--count-frames", "1"], "--count-frames"),
                                       (["--set", "tracking.iterationz=3"], "tracking.iterationz"),
                                       (["--variant", "bad/name dynamic.lambda_motion=0"], "--variant"),
                                       (["--variant", "a dynamic.lambda_motion"], "--variant"),
                                       (["--variant", "a dynamic.lambda_motoin=0"], "dynamic.lambda_motoin"),
                                       (["--variant", "a", "--ablation"], "--variant"),
                                       (["--repeat", "0"], "--repeat")])
def test_bad_arguments_exit_2_naming_the_flag(bench, tmp_path, capsys, argv, key):
    out = tmp_path / "b.json"
    assert bench.main(["--device", "cpu", "--size", "64x48", "--frames", "4", "--sequences", "synthetic",
                       "--out", str(out), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and key in err[0], err
    assert not out.exists()


def test_a_tum_size_of_another_aspect_ratio_is_refused(bench, tum_clip, tmp_path, capsys):
    assert bench.main(["--device", "cpu", "--size", "64x64", "--frames", "4", "--sequences", "tum",
                       "--tum", str(tum_clip), "--out", str(tmp_path / "b.json")]) == 2
    assert "aspect ratio" in capsys.readouterr().err


def test_a_short_run_reports_what_its_run_directory_measured(bench, tmp_path, capsys):
    """The table and JSON give the run directory's timings and accuracy; the profiled re-run of
    frames 2..5 gives the steps the run directory records (tracking iterations, 3 mapping steps
    a keyframe after the first, 3 dynamic steps a frame with moving content), host time for
    the stages that ran, and no launches on the CPU."""
    out = tmp_path / "b.json"
    assert bench.main(["--device", "cpu", "--size", "64x48", "--frames", "5", "--sequences", "synthetic",
                       "--count-frames", "5", "--work", str(tmp_path / "work"), "--out", str(out), *FEW]) == 0
    result = json.loads(out.read_text())
    written = json.loads((tmp_path / "work" / "runs" / "synthetic" / "metrics.json").read_text())
    (r,) = result["rows"]
    t = written["timings"]
    assert r["frames"] == 5 and r["size"] == [64, 48]
    for column, key in bench.STAGES.items():
        assert r["ms"][column] == pytest.approx(t[key]["mean"])
    assert r["total_ms"] == pytest.approx(sum(r["ms"].values()))
    assert r["fps"] == pytest.approx(1000.0 / r["total_ms"])
    assert r["ate_cm"] == pytest.approx(100.0 * written["ate_rmse_m"])
    assert r["psnr_db"] == written["render_psnr_db"] and r["mask_iou"] == written["mask_iou"]
    assert r["gaussians"] == written["gaussians"] > 0 and r["gpu_peak_mib"] is None
    table = capsys.readouterr().out
    assert "| synthetic | default | 0 | 5 |" in table and f"{r['total_ms']:.1f}" in table
    counts = result["counts"]["synthetic"]
    stages = counts["stages"]
    assert counts["frames"] == 4
    if written["joint_tracking_frames"] == 0:
        assert stages["tracking"]["steps"] == pytest.approx(written["tracking_iterations_mean"])
    assert stages["mapping"]["steps"] == pytest.approx(3 * (written["keyframes"] - 1) / 4)
    assert stages["dynamic"]["steps"] == pytest.approx(3 * t["dynamic_ms_per_dynamic_frame"]["frames"] / 4)
    assert stages["tracking"]["host_ms"] > 0 and stages["separation"]["host_ms"] > 0
    assert stages["tracking"]["host_ms_per_step"] == pytest.approx(stages["tracking"]["host_ms"]
                                                                  / stages["tracking"]["steps"])
    assert all(stage[key] is None for stage in stages.values() for key in ("launches", "kernels", "syncs"))
    assert "| synthetic | tracking |" in table


def test_variants_and_seeds_run_with_their_settings(bench, tmp_path, capsys):
    """Two variants times two seeds: four run directories, each configured with its variant's
    overrides and its seed; the rows give each run's own scores, and the summary their mean and
    spread."""
    out, work = tmp_path / "b.json", tmp_path / "work"
    assert bench.main(["--device", "cpu", "--size", "64x48", "--frames", "4", "--sequences", "synthetic",
                       "--count-frames", "0", "--variant", "plain", "--variant", "still dynamic.iterations=0",
                       "--repeat", "2", "--work", str(work), "--out", str(out), *FEW]) == 0
    result = json.loads(out.read_text())
    assert [(r["variant"], r["seed"]) for r in result["rows"]] == [("plain", 0), ("plain", 1), ("still", 0),
                                                                   ("still", 1)]
    for r in result["rows"]:
        run_dir = work / "runs" / "synthetic" / r["variant"] / f"seed{r['seed']}"
        config = yaml.safe_load((run_dir / "config.yaml").read_text())
        written = json.loads((run_dir / "metrics.json").read_text())
        assert config["run"]["seed"] == r["seed"]
        assert config["dynamic"]["iterations"] == (0 if r["variant"] == "still" else 3)
        assert r["psnr_db"] == written["render_psnr_db"] and r["ssim"] == written["render_ssim"]
        assert r["keyframe_psnr_db"] == written["keyframe_psnr_db"]
        assert r["background_dynamic_alpha"] == written["render_background_dynamic_alpha"]
    plain = [r["psnr_db"] for r in result["rows"] if r["variant"] == "plain"]
    (summary,) = [e for e in bench.summarise(result["rows"]) if e["variant"] == "plain"]
    assert summary["psnr_db"]["mean"] == pytest.approx(sum(plain) / 2)
    assert summary["psnr_db"]["spread"] == pytest.approx(abs(plain[0] - plain[1]))
    assert "mean (spread: largest minus smallest) over 2 seeds" in capsys.readouterr().out
