"""Size limits of issue 14: small units, so each idea has one home (docs/architecture.md).

Inside ``ddpp_opt/``: no module over 600 lines, no class over 250, no function over 100.
(The ruff C901 complexity limit of 12 is enforced by ``ruff check``: ``[tool.ruff.lint.mccabe]``
in pyproject.toml.)
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "ddpp_opt"
MAX_MODULE, MAX_CLASS, MAX_FUNCTION = 600, 250, 100
MODULES = sorted(PACKAGE.rglob("*.py"))


def _units(path: Path) -> list[tuple[str, int, int]]:
    """``(name, lines, limit)`` of every class and function of a module."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            limit = MAX_CLASS if isinstance(node, ast.ClassDef) else MAX_FUNCTION
            out.append((node.name, node.end_lineno - node.lineno + 1, limit))  # type: ignore[operator]
    return out


def test_modules_are_found() -> None:
    assert len(MODULES) > 30 and PACKAGE / "place.py" in MODULES


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_module_sizes(path: Path) -> None:
    lines = len(path.read_text().splitlines())
    assert lines <= MAX_MODULE, f"{path.name}: {lines} lines > {MAX_MODULE}"
    too_long = [(name, n) for name, n, limit in _units(path) if n > limit]
    assert not too_long, f"{path.name}: units over their limit: {too_long}"


def test_the_check_would_fail(tmp_path: Path) -> None:
    """The measure counts what it should: a 101-line function and a 251-line class are
    reported, a 100-line function is not."""
    f = tmp_path / "m.py"
    f.write_text("def f():\n" + "    x = 1\n" * 100 + "def g():\n" + "    x = 1\n" * 99
                 + "class C:\n" + "    x = 1\n" * 250)
    over = [(name, n) for name, n, limit in _units(f) if n > limit]
    assert over == [("f", 101), ("C", 251)]
