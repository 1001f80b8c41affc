"""The suite's own shape: every test lives in the tree that mirrors the packages.

pytest imports the suite as the package ``tests`` (``--import-mode=importlib``), so a
folder without ``__init__.py`` would import its files under bare names, and a file left
in ``tests/`` itself would belong to no package's folder (docs/development.md, "Where a
test goes")."""

from __future__ import annotations

from pathlib import Path

TESTS = Path(__file__).resolve().parents[1]


def test_no_test_file_sits_in_the_top_folder() -> None:
    flat = sorted(p.name for p in TESTS.glob("test_*.py"))
    assert flat == [], f"move these into the folder of what they test: {flat}"


def test_every_folder_with_tests_is_a_package() -> None:
    folders = {p.parent for p in TESTS.rglob("test_*.py")}
    bare = sorted(str(f.relative_to(TESTS)) for f in folders if not (f / "__init__.py").exists())
    assert bare == [], f"these folders need an __init__.py: {bare}"


def test_the_folder_table_names_every_folder_with_tests() -> None:
    table = (TESTS.parent / "docs" / "development.md").read_text()
    folders = {p.parent.relative_to(TESTS.parent) for p in TESTS.rglob("test_*.py")}
    named = {f for f in folders if f"`{f}/`" in table}
    # a subfolder of a named one (host/studies/faults) is its parent's
    missing = sorted(str(f) for f in folders - named if not any(p in named for p in f.parents))
    assert missing == [], f"docs/development.md's 'Where a test goes' lacks: {missing}"
