"""The DBA evaluation on ground-truth keyframes: real DIS flow of a synthetic sequence removes pose noise."""

import json

import pytest
from conftest import load_app

from d2gslam_warp.data.synthetic import generate_synthetic


@pytest.fixture(scope="module")
def app():
    return load_app("eval_dba")


@pytest.fixture(scope="module")
def sequence_320(tmp_path_factory):
    """24 frames at 320x240 (moving objects, exact depth): the smallest size at which the flow's
    error in the solution (about 0.4 cm here) is well below the injected pose noise."""
    return generate_synthetic(tmp_path_factory.mktemp("dba") / "seq", width=320, height=240, frames=24, seed=1)


def test_bundle_adjustment_removes_most_of_the_pose_noise(app, sequence_320, tmp_path):
    out = tmp_path / "e.json"
    assert app.main(["--data", str(sequence_320), "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    runs = {r["start"]: r for r in result["runs"]}
    noisy = runs["perturbed"]
    assert result["keyframes"] == 8 and result["edges"] >= 2 * 7
    assert noisy["ate_before_m"] > 0.01
    assert noisy["ate_after_m"] < 0.4 * noisy["ate_before_m"], noisy
    assert runs["ground truth"]["ate_after_m"] < 0.4 * noisy["ate_before_m"]


@pytest.mark.parametrize("argv, key", [(["--every", "0"], "--every"), (["--sigma-t", "-1"], "--sigma-t"),
                                       (["--every", "100"], "--every"), (["--set", "dba.stride=0"], "dba.stride"),
                                       (["--out", "/nonexistent-folder/e.json"], "--out")])
def test_bad_arguments_exit_2_naming_the_flag(app, sequence_320, tmp_path, capsys, argv, key):
    out = tmp_path / "e.json"
    assert app.main(["--data", str(sequence_320), "--frames", "4", "--out", str(out), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and key in err[0], err
    assert not out.exists()
