"""The package's structure: a thin pipeline, stages whose state nobody else reads, one-way layering."""

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SOURCES = sorted(p for folder in ("d2gslam_warp", "kernels", "apps", "tests") for p in (REPO / folder).rglob("*.py"))
LOWER_LAYERS = ("data", "geometry", "gaussians", "render", "separation", "mapping", "tracking", "io")
"""Packages below evaluation: they may not import ``d2gslam_warp.eval``."""


def classes_of(tree: ast.Module) -> set[str]:
    return {node.name for node in ast.walk(tree) if isinstance(node, ast.ClassDef)}


def test_the_pipeline_module_is_only_the_sequence():
    lines = (REPO / "d2gslam_warp" / "pipeline.py").read_text().splitlines()
    assert len(lines) < 150, len(lines)


def test_no_code_reads_the_private_attributes_of_another_object():
    """``x._name`` only where ``x`` is ``self``, ``cls`` or a class of the same module: the stages'
    state (``self._...``) is theirs, and everything else reads it through their methods or the
    pipeline's view."""
    found = []
    for path in SOURCES:
        tree = ast.parse(path.read_text())
        own = classes_of(tree) | {"self", "cls"}
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__"):
                if not (isinstance(node.value, ast.Name) and node.value.id in own):
                    found.append(f"{path.relative_to(REPO)}:{node.lineno}: {ast.unparse(node)}")
    assert not found, "\n".join(found)


@pytest.mark.parametrize("module, name", [
    ("d2gslam_warp.separation.stage", "SeparationStage"), ("d2gslam_warp.tracking.stage", "TrackingStage"),
    ("d2gslam_warp.mapping.static_stage", "StaticMappingStage"),
    ("d2gslam_warp.mapping.dynamic_stage", "DynamicMappingStage"),
    ("d2gslam_warp.tracking.dba_stage", "BundleAdjustmentStage")])
def test_every_stage_keeps_its_state_private_and_saves_it(module, name):
    """A stage's attributes are all private (set as ``self._x``) and it has ``state_dict`` and
    ``load_state_dict``."""
    import importlib

    cls = getattr(importlib.import_module(module), name)
    assert callable(cls.state_dict) and callable(cls.load_state_dict)
    tree = ast.parse(Path(importlib.import_module(module).__file__).read_text())
    init = next(n for n in ast.walk(tree) if isinstance(n, ast.ClassDef) and n.name == name)
    assigned = [t.attr for n in ast.walk(init) if isinstance(n, (ast.Assign, ast.AnnAssign))
                for t in (n.targets if isinstance(n, ast.Assign) else [n.target])
                if isinstance(t, ast.Attribute) and isinstance(t.value, ast.Name) and t.value.id == "self"]
    assert assigned and all(a.startswith("_") for a in assigned), assigned


def test_lower_layers_do_not_import_evaluation():
    found = []
    for layer in LOWER_LAYERS:
        for path in (REPO / "d2gslam_warp" / layer).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("d2gslam_warp.eval"):
                    found.append(f"{path.relative_to(REPO)}:{node.lineno}: {node.module}")
    assert not found, "\n".join(found)
