"""open3d that cannot load (a machine without libusb): one line naming what to install, from the
command and from the loader, and a skip with that reason in the test suite."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from d2gslam_warp.errors import InputError
from d2gslam_warp.open3d_loader import import_open3d

REPO = Path(__file__).resolve().parents[1]
NO_LIBUSB = "libusb-1.0.so.0: cannot open shared object file: No such file or directory"


@pytest.fixture
def broken_open3d(tmp_path, monkeypatch) -> Path:
    """A folder holding an ``open3d`` package whose import fails as open3d's does without libusb;
    put first on ``sys.path`` (and returned, for subprocesses' PYTHONPATH)."""
    package = tmp_path / "site" / "open3d"
    package.mkdir(parents=True)
    (package / "__init__.py").write_text(f"raise OSError({NO_LIBUSB!r})\n")
    monkeypatch.syspath_prepend(str(package.parent))
    monkeypatch.delitem(sys.modules, "open3d", raising=False)
    return package.parent


def with_path(folder: Path) -> dict:
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(folder), str(REPO)])}


def test_the_loader_names_the_library_and_the_package(broken_open3d):
    with pytest.raises(InputError, match="open3d is installed but cannot load: libusb-1.0.so.0.*apt-get install -y "
                                         "libusb-1.0-0"):
        import_open3d()


def test_a_missing_package_is_named(monkeypatch):
    monkeypatch.setitem(sys.modules, "open3d", None)  # import open3d raises ImportError
    with pytest.raises(InputError, match="open3d is not installed.*pip install open3d"):
        import_open3d()


def test_mesh_fails_at_once_with_one_line(broken_open3d, tmp_path):
    result = subprocess.run([sys.executable, "-m", "d2gslam_warp.cli", "mesh", "--run", tmp_path / "run"],
                            capture_output=True, text=True, env=with_path(broken_open3d), timeout=120)
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [f"d2gslam: error: open3d is installed but cannot load: {NO_LIBUSB} "
                                                  "(on Debian/Ubuntu: apt-get install -y libusb-1.0-0)"]


def test_open3d_tests_skip_with_the_reason(broken_open3d):
    """The README's test command on such a machine: the open3d tests are skipped, saying why."""
    result = subprocess.run([sys.executable, "-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider",
                             "tests/io/test_io_ply.py", "-k", "open3d"], cwd=REPO, capture_output=True, text=True,
                            env=with_path(broken_open3d), timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "1 skipped" in result.stdout and "libusb-1.0-0" in result.stdout
