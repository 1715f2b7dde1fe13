"""Checkpoint files: round trip with the random states, atomic replacement, config mismatch named."""

import numpy as np
import pytest
import torch

from d2gslam_warp.config import dump_config, load_config
from d2gslam_warp.errors import InputError
from d2gslam_warp.io.checkpoint import CHECKPOINT, RunState, load_checkpoint, save_checkpoint


def state(config_yaml: str) -> RunState:
    return RunState({"map": torch.arange(5.0)}, ["report"], {"recent": np.zeros((2, 3), bool)}, [], 4, config_yaml)


def test_round_trip_restores_the_state_and_the_random_streams(tmp_path):
    text = dump_config(load_config(None))
    torch.manual_seed(3)
    np.random.seed(3)
    save_checkpoint(tmp_path, state(text))
    expected = (torch.rand(3), np.random.rand(3))
    torch.rand(10), np.random.rand(10)
    got = load_checkpoint(tmp_path, text)
    assert got.next_frame == 4 and torch.equal(got.slam["map"], torch.arange(5.0))
    assert torch.equal(torch.rand(3), expected[0]) and np.array_equal(np.random.rand(3), expected[1])
    assert sorted(p.name for p in (tmp_path / CHECKPOINT.parent).iterdir()) == [CHECKPOINT.name]


def test_a_checkpoint_of_another_config_names_the_key(tmp_path):
    save_checkpoint(tmp_path, state(dump_config(load_config(None))))
    other = dump_config(load_config(None, ["mapping.iterations=7"]))
    with pytest.raises(InputError, match="mapping.iterations differs"):
        load_checkpoint(tmp_path, other)


def test_a_damaged_checkpoint_is_named(tmp_path):
    (tmp_path / CHECKPOINT).parent.mkdir()
    (tmp_path / CHECKPOINT).write_bytes(b"not a checkpoint")
    with pytest.raises(InputError, match="unreadable checkpoint"):
        load_checkpoint(tmp_path, "")
