"""The README stays short and opens with its two commands; the documentation's copies of
generated facts stay equal to their source, and every page is reachable.

`.ci/run` runs the second line of the README's first code block verbatim, and
`mkdocs build --strict` there checks every link between the pages; these checks are
what the build cannot see.
"""

from __future__ import annotations

import re
from pathlib import Path

from firmware_model.params import PARAMS
from host.gains.units import format_physical, short_name

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
DOCS = ROOT / "docs"
COMMANDS = ["pip install . && pneubench run", "pip install '.[test]' && pytest -n auto"]
LINK = re.compile(r"\]\(([^)\s]+)\)")
TABLE_HEAD = "| name (short) | address | type | unit | min | max | default | description |"


def code_blocks(text: str) -> list[list[str]]:
    """The fenced code blocks of a Markdown text, each as its lines."""
    blocks: list[list[str]] = []
    current: list[str] | None = None
    for line in text.splitlines():
        if line.startswith("```"):
            if current is None:
                current = []
            else:
                blocks.append(current)
                current = None
        elif current is not None:
            current.append(line)
    return blocks


def test_the_readme_opens_with_exactly_its_two_commands() -> None:
    lines = README.read_text().splitlines()
    first_block_at = next(i for i, line in enumerate(lines) if line.startswith("```"))
    assert [line for line in lines[1:first_block_at] if line.strip()] == []  # only the title before
    assert code_blocks(README.read_text())[0] == COMMANDS


def test_the_readme_stays_under_300_lines() -> None:
    assert len(README.read_text().splitlines()) < 300


def test_every_relative_link_of_the_readme_names_a_file() -> None:
    targets = [t.split("#")[0] for t in LINK.findall(README.read_text())]
    local = [t for t in targets if t and "://" not in t]
    assert local  # the README links into the documentation
    assert [t for t in local if not (ROOT / t).is_file()] == []


def test_every_page_is_linked_from_the_home_page() -> None:
    linked = {t.split("#")[0] for t in LINK.findall((DOCS / "index.md").read_text())}
    pages = {p.name for p in DOCS.glob("*.md")} - {"index.md"}
    assert sorted(pages - linked) == []


def param_table() -> list[str]:
    """The calibration table as docs/xcp.md shows it, made from firmware_model/params.py."""
    rows = []
    for p in PARAMS:
        short = short_name(p)
        name = f"`{p.name}`" + (f" ({short})" if short != p.name else "")
        lo, hi, default = (format_physical(p, r) for r in (p.min_raw, p.max_raw, p.default_raw))
        description = p.description.replace("|", "\\|")
        rows.append(
            f"| {name} | 0x{p.address:08X} | {p.ctype} | {p.unit} | {lo} | {hi} | {default} "
            f"| {description} |"
        )
    return rows


def test_the_xcp_page_shows_the_parameter_table_as_it_is() -> None:
    lines = (DOCS / "xcp.md").read_text().splitlines()
    start = lines.index(TABLE_HEAD)
    shown = []
    for line in lines[start + 2 :]:
        if not line.startswith("|"):
            break
        shown.append(line)
    assert shown == param_table()
