"""3DGS PLY files: round trip, the documented header, readable by open3d, malformed files named."""

import numpy as np
import pytest
import torch

from d2gslam_warp.errors import InputError
from d2gslam_warp.io.ply import PROPERTIES, SH_C0, read_gaussians_ply, write_gaussians_ply


def _gaussians(n: int = 50) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    return {
        "means": rng.normal(size=(n, 3)).astype(np.float32),
        "log_scales": rng.normal(-3, 0.5, size=(n, 3)).astype(np.float32),
        "quats": rng.normal(size=(n, 4)).astype(np.float32),
        "opacity_logits": rng.normal(size=n).astype(np.float32),
        "colors": rng.uniform(size=(n, 3)).astype(np.float32),
    }


def _header_lines(path) -> list[str]:
    data = path.read_bytes()
    return data[: data.index(b"end_header\n")].decode("ascii").splitlines()


def test_round_trip_numpy_and_torch(tmp_path):
    g = _gaussians()
    for name, values in [("np.ply", g), ("torch.ply", {k: torch.from_numpy(v) for k, v in g.items()})]:
        write_gaussians_ply(tmp_path / name, **values)
        back = read_gaussians_ply(tmp_path / name)
        assert back.keys() == g.keys()
        for key, value in g.items():
            assert back[key].dtype == np.float32 and back[key].shape == value.shape
            np.testing.assert_allclose(back[key], value, rtol=0, atol=1e-6 if key == "colors" else 0)


def test_header_and_body_layout(tmp_path):
    g = _gaussians(7)
    path = tmp_path / "g.ply"
    write_gaussians_ply(path, **g)
    lines = _header_lines(path)
    assert lines[:3] == ["ply", "format binary_little_endian 1.0", "element vertex 7"]
    assert [line.split() for line in lines[3:]] == [["property", "float", name] for name in PROPERTIES]
    assert list(PROPERTIES) == ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2", "opacity",
                                "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    body = np.frombuffer(path.read_bytes()[-7 * 17 * 4:], dtype="<f4").reshape(7, 17)
    np.testing.assert_array_equal(body[:, :3], g["means"])
    np.testing.assert_array_equal(body[:, 3:6], 0)
    np.testing.assert_allclose(body[:, 6:9], (g["colors"] - 0.5) / SH_C0, rtol=1e-6)
    np.testing.assert_array_equal(body[:, 9], g["opacity_logits"])
    np.testing.assert_array_equal(body[:, 13:], g["quats"])


def test_open3d_reads_positions(tmp_path, open3d):
    o3d = open3d
    g = _gaussians(123)
    path = tmp_path / "cloud.ply"
    write_gaussians_ply(path, **g)
    cloud = o3d.io.read_point_cloud(str(path))
    assert len(cloud.points) == 123
    np.testing.assert_allclose(np.asarray(cloud.points), g["means"], atol=1e-6)


def test_write_replaces_atomically_and_checks_shapes(tmp_path):
    path = tmp_path / "g.ply"
    write_gaussians_ply(path, **_gaussians(5))
    write_gaussians_ply(path, **_gaussians(3))
    assert len(read_gaussians_ply(path)["means"]) == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g.ply"]
    bad = _gaussians(4)
    bad["quats"] = bad["quats"][:, :3]
    with pytest.raises(ValueError, match="quats"):
        write_gaussians_ply(path, **bad)


def test_reads_extra_properties_and_double_type(tmp_path):
    names = [*PROPERTIES, "f_rest_0"]
    types = ["double" if name == "x" else "float" for name in names]
    header = ["ply", "format binary_little_endian 1.0", "comment from elsewhere", "element vertex 2",
              *[f"property {t} {name}" for t, name in zip(types, names)], "end_header"]
    rows = np.zeros(2, dtype=[(name, "<f8" if t == "double" else "<f4") for t, name in zip(types, names)])
    rows["x"] = [1.5, -2.0]
    rows["rot_0"] = 1.0
    path = tmp_path / "other.ply"
    path.write_bytes(("\n".join(header) + "\n").encode() + rows.tobytes())
    g = read_gaussians_ply(path)
    np.testing.assert_array_equal(g["means"][:, 0], [1.5, -2.0])
    np.testing.assert_array_equal(g["quats"], [[1, 0, 0, 0], [1, 0, 0, 0]])
    np.testing.assert_allclose(g["colors"], 0.5)


def _valid_file(tmp_path) -> bytes:
    path = tmp_path / "valid.ply"
    write_gaussians_ply(path, **_gaussians(4))
    return path.read_bytes()


@pytest.mark.parametrize("edit, message", [
    (lambda d: d[:-5], "body has"),
    (lambda d: d + b"\0\0\0\0", "body has"),
    (lambda d: b"PLY" + d[3:], "not a PLY file"),
    (lambda d: d.replace(b"binary_little_endian", b"ascii"), "unsupported PLY format"),
    (lambda d: d.replace(b"property float opacity\n", b""), "lacks properties opacity"),
    (lambda d: d.replace(b"property float rot_3\n", b"property float rot_2\n"), "bad PLY vertex properties"),
    (lambda d: d.replace(b"end_header\n", b"element face 1\nproperty list uchar int vertex_indices\nend_header\n"),
     "unsupported PLY header line"),
    (lambda d: d.replace(b"element vertex 4", b"element vertex four"), "bad vertex count"),
    (lambda d: d.split(b"end_header")[0], "no end_header"),
    (lambda d: b"", "not a PLY file"),
])
def test_malformed_files_raise_input_error_naming_them(tmp_path, edit, message):
    path = tmp_path / "broken.ply"
    path.write_bytes(edit(_valid_file(tmp_path)))
    with pytest.raises(InputError, match=f"broken.ply: .*{message}"):
        read_gaussians_ply(path)


def test_missing_file_is_input_error(tmp_path):
    with pytest.raises(InputError, match="absent.ply"):
        read_gaussians_ply(tmp_path / "absent.ply")


def test_non_finite_gaussians_are_left_out_and_a_non_finite_file_is_refused(tmp_path):
    g = _gaussians(6)
    g["log_scales"][2, 1] = np.inf
    g["quats"][4, 0] = np.nan
    assert write_gaussians_ply(tmp_path / "g.ply", **g) == 2
    back = read_gaussians_ply(tmp_path / "g.ply")
    np.testing.assert_array_equal(back["means"], g["means"][[0, 1, 3, 5]])
    data = bytearray((tmp_path / "g.ply").read_bytes())
    body = data.index(b"end_header\n") + len(b"end_header\n")
    at = body + 4 * PROPERTIES.index("opacity")  # the first vertex's opacity
    data[at:at + 4] = np.float32(np.nan).tobytes()
    (tmp_path / "nan.ply").write_bytes(bytes(data))
    with pytest.raises(InputError, match="nan.ply: PLY property opacity holds non-finite values"):
        read_gaussians_ply(tmp_path / "nan.ply")
