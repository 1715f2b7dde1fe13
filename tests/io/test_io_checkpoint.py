"""Checkpoint files: plain data readable with weights_only, random states restored, atomic
replacement, another format version, config or input refused with the key or folder named."""

import numpy as np
import pytest
import torch

from d2gslam_warp.config import dump_config, load_config
from d2gslam_warp.errors import InputError
from d2gslam_warp.io.checkpoint import CHECKPOINT, FORMAT_VERSION, load_checkpoint, save_checkpoint


SOURCE = {"data": "/data/seq", "fingerprint": "ab12"}


def state() -> dict:
    return {"next_frame": 4, "map": torch.arange(5.0), "stats": [{"keyframe": True, "ms": {"tracking": 1.5}}],
            "none": None, "pair": [2, 3]}


def test_round_trip_restores_the_state_and_the_random_streams(tmp_path):
    text = dump_config(load_config(None))
    torch.manual_seed(3)
    np.random.seed(3)
    np.random.randn()  # leaves a cached Gaussian in numpy's state
    save_checkpoint(tmp_path, state(), text, SOURCE)
    expected = (torch.rand(3), np.random.rand(3), np.random.randn(2))
    torch.rand(10), np.random.rand(10), np.random.randn(3)
    got = load_checkpoint(tmp_path, text, SOURCE)
    assert got["next_frame"] == 4 and torch.equal(got["map"], torch.arange(5.0)) and got["stats"] == state()["stats"]
    assert torch.equal(torch.rand(3), expected[0]) and np.array_equal(np.random.rand(3), expected[1])
    assert np.array_equal(np.random.randn(2), expected[2])
    assert sorted(p.name for p in (tmp_path / CHECKPOINT.parent).iterdir()) == [CHECKPOINT.name]


def test_the_file_is_plain_data_with_its_format_version(tmp_path):
    save_checkpoint(tmp_path, state(), "config: text", SOURCE)
    payload = torch.load(tmp_path / CHECKPOINT, weights_only=True)
    assert payload["format_version"] == FORMAT_VERSION and payload["config"] == "config: text"
    assert payload["input"] == SOURCE
    assert payload["state"]["pair"] == [2, 3]


def test_a_checkpoint_of_another_format_version_is_refused(tmp_path):
    save_checkpoint(tmp_path, state(), "", SOURCE)
    payload = torch.load(tmp_path / CHECKPOINT, weights_only=True)
    payload["format_version"] = FORMAT_VERSION + 1
    torch.save(payload, tmp_path / CHECKPOINT)
    with pytest.raises(InputError, match=f"checkpoint format {FORMAT_VERSION + 1}, this version of d2gslam reads "
                                         f"format {FORMAT_VERSION}"):
        load_checkpoint(tmp_path, "", SOURCE)


class PickledState:
    """Stands for the pickled run state that checkpoints held before format 1."""


def test_a_pickled_object_is_not_loaded(tmp_path):
    """A file holding an object is refused, not unpickled."""
    (tmp_path / CHECKPOINT).parent.mkdir()
    torch.save({"object": PickledState()}, tmp_path / CHECKPOINT)
    with pytest.raises(InputError, match="unreadable checkpoint"):
        load_checkpoint(tmp_path, "", SOURCE)


def test_a_checkpoint_of_another_config_names_the_key(tmp_path):
    save_checkpoint(tmp_path, state(), dump_config(load_config(None)), SOURCE)
    other = dump_config(load_config(None, ["mapping.iterations=7"]))
    with pytest.raises(InputError, match="mapping.iterations differs"):
        load_checkpoint(tmp_path, other, SOURCE)


def test_a_damaged_checkpoint_is_named(tmp_path):
    (tmp_path / CHECKPOINT).parent.mkdir()
    (tmp_path / CHECKPOINT).write_bytes(b"not a checkpoint")
    with pytest.raises(InputError, match="unreadable checkpoint"):
        load_checkpoint(tmp_path, "", SOURCE)


def test_a_checkpoint_of_another_input_is_refused(tmp_path):
    save_checkpoint(tmp_path, state(), "", SOURCE)
    with pytest.raises(InputError, match="written for the input /data/seq, not /data/other; resume with --data "
                                         "/data/seq"):
        load_checkpoint(tmp_path, "", {"data": "/data/other", "fingerprint": "ab12"})
    with pytest.raises(InputError, match="the frames of /data/seq changed since this checkpoint"):
        load_checkpoint(tmp_path, "", {"data": "/data/seq", "fingerprint": "cd34"})
