"""Shared fixtures: the real TUM clip in ../shared (skipped when absent) and tiny hand-made folders."""

import importlib.util
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
TUM_CLIP = SHARED / "data" / "tum_fr1_xyz_37"

DEVICES = [pytest.param("cpu", id="cpu"), pytest.param("cuda:0", id="cuda", marks=pytest.mark.cuda)]
"""Parametrise a test over these to run it on CPU and, where a GPU exists, on CUDA."""


def load_app(name: str):
    """Import ``apps/<name>.py`` (not a package) as a module."""
    spec = importlib.util.spec_from_file_location(name, REPO / "apps" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def pytest_collection_modifyitems(config, items):
    """Skip tests marked ``cuda`` with a reason when torch sees no CUDA device."""
    if torch.cuda.is_available():
        return
    skip = pytest.mark.skip(reason="needs a CUDA device (torch.cuda.is_available() is False)")
    for item in items:
        if "cuda" in item.keywords:
            item.add_marker(skip)


@pytest.fixture
def open3d():
    """The open3d module, or a skip whose reason says why it cannot be imported: not installed, or
    its native library missing a system library (libusb), which ``pytest.importorskip`` does not
    catch (an OSError)."""
    from d2gslam_warp.errors import InputError
    from d2gslam_warp.open3d_loader import import_open3d

    try:
        return import_open3d()
    except InputError as exc:
        pytest.skip(str(exc))


@pytest.fixture(scope="session")
def static_synthetic(tmp_path_factory) -> Path:
    """A 64x48, 60-frame (2 s) synthetic sequence with the movers switched off (exact depth, known poses)."""
    from d2gslam_warp.data.synthetic import generate_synthetic

    return generate_synthetic(tmp_path_factory.mktemp("static") / "seq", width=64, height=48, frames=60, seed=1,
                              progress=False, movers=False)


@pytest.fixture(scope="session")
def mover_synthetic(tmp_path_factory) -> Path:
    """The same room and camera path as ``static_synthetic`` with the moving objects and their masks."""
    from d2gslam_warp.data.synthetic import generate_synthetic

    return generate_synthetic(tmp_path_factory.mktemp("movers") / "seq", width=64, height=48, frames=60, seed=1,
                              progress=False, movers=True)


@pytest.fixture
def tum_clip() -> Path:
    """The first 37 frames of TUM fr1/xyz, or a skip when ../shared/data is not there."""
    if not (TUM_CLIP / "rgb.txt").is_file():
        pytest.skip(f"real TUM clip not found at {TUM_CLIP} (../shared/data is absent)")
    return TUM_CLIP


@pytest.fixture
def make_tum_folder(tmp_path):
    """Factory writing a small TUM-layout folder with known content, independent of the generator.

    Frame k has rgb value (10k, 20, 30) everywhere, depth (1 + 0.1 k) m, and the camera at
    x = 0.01 k with identity rotation; rgb at t = 1 + k/30, depth 5 ms later.
    """

    def make(name: str = "seq", frames: int = 4, size: tuple[int, int] = (64, 48), intrinsics: bool = True,
             groundtruth: bool = True) -> Path:
        folder = tmp_path / name
        (folder / "rgb").mkdir(parents=True)
        (folder / "depth").mkdir()
        w, h = size
        rgb_lines, depth_lines, gt_lines = ["# rgb"], ["# depth"], ["# gt"]
        for k in range(frames):
            t = 1.0 + k / 30.0
            rgb = np.zeros((h, w, 3), np.uint8)
            rgb[:] = (10 * k, 20, 30)
            cv2.imwrite(str(folder / "rgb" / f"{t:.6f}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
            depth = np.full((h, w), round((1.0 + 0.1 * k) * 5000), np.uint16)
            cv2.imwrite(str(folder / "depth" / f"{t + 0.005:.6f}.png"), depth)
            rgb_lines.append(f"{t:.6f} rgb/{t:.6f}.png")
            depth_lines.append(f"{t + 0.005:.6f} depth/{t + 0.005:.6f}.png")
        for k in range(frames * 4):
            t = 1.0 + k / 120.0
            gt_lines.append(f"{t:.6f} {0.0025 * k:.6f} 0 0 0 0 0 1")
        (folder / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
        (folder / "depth.txt").write_text("\n".join(depth_lines) + "\n")
        if groundtruth:
            (folder / "groundtruth.txt").write_text("\n".join(gt_lines) + "\n")
        if intrinsics:
            (folder / "intrinsics.json").write_text(json.dumps(
                {"fx": 50.0, "fy": 50.0, "cx": (w - 1) / 2, "cy": (h - 1) / 2, "width": w, "height": h}))
        return folder

    return make
