"""No function is over 80 lines in host/, sim_bridge/, firmware_model/, firmware_c/ (its
Python), dbc/, benchmarks/ or tests/helpers/, but the few numba-compiled hot loops named
below, each with its reason (and a comment at the function saying it).

The packages are walked where they are installed (the suite tests the installed package);
benchmarks/ and tests/helpers/, which are not installed, in this checkout.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import dbc
import firmware_c
import firmware_model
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

CHECKOUT = Path(__file__).resolve().parents[2]


def _package(package: object) -> tuple[Path, Path]:
    root = Path(package.__file__).parent  # type: ignore[attr-defined]
    return root, root.parent


FOLDERS: tuple[tuple[Path, Path], ...] = (
    *(_package(p) for p in (host, sim_bridge, firmware_model, firmware_c, dbc)),
    (CHECKOUT / "benchmarks", CHECKOUT),
    (CHECKOUT / "tests" / "helpers", CHECKOUT),
)
"""``(folder walked, what names are relative to)``."""


def _functions() -> list[tuple[str, int, int, Path]]:
    """``(path:name, lines, line, file)`` of every function and method in the folders."""
    found = []
    for root, base in FOLDERS:
        for path in sorted(root.rglob("*.py")):
            tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
            rel = path.relative_to(base).as_posix()
            for node in ast.walk(tree):
                if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                    assert node.end_lineno is not None
                    length = node.end_lineno - node.lineno + 1
                    found.append((f"{rel}:{node.name}", length, node.lineno, path))
    return found


FUNCTIONS = _functions()


def test_the_walk_sees_every_folder() -> None:
    names = {name for name, _, _, _ in FUNCTIONS}
    for name in (
        "host/commands/cli.py:main",
        "sim_bridge/plant.py:hold",
        "firmware_model/node.py:tick",
        "firmware_c/codegen.py:meas_sources",
        "dbc/e2e.py:period",
        "benchmarks/bench.py:main",
        "benchmarks/ilc_front.py:main",
        "tests/helpers/metrics_reference.py:decode",
    ):
        assert name in names, f"{name} not walked"
    assert len(FUNCTIONS) > 1500


def test_no_function_over_80_lines_outside_the_allowlist() -> None:
    long = [
        f"{name} (line {line}): {length} lines"
        for name, length, line, _ in FUNCTIONS
        if length > MAX_LINES and name not in ALLOWED
    ]
    assert not long, f"functions over {MAX_LINES} lines (split them):\n" + "\n".join(long)


@pytest.mark.parametrize("entry", sorted(ALLOWED))
def test_every_allowed_entry_is_still_long_and_says_why(entry: str) -> None:
    found = [(length, line, path) for name, length, line, path in FUNCTIONS if name == entry]
    assert found, f"{entry} is gone: drop it from the allowlist"
    assert max(length for length, _, _ in found) > MAX_LINES, (
        f"{entry} is short now: drop it from the allowlist"
    )
    assert ALLOWED[entry].strip()
    _, line, path = found[0]
    source = path.read_text(encoding="utf-8").splitlines()
    comment = "\n".join(source[max(0, line - 5) : line - 1])
    assert "Kept whole" in comment, f"{entry}: no comment at the function saying why"
