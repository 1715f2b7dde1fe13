"""Packaging and CI wiring: every package is installed, CI runs the README's test command."""

import re
from pathlib import Path

import tomllib

REPO = Path(__file__).resolve().parents[1]


def test_every_package_directory_is_listed():
    config = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(config["packages"])
    found = {".".join(p.parent.relative_to(REPO).parts) for p in (REPO / "d2gslam_warp").rglob("__init__.py")}
    found |= {"d2gslam_warp.kernels." + ".".join(p.parent.relative_to(REPO / "kernels").parts)
              for p in (REPO / "kernels").rglob("__init__.py") if p.parent != REPO / "kernels"}
    found.add("d2gslam_warp.kernels")
    assert found == listed


def test_ci_runs_the_readme_test_command():
    readme = (REPO / "README.md").read_text()
    blocks = re.findall(r"```bash\n(.*?)\n```", readme, flags=re.S)
    test_command = next(b for b in blocks if "pytest" in b)
    ci = (REPO / ".ci" / "run").read_text().splitlines()
    assert test_command.strip() in [line.strip() for line in ci]


def test_console_script_declared():
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    assert project["scripts"]["d2gslam"] == "d2gslam_warp.cli:main"
