"""Guards on the shape of the plumbing: short functions in the engine and I/O, and no upward imports."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "mono2stereo_conv"
PLUMBING = ["engine.py", "converter.py", "manifest.py", "planner.py", *sorted(p.name for p in (PACKAGE / "io").glob("*.py"))]
MAX_LINES = 60


def _functions(path: Path):
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            yield node.name, node.end_lineno - node.lineno + 1


@pytest.mark.parametrize("name", PLUMBING)
def test_no_long_function_in_the_plumbing(name):
    path = PACKAGE / name if (PACKAGE / name).exists() else PACKAGE / "io" / name
    long = [(f, n) for f, n in _functions(path) if n > MAX_LINES]
    assert not long, f"{path.name}: functions over {MAX_LINES} lines: {long}"


def test_only_the_cli_package_imports_the_cli():
    offenders = []
    for path in PACKAGE.rglob("*.py"):
        if "cli" in path.relative_to(PACKAGE).parts[:1]:
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.module and (
                    node.module.endswith(".cli") or ".cli." in f".{node.module}." or node.module == "cli"):
                offenders.append(f"{path.relative_to(PACKAGE)}: from {'.' * node.level}{node.module}")
    assert not offenders, offenders


def test_no_private_name_is_imported_across_modules():
    """A leading underscore means "this module only": no ``from .x import _name`` inside the package."""
    offenders = []
    for path in PACKAGE.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and (node.level or (node.module or "").startswith("mono2stereo_conv")):
                offenders += [f"{path.relative_to(PACKAGE)}: {'.' * node.level}{node.module} import {alias.name}"
                              for alias in node.names if alias.name.startswith("_") and not alias.name.startswith("__")]
    assert not offenders, offenders
