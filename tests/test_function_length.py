"""No function in host/ or sim_bridge/ is over 80 lines, but the few numba-compiled hot loops
named below, each with its reason (and a comment at the function saying it)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import host
import sim_bridge

MAX_LINES = 80
"""A function's length: ``def`` line to last line, as :mod:`ast` counts it."""

ALLOWED: dict[str, str] = {
    "host/bench/kernel_loop.py:run_ticks": "the kernel engine's hot loop, compiled by numba",
    "sim_bridge/integrator.py:advance": "the plant's innermost loop, compiled by numba",
    "sim_bridge/chambers.py:derivatives": "dy/dt at every Runge-Kutta stage, compiled by numba",
}
"""Functions left whole on purpose: ``path:name`` -> why."""

PACKAGES = (host, sim_bridge)


def _root(package: object) -> Path:
    return Path(package.__file__).parent  # type: ignore[attr-defined]


def _functions() -> list[tuple[str, int, int]]:
    """``(path:name, lines, line)`` of every function and method of the packages."""
    found = []
    for package in PACKAGES:
        root = _root(package)
        for path in sorted(root.rglob("*.py")):
            tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
            rel = path.relative_to(root.parent).as_posix()
            for node in ast.walk(tree):
                if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                    assert node.end_lineno is not None
                    length = node.end_lineno - node.lineno + 1
                    found.append((f"{rel}:{node.name}", length, node.lineno))
    return found


FUNCTIONS = _functions()


def test_the_walk_sees_the_packages() -> None:
    names = {name for name, _, _ in FUNCTIONS}
    assert "host/cli.py:main" in names and "sim_bridge/plant.py:hold" in names
    assert len(FUNCTIONS) > 1000


def test_no_function_over_80_lines_outside_the_allowlist() -> None:
    long = [
        f"{name} (line {line}): {length} lines"
        for name, length, line in FUNCTIONS
        if length > MAX_LINES and name not in ALLOWED
    ]
    assert not long, f"functions over {MAX_LINES} lines (split them):\n" + "\n".join(long)


@pytest.mark.parametrize("entry", sorted(ALLOWED))
def test_every_allowed_entry_is_still_long_and_says_why(entry: str) -> None:
    lengths = [length for name, length, _ in FUNCTIONS if name == entry]
    assert lengths, f"{entry} is gone: drop it from the allowlist"
    assert max(lengths) > MAX_LINES, f"{entry} is short now: drop it from the allowlist"
    assert ALLOWED[entry].strip()
    path, name = entry.split(":")
    source = (_root(host).parent / path).read_text(encoding="utf-8").splitlines()
    line = next(n for _, _, n in (f for f in FUNCTIONS if f[0] == entry))
    comment = "\n".join(source[max(0, line - 5) : line - 1])
    assert "Kept whole" in comment, f"{entry}: no comment at the function saying why"
