"""The validation layer, property style: hostile values generated for every config key (given with
``--set`` and in a YAML file) and for every numeric option of every subcommand end the command
with exit status 2 and one line naming the key or option, no traceback, and no output folder.

The values are generated from each field's declared type (``config.field_types``) and from each
option's argparse type, so a key or option added later is covered without editing this file.
"""

import typing
from pathlib import Path
from typing import Literal

import pytest
from test_cli import assert_one_line_error, d2gslam

from d2gslam_warp import cli
from d2gslam_warp.config import Config, field_types, is_section

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "configs" / "tum.yaml"

NOT_A_NUMBER = ["abc", "[1, 2]", "{a: 1}", "true", "''"]
NON_FINITE = ["nan", ".nan", "inf", "-.inf", "1e999"]
HOSTILE = {
    float: NON_FINITE + NOT_A_NUMBER,
    int: ["1.5", "nan", "1e999", "0x"] + NOT_A_NUMBER,
    bool: ["maybe", "2", "[true]", "{a: 1}", "null"],
    str: ["[1, 2]", "{a: 1}", "3", "true", "null"],
}
"""Values no field of the type accepts, as YAML text."""


def hostile_values(tp) -> list[str]:
    """YAML texts that a field of type ``tp`` must refuse."""
    origin = typing.get_origin(tp)
    if origin is Literal:
        return ["not-one-of-them", "3", "[1]", "null"]
    if origin is list:
        (item,) = typing.get_args(tp)
        return ["3", "abc", "{a: 1}"] + [f"[{v}]" for v in hostile_values(item) if not v.startswith(("[", "{"))]
    args = typing.get_args(tp)
    if type(None) in args:  # Optional[X]: null is fine, X's hostile values are not
        (inner,) = [a for a in args if a is not type(None)]
        return [v for v in hostile_values(inner) if v != "null"]
    return HOSTILE[tp]


def config_keys(cls=Config, prefix: str = "") -> list[tuple[str, object]]:
    """(dotted key, declared type) of every config key."""
    keys = []
    for name, tp in field_types(cls).items():
        if is_section(tp):
            keys += config_keys(tp, f"{prefix}{name}.")
        else:
            keys.append((f"{prefix}{name}", tp))
    return keys


CASES = [(key, value) for key, tp in config_keys() for value in hostile_values(tp)]


def test_every_key_gets_cases():
    assert len(config_keys()) == len({k for k, _ in CASES}) and len(config_keys()) > 100


@pytest.mark.parametrize("key, value", CASES, ids=[f"{k}={v}" for k, v in CASES])
def test_a_hostile_set_value_is_refused_naming_the_key(key, value, tmp_path):
    result = d2gslam("run", "--config", CONFIG, "--data", tmp_path / "data", "--out", tmp_path / "out",
                     "--set", f"{key}={value}")
    assert_one_line_error(result, key)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("key, value", CASES[::7], ids=[f"{k}={v}" for k, v in CASES[::7]])
def test_a_hostile_value_in_a_file_is_refused_naming_the_file_and_key(key, value, tmp_path):
    section, name = key.split(".")
    path = tmp_path / "c.yaml"
    path.write_text(f"{section}:\n  {name}: {value}\n")
    result = d2gslam("run", "--config", path, "--data", tmp_path / "data", "--out", tmp_path / "out")
    assert_one_line_error(result, str(path), key)
    assert not (tmp_path / "out").exists()


def numeric_options() -> list[tuple[str, str, list[str]]]:
    """(subcommand, option, its hostile values) of every option with a numeric argparse type."""
    checked = {cli.finite_number: NON_FINITE[:3] + ["x", "", "1,5"],
               cli.positive_number: NON_FINITE[:3] + ["x", "", "0", "-1"],
               cli.port_number: ["-1", "65536", "99999", "x", "1.5"]}
    found = []
    for command, parser in cli.build_parser().commands.items():
        for action in parser.options:
            if action.type in checked:
                found.append((command, action.option_strings[0], checked[action.type]))
            elif getattr(action.type, "__qualname__", "").startswith("count_at_least"):
                found.append((command, action.option_strings[0], ["-1", "1.5", "x", "", "nan", "1e3"]))
    return found


REQUIRED = {"run": ["--config", "c", "--data", "d", "--out", "o"], "eval": ["--traj", "t", "--gt", "g"],
            "render": ["--run", "r", "--out", "o"], "mesh": ["--run", "r"], "view": ["r"],
            "generate": ["synthetic", "--out", "o", "--size", "64x48"], "demo": ["--out", "o"],
            "suite": ["s", "--out", "o"]}
"""Arguments each subcommand needs besides the one under test (names of files that do not exist)."""

OPTION_CASES = [(c, o, v) for c, o, values in numeric_options() for v in values]


def test_every_numeric_option_is_covered():
    """Every option that takes a number has a checking argparse type (so it is generated above)."""
    numeric = {("demo", "--frames"), ("demo", "--seed"), ("eval", "--max-dt"), ("generate", "--depth-noise"),
               ("generate", "--frames"), ("generate", "--holes"), ("generate", "--objects"), ("generate", "--seed"),
               ("mesh", "--depth-max"), ("mesh", "--samples"), ("mesh", "--voxel"), ("render", "--frame"),
               ("render", "--time"), ("run", "--max-frames"), ("run", "--scale"), ("run", "--stride"),
               ("run", "--viewer-port"), ("view", "--fps"), ("view", "--port")}
    numeric.add(("suite", "--num-cpus"))
    assert {(c, o) for c, o, _ in OPTION_CASES} == numeric


@pytest.mark.parametrize("command, option, value", OPTION_CASES, ids=[f"{c} {o} {v}" for c, o, v in OPTION_CASES])
def test_a_hostile_option_value_is_refused_at_parsing(command, option, value, tmp_path):
    args = [str(tmp_path / a) if len(a) == 1 else a for a in REQUIRED[command]]
    result = d2gslam(command, *args, f"{option}={value}")
    assert_one_line_error(result, f"argument {option}")
    assert not (tmp_path / "o").exists()
