"""The package's shape stays what docs/ARCHITECTURE.md draws: short functions, imports that point one way.

- no function or method in ``navscore_ros/`` is longer than 80 lines (a longer one is a sequence of named
  steps waiting to be written);
- ``core/`` never imports ``ros/`` or ``cli/``, ``wire/`` and ``foundation/`` import neither, and nothing
  outside ``ros/`` imports rclpy at module level (the CLI and the core run without ROS).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "navscore_ros"
MAX_LINES = 80


def _modules() -> list[tuple[Path, ast.Module]]:
    return [(p, ast.parse(p.read_text(), str(p))) for p in sorted(PACKAGE.rglob("*.py"))]


def _imports(tree: ast.Module, top_level_only: bool = False) -> set[str]:
    nodes = tree.body if top_level_only else ast.walk(tree)
    names = set()
    for node in nodes:
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
    return names


def test_no_function_is_longer_than_80_lines():
    long = [f"{p.relative_to(PACKAGE.parent)}:{n.lineno} {n.name} ({n.end_lineno - n.lineno + 1} lines)"
            for p, tree in _modules() for n in ast.walk(tree)
            if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef) and n.end_lineno - n.lineno + 1 > MAX_LINES]
    assert not long, "functions over 80 lines:\n" + "\n".join(long)


@pytest.mark.parametrize("room, forbidden", [
    ("core", ("navscore_ros.ros", "navscore_ros.cli")),
    ("wire", ("navscore_ros.ros", "navscore_ros.cli", "rclpy")),
    ("foundation", ("navscore_ros.core", "navscore_ros.ros", "navscore_ros.cli", "rclpy", "torch")),
])
def test_imports_point_one_way(room, forbidden):
    wrong = [f"{p.relative_to(PACKAGE.parent)}: {name}" for p, tree in _modules() if p.is_relative_to(PACKAGE / room)
             for name in sorted(_imports(tree, top_level_only=room == "foundation"))
             if any(name == f or name.startswith(f + ".") for f in forbidden)]
    assert not wrong, f"{room}/ imports what sits above it:\n" + "\n".join(wrong)


def test_rclpy_is_imported_only_under_ros():
    wrong = [str(p.relative_to(PACKAGE.parent)) for p, tree in _modules()
             if not p.is_relative_to(PACKAGE / "ros") and any(n.split(".")[0] == "rclpy" for n in _imports(tree, True))]
    assert not wrong, "rclpy imported outside ros/: " + ", ".join(wrong)
