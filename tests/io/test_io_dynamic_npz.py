"""OUT/map/dynamic.npz: round trip and one-line errors for bad files."""

import numpy as np
import pytest
import torch

from d2gslam_warp.errors import InputError
from d2gslam_warp.io.dynamic_npz import read_dynamic_npz, write_dynamic_npz
from d2gslam_warp.render import DYNAMIC_SHAPES, DynamicGaussians


def random_set(m: int) -> DynamicGaussians:
    g = torch.Generator().manual_seed(0)
    return DynamicGaussians(**{f: torch.randn((m, *tail), generator=g) for f, tail in DYNAMIC_SHAPES.items()})


def test_round_trip_keeps_every_value(tmp_path):
    g = random_set(7)
    write_dynamic_npz(tmp_path / "dynamic.npz", g, 1305031102.175304)
    back, origin = read_dynamic_npz(tmp_path / "dynamic.npz")
    assert origin == 1305031102.175304
    for f in DYNAMIC_SHAPES:
        assert torch.equal(getattr(back, f), getattr(g, f)), f
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dynamic.npz"]


def test_birth_times_round_trip_and_files_without_them_draw_always(tmp_path):
    births = torch.tensor([-float("inf"), 0.0, 0.5, 1.25, -float("inf"), 2.0, 3.0])
    write_dynamic_npz(tmp_path / "b.npz", DynamicGaussians(**vars(random_set(7)) | {"births": births}), 0.0)
    assert torch.equal(read_dynamic_npz(tmp_path / "b.npz")[0].births, births)
    write_dynamic_npz(tmp_path / "none.npz", random_set(7), 0.0)
    assert read_dynamic_npz(tmp_path / "none.npz")[0].births is None
    with np.load(tmp_path / "b.npz") as data:
        arrays = dict(data)
    arrays["births"] = np.zeros(6, np.float32)
    np.savez(tmp_path / "short.npz", **arrays)
    with pytest.raises(InputError, match="short.npz: births has shape"):
        read_dynamic_npz(tmp_path / "short.npz")


def test_empty_map_round_trips(tmp_path):
    write_dynamic_npz(tmp_path / "d.npz", random_set(0), 0.0)
    assert len(read_dynamic_npz(tmp_path / "d.npz")[0]) == 0


def test_bad_files_name_the_problem(tmp_path):
    (tmp_path / "junk.npz").write_text("not a zip")
    with pytest.raises(InputError, match="junk.npz"):
        read_dynamic_npz(tmp_path / "junk.npz")
    arrays = {f: np.zeros((3, *tail), np.float32) for f, tail in DYNAMIC_SHAPES.items()}
    np.savez(tmp_path / "missing.npz", **arrays)
    with pytest.raises(InputError, match="time_origin"):
        read_dynamic_npz(tmp_path / "missing.npz")
    arrays["colors"] = np.zeros((3, 4), np.float32)
    np.savez(tmp_path / "shape.npz", time_origin=0.0, **arrays)
    with pytest.raises(InputError, match="colors"):
        read_dynamic_npz(tmp_path / "shape.npz")


def test_the_file_holds_only_finite_values_and_non_finite_gaussians_are_left_out(tmp_path):
    g = random_set(5)
    g.means[1, 2] = float("nan")
    g.colors[3, 0] = float("inf")
    births = torch.tensor([-float("inf"), 0.0, 0.5, 1.0, 2.0])
    dropped = write_dynamic_npz(tmp_path / "d.npz", DynamicGaussians(**vars(g) | {"births": births}), 10.0)
    assert dropped == 2
    with np.load(tmp_path / "d.npz") as data:
        assert all(np.isfinite(data[k]).all() for k in data.files)
    back, _ = read_dynamic_npz(tmp_path / "d.npz")
    assert torch.equal(back.means, g.means[[0, 2, 4]]) and torch.equal(back.births, births[[0, 2, 4]])


def test_a_truncated_or_non_finite_file_is_named(tmp_path):
    write_dynamic_npz(tmp_path / "d.npz", random_set(50), 0.0)
    whole = (tmp_path / "d.npz").read_bytes()
    for cut in (len(whole) // 3, len(whole) - 30):
        (tmp_path / "cut.npz").write_bytes(whole[:cut])
        with pytest.raises(InputError, match="cut.npz: not a readable .npz file"):
            read_dynamic_npz(tmp_path / "cut.npz")
    arrays = {f: np.zeros((3, *tail), np.float32) for f, tail in DYNAMIC_SHAPES.items()}
    arrays["opacity_logits"][1] = np.nan
    np.savez(tmp_path / "nan.npz", time_origin=0.0, **arrays)
    with pytest.raises(InputError, match="nan.npz: opacity_logits holds non-finite values"):
        read_dynamic_npz(tmp_path / "nan.npz")
    arrays["opacity_logits"][1] = 0.0
    np.savez(tmp_path / "origin.npz", time_origin=np.inf, **arrays)
    with pytest.raises(InputError, match="origin.npz: time_origin must be one finite number"):
        read_dynamic_npz(tmp_path / "origin.npz")
