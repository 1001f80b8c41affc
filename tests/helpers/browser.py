"""Headless Chromium (Debian's package) driven by Playwright, for the live page's tests.

Playwright drives the system's Chromium (``executable_path``, no browser download) and
reads Bokeh's widgets through their shadow roots with plain CSS selectors; the page's
models carry CSS classes ``pb-<name>`` (:mod:`host.live.page`).

:func:`screenshot` is Chromium's own ``--screenshot`` of a file (a report page), without
Playwright; it skips the test (with the reason) where there is no Chromium; ``.ci/run``
installs Debian's ``chromium`` when it is missing, so CI never skips it.

Run as a script, it takes the screenshots of docs/live.md from a real run::

    python -m tests.helpers.browser docs/img   # from the checkout's top
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest

CHROMIUM_ARGS = [
    "--no-sandbox",  # as root, in a container without user namespaces
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
VIEWPORT = {"width": 1500, "height": 1150}
PAGE_WAIT_MS = 60_000
"""Bounds a wait for the page (a hung server only)."""


def chromium() -> str:
    """The Chromium to drive; AssertionError naming the package where there is none."""
    path = shutil.which("chromium") or shutil.which("chromium-browser")
    if path is None:
        raise AssertionError("no chromium: apt-get install chromium (.ci/run installs it)")
    return path


def screenshot(page: Path, tmp: Path, *, size: str = "1280,2000", timeout_s: float = 120) -> Path:
    """A PNG of ``page`` (a file) as headless Chromium renders it."""
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        pytest.skip("no chromium here (Debian: apt-get install chromium; .ci/run installs it)")
    profile = tmp / "chromium-profile"
    profile.mkdir(parents=True, exist_ok=True)
    out = tmp / f"{page.stem}.png"
    subprocess.run(
        [exe, "--headless", *CHROMIUM_ARGS, f"--user-data-dir={profile}", f"--screenshot={out}",
         f"--window-size={size}", page.resolve().as_uri()],
        capture_output=True, timeout=timeout_s, check=False,
    )  # fmt: skip
    assert out.is_file() and out.stat().st_size > 10_000, f"chromium wrote no screenshot of {page}"
    return out


@contextmanager
def browser() -> Iterator[Any]:
    """A headless Chromium (Playwright's Browser), closed on the way out."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=chromium(), headless=True, args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()


def open_page(b: Any, url: str) -> Any:
    page = b.new_page(viewport=VIEWPORT)
    page.set_default_timeout(PAGE_WAIT_MS)
    page.goto(url)
    page.wait_for_function("() => window.Bokeh && Bokeh.documents.length > 0")
    return page


def points(page: Any, source: str, column: str = "x") -> int:
    """Points in a plot's data source as the browser holds it."""
    return int(
        page.evaluate(
            "([s, c]) => { const m = Bokeh.documents[0].get_model_by_name(s);"
            " return m && m.data[c] ? m.data[c].length : -1 }",
            [source, column],
        )
    )


def wait_points(page: Any, source: str, n: int) -> None:
    page.wait_for_function(
        "([s, n]) => { const m = Bokeh.documents[0].get_model_by_name(s);"
        " return m && m.data.x && m.data.x.length >= n }",
        arg=[source, n],
    )


def text(page: Any, name: str) -> str:
    """The text a Div of the page shows (``pb-<name>``), as rendered."""
    return str(page.locator(f".pb-{name} .bk-clearfix").inner_text())


def wait_text(page: Any, name: str, part: str) -> str:
    """Wait until the Div ``name`` shows ``part``; its text."""
    deadline = time.monotonic() + PAGE_WAIT_MS / 1000
    while part not in (got := text(page, name)):
        if time.monotonic() > deadline:
            raise AssertionError(f"{name} never showed {part!r}; it shows {got!r}")
        page.wait_for_timeout(100)
    return got


def push(page: Any, param: str, value: str) -> None:
    """Choose ``param``, type ``value`` as a person would, and press Push."""
    page.locator(".pb-param select").select_option(param)
    box = page.locator(".pb-value input")
    box.fill(value)
    box.press("Enter")
    page.locator(".pb-push button").click()


def gain_shown(page: Any, param: str) -> str:
    """The active value the gains table shows for ``param``, as rendered (what a person reads)."""
    for line in text(page, "gains_table").splitlines():
        cells = line.split("\t")
        if cells[0].strip() == param:
            return cells[1].strip()
    raise AssertionError(f"the gains table has no row {param!r}")


def wait_gain_shown(page: Any, param: str, value: str) -> None:
    """Wait until the gains table, as rendered, shows ``value`` for ``param``."""
    deadline = time.monotonic() + PAGE_WAIT_MS / 1000
    while (got := gain_shown(page, param)) != value:
        if time.monotonic() > deadline:
            raise AssertionError(f"the gains table never showed {param} = {value}; it shows {got}")
        page.wait_for_timeout(100)


def wait_text_changed(page: Any, name: str, before: str) -> str:
    """Wait until the Div ``name`` shows something other than ``before``; its text."""
    deadline = time.monotonic() + PAGE_WAIT_MS / 1000
    while (got := text(page, name)) == before:
        if time.monotonic() > deadline:
            raise AssertionError(f"{name} still shows {before!r}")
        page.wait_for_timeout(100)
    return got


def _docs_shots(out: Path) -> None:  # pragma: no cover - run by hand for docs/live.md
    """Two screenshots of a real run for docs/live.md: mid-run, and calibrated then ended."""
    from tests.helpers.procutil import Procs, cli

    procs = Procs()
    try:
        argv = ["live", "--port", "0", "--start", "--out", "/tmp/live-docs"]
        argv += ["--scenario", "paper-tracking", "--duration", "40"]
        server = procs.start("live", cli(*argv))
        url = server.wait_line(lambda ln: ln.startswith("live: ")).split(" ", 1)[1]
        with browser() as b:
            page = open_page(b, url)
            wait_points(page, "position_source", 1300)
            page.screenshot(path=str(out / "live-run.png"), full_page=True)
            push(page, "ilc_m0", "45")
            wait_text(page, "cal_note", "committed")
            push(page, "ilc_m0", "5000")
            wait_text(page, "cal_note", "refused")
            wait_text(page, "verdict", "metrics.json")
            page.screenshot(path=str(out / "live-calibrated.png"), full_page=True)
    finally:
        procs.close()


if __name__ == "__main__":  # pragma: no cover
    _docs_shots(Path(sys.argv[1]))
