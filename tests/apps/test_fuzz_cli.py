"""The fuzz harness: it tells a one-line error from a traceback, a hang, another exit status and a
non-finite output, and a pass over one class of cases runs end to end."""

import json
import subprocess

import numpy as np
import pytest
from conftest import load_app


@pytest.fixture(scope="module")
def fuzz():
    return load_app("fuzz_cli")


@pytest.mark.parametrize("returncode, stderr, expected", [
    (2, "d2gslam: error: x.txt: trajectory file not found\n", "one-line error"),
    (2, "slam: 1/4\nd2gslam: error: x.txt: bad\n", "one-line error"),
    (0, "", "ran"),
    (1, 'Traceback (most recent call last):\n  File "x"\nValueError: boom\n', "traceback"),
    (2, "d2gslam: error: one\nd2gslam: error: two\n", "exit status 2"),
    (3, "d2gslam: error: x\n", "exit status 3"),
    (None, "", "hang"),
])
def test_outcomes_are_told_apart(fuzz, tmp_path, monkeypatch, returncode, stderr, expected):
    done = None if returncode is None else subprocess.CompletedProcess([], returncode, "", stderr)
    monkeypatch.setattr(fuzz, "d2gslam", lambda args, cwd, timeout: done)
    case = fuzz.Case("k", "n", lambda folder: ["eval"])
    assert fuzz.judge(case, tmp_path, 1.0)["result"] == expected


def test_non_finite_outputs_are_found(fuzz, tmp_path):
    (tmp_path / "ok").mkdir()
    (tmp_path / "ok" / "m.json").write_text(json.dumps({"a": 1.5, "b": None}))
    (tmp_path / "ok" / "t.txt").write_text("1.0 0.5 0 0 0 0 0 1\n")
    np.savez(tmp_path / "ok" / "d.npz", means=np.zeros((2, 4), np.float32))
    assert fuzz.non_finite_files(tmp_path / "ok") == []
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "m.json").write_text('{"a": NaN}')
    (tmp_path / "bad" / "t.txt").write_text("1.0 inf 0 0 0 0 0 1\n")
    np.savez(tmp_path / "bad" / "d.npz", means=np.array([[0.0, np.inf]], np.float32))
    assert sorted(p.rsplit("/", 1)[1] for p in fuzz.non_finite_files(tmp_path / "bad")) == ["d.npz", "m.json",
                                                                                           "t.txt"]


def test_a_pass_over_the_eval_cases_finds_no_failure(fuzz, tmp_path):
    out = tmp_path / "fuzz.json"
    assert fuzz.main(["--only", "eval", "--work", str(tmp_path / "work"), "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["cases"] == len(fuzz.eval_cases(tmp_path / "work" / "base_seq", tmp_path / "work" / "base_run"))
    assert result["failures"] == 0, [o for o in result["outcomes"] if o["result"] not in ("one-line error", "ran")]
