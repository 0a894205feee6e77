"""docs/architecture.md against the tree: its module table names every module under
src/mbmarl/ and nothing else, and no import runs up the floors it states."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "src" / "mbmarl"
DOC = (ROOT / "docs" / "architecture.md").read_text()


def _modules() -> set[str]:
    return {p.relative_to(PKG).as_posix() for p in PKG.rglob("*.py")
            if p.name not in ("__init__.py", "__main__.py")}


def _floors() -> dict[str, int]:
    """``{folder: floor}`` from the doc's floor table (``| 2 | `settings/`, `core/` | ...``)."""
    out = {}
    for floor, folders in re.findall(r"^\| (\d+) \| ([^|]+) \|", DOC, re.M):
        for name in re.findall(r"`(\w+)/`", folders):
            out[name] = int(floor)
    return out


def test_the_module_table_is_the_tree():
    named = set(re.findall(r"^\| `([\w/]+\.py)` \|", DOC, re.M))
    assert named, "no module table in docs/architecture.md"
    tree = _modules()
    assert not tree - named, f"modules the doc does not name: {sorted(tree - named)}"
    assert not named - tree, f"names in the doc with no module: {sorted(named - tree)}"


def test_every_module_stands_in_a_role_folder_with_a_floor():
    floors = _floors()
    loose = sorted(m for m in _modules() if "/" not in m)
    assert not loose, f"modules outside a role folder: {loose}"
    assert {m.split("/")[0] for m in _modules()} == set(floors)


def _imports(path: Path):
    """Every ``mbmarl.<folder>`` a module imports, at the top or inside a function."""
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        for name in names:
            parts = name.split(".")
            if parts[0] == "mbmarl" and len(parts) > 1:
                yield parts[1]


def test_no_import_runs_up_a_floor():
    floors = _floors()
    up = []
    for path in PKG.rglob("*.py"):
        rel = path.relative_to(PKG).parts
        if len(rel) < 2:
            continue
        for folder in _imports(path):
            if folder in floors and floors[folder] > floors[rel[0]]:
                up.append(f"{'/'.join(rel)} -> {folder}/")
    assert not up, f"imports that run up a floor: {sorted(set(up))}"


@pytest.mark.parametrize("module", ["runtime.py", "bundle_files.py"])
def test_the_robot_runtime_imports_numpy_and_support_only(module):
    tree = ast.parse((PKG / "deploy" / module).read_text())
    ours = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    ours |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    package = {m for m in ours if m.startswith("mbmarl")}
    allowed = ("mbmarl.support.", "mbmarl.deploy.bundle_files")
    assert all(m.startswith(allowed) for m in package), package
    third = {m.split(".")[0] for m in ours} - {"mbmarl", "numpy", "__future__", "hashlib",
                                                "json", "pathlib", "io"}
    assert not third, third
