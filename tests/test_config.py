"""Config loading: strict keys and types, overrides, round trip, documentation of every key."""

from pathlib import Path

import pytest
import yaml

from d2gslam_warp.config import Config, config_reference, dump_config, load_config
from d2gslam_warp.errors import InputError

REPO = Path(__file__).resolve().parents[1]


def write(tmp_path, text: str) -> Path:
    path = tmp_path / "c.yaml"
    path.write_text(text)
    return path


def test_defaults_and_shipped_configs_load():
    assert load_config(None) == Config()
    for name in ("tum", "bonn", "synthetic"):
        config = load_config(REPO / "configs" / f"{name}.yaml")
        assert config.data.format == ("bonn" if name == "bonn" else "tum")


def test_overrides_typed_and_ordered():
    config = load_config(REPO / "configs" / "tum.yaml",
                         ["data.stride=2", "data.max_frames=10", "data.max_frames=null", "data.scale=0.5",
                          "run.device=cuda:1", "camera.distortion=[0.1, -0.2]", "run.progress=false"])
    assert config.data.stride == 2 and config.data.max_frames is None
    assert config.data.scale == 0.5 and isinstance(config.data.scale, float)
    assert config.run.device == "cuda:1" and config.run.progress is False
    assert config.camera.distortion == [0.1, -0.2]


def test_int_accepted_for_float():
    assert load_config(None, ["data.depth_scale=1000"]).data.depth_scale == 1000.0


def test_exponent_without_dot_is_a_number(tmp_path):
    """YAML 1.1 reads 1e-4 as a string; float keys accept it as the number it means."""
    assert load_config(None, ["mapping.lr_means=1e-4"]).mapping.lr_means == 1e-4
    assert load_config(write(tmp_path, "mapping:\n  lr_means: 2e-5\n")).mapping.lr_means == 2e-5


@pytest.mark.parametrize("text, key", [
    ("data:\n  strid: 2\n", "data.strid"),
    ("dat:\n  stride: 2\n", "dat"),
    ("data:\n  stride: two\n", "data.stride"),
    ("data:\n  stride: 1.5\n", "data.stride"),
    ("data:\n  format: kitti\n", "data.format"),
    ("run:\n  progress: 1\n", "run.progress"),
    ("data: 3\n", "data"),
    ("camera:\n  distortion: 0.1\n", "camera.distortion"),
])
def test_file_errors_name_file_and_key(tmp_path, text, key):
    path = write(tmp_path, text)
    with pytest.raises(InputError) as info:
        load_config(path)
    message = str(info.value)
    assert str(path) in message and f"{key}:" in message and "\n" not in message


@pytest.mark.parametrize("assignment, key", [
    ("data.nope=1", "data.nope"), ("nope.stride=1", "nope"), ("data.stride=x", "data.stride"),
    ("data=1", "data"), ("stride", "stride"), ("data.scale=0", "data.scale"), ("data.scale=1.5", "data.scale"),
    ("data.stride=0", "data.stride"), ("run.device=gpu", "run.device"), ("camera.fx=-5", "camera.fx"),
    ("tracking.patience=0", "tracking.patience"), ("tracking.min_alpha=1", "tracking.min_alpha"),
    ("mapping.lr_means=-1e-4", "mapping.lr_means"), ("mapping.initial_opacity=1", "mapping.initial_opacity"),
    ("mapping.expand_downsample=0", "mapping.expand_downsample"), ("mapping.ssim_weight=2", "mapping.ssim_weight"),
    ("dba.window=1", "dba.window"), ("dba.robust_scale=0", "dba.robust_scale"),
    ("dba.min_overlap=1.5", "dba.min_overlap"), ("dba.flow_preset=slow", "dba.flow_preset"),
])
def test_override_and_range_errors_name_key(assignment, key):
    overrides = [assignment]
    if assignment == "camera.fx=-5":
        overrides += ["camera.fy=5", "camera.cx=1", "camera.cy=1", "camera.width=4", "camera.height=4"]
    with pytest.raises(InputError, match=key.replace(".", r"\.")):
        load_config(None, overrides)


def test_partial_intrinsics_rejected():
    with pytest.raises(InputError, match=r"camera\.fy"):
        load_config(None, ["camera.fx=500"])


def test_invalid_yaml_and_missing_file(tmp_path):
    with pytest.raises(InputError, match="invalid YAML"):
        load_config(write(tmp_path, "data: [1,\n"))
    with pytest.raises(InputError, match="config file not found"):
        load_config(tmp_path / "missing.yaml")


@pytest.mark.parametrize("value", [".nan", ".inf", "-.inf", "nan", "inf", "1e999"])
def test_non_finite_numbers_are_refused_in_files_and_overrides(tmp_path, value):
    with pytest.raises(InputError, match=r"--set mapping\.lr_means: expected a finite number"):
        load_config(None, [f"mapping.lr_means={value}"])
    path = write(tmp_path, f"dynamic:\n  time_sigma: {value}\n")
    with pytest.raises(InputError, match=r"c.yaml: dynamic\.time_sigma: expected a finite number"):
        load_config(path)


def test_a_key_given_twice_in_a_file_is_refused_naming_both_lines(tmp_path):
    with pytest.raises(InputError, match=r"c.yaml:4: duplicate key 'iterations' \(first at line 2\)"):
        load_config(write(tmp_path, "mapping:\n  iterations: 5\n  densify_every: 3\n  iterations: 6\n"))
    with pytest.raises(InputError, match=r"c.yaml:3: duplicate key 'data' \(first at line 1\)"):
        load_config(write(tmp_path, "data:\n  stride: 2\ndata:\n  scale: 0.5\n"))


def test_a_file_that_is_not_utf8_is_named(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_bytes(b"data:\n  stride: 2  # \xe9t\xe9\n")
    with pytest.raises(InputError, match=r"c.yaml: not UTF-8 text \(byte 21\)"):
        load_config(path)


def test_messages_name_the_option_once_and_suggest_the_closest_key(tmp_path):
    with pytest.raises(InputError) as info:
        load_config(None, ["mapping.iterations"])
    assert str(info.value) == "--set 'mapping.iterations': expected key=value, e.g. data.stride=2"
    with pytest.raises(InputError) as info:
        load_config(None, ["mapping.iteratons=5"])
    assert str(info.value) == "--set mapping.iteratons: unknown config key; did you mean 'mapping.iterations'?"
    with pytest.raises(InputError, match=r"data\.strid: unknown config key; did you mean 'data\.stride'\?"):
        load_config(write(tmp_path, "data:\n  strid: 2\n"))
    with pytest.raises(InputError) as info:
        load_config(None, ["zzzz.qqqq=1"])
    assert str(info.value) == "--set zzzz: unknown config key"


def test_dump_round_trip(tmp_path):
    config = load_config(None, ["data.stride=3", "camera.fx=1", "camera.fy=2", "camera.cx=3", "camera.cy=4",
                                "camera.width=5", "camera.height=6"])
    path = write(tmp_path, dump_config(config))
    assert load_config(path) == config
    assert yaml.safe_load(path.read_text())["data"]["stride"] == 3


def test_readme_documents_every_key():
    readme = (REPO / "configs" / "README.md").read_text()
    for key, _, default, _ in config_reference():
        assert f"| `{key}` |" in readme, key
        assert f"`{default}`" in readme, key
