"""Rules of the code base that a reviewer would otherwise have to check by hand."""

from __future__ import annotations

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "pipeline"
#: the devkit baseline of the benchmarks is, on purpose, the way people write it today
DEVKIT_ALLOWED = {"nusc.py", "bench/baseline.py"}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def test_nuscenes_devkit_is_imported_in_one_module_only():
    offenders = [str(p.relative_to(PKG)) for p in PKG.rglob("*.py")
                 if str(p.relative_to(PKG)) not in DEVKIT_ALLOWED
                 and any(n == "nuscenes" or n.startswith("nuscenes.") for n in _imports(p))]
    assert offenders == []


def test_synthetic_world_does_not_use_the_pipeline_geometry():
    offenders = [p.name for p in (PKG / "synthetic").glob("*.py")
                 if any(n.startswith("pipeline.geometry") or n.startswith("pipeline.stages") for n in _imports(p))]
    assert offenders == []


def test_no_pickle_in_the_package():
    offenders = [str(p.relative_to(PKG)) for p in PKG.rglob("*.py")
                 if {"pickle", "cPickle", "dill", "cloudpickle"} & _imports(p)]
    assert offenders == []
    for p in PKG.rglob("*.py"):
        assert "allow_pickle=True" not in p.read_text(), p
