"""The live page as a person uses it: headless Chromium on `pneubench live`, a real run behind.

One server for the module, started as a user starts it (``pneubench live --start``); one
browser.  The tests read what the page renders (its plots' data as the browser holds it,
the text of its tables) and act through its widgets (choose, type, press).
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.helpers.browser import (
    browser,
    gain_shown,
    open_page,
    points,
    push,
    text,
    wait_gain_shown,
    wait_points,
    wait_text,
    wait_text_changed,
)
from tests.helpers.procutil import Proc, Procs, cli
from tests.helpers.schema import validate

# the tests are one session at one page, in order (a commit, then a refusal after it, then a
# stop that counts every push): one xdist worker runs them all (pyproject: --dist loadgroup)
pytestmark = [pytest.mark.browser, pytest.mark.xdist_group("live-page")]


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Proc, str, Path]]:
    out = Path(tmp_path_factory.mktemp("live"))
    procs = Procs()
    try:
        # long enough for a loaded machine's slow browser; the last test stops it from the page
        argv = ["live", "--port", "0", "--out", str(out), "--start", "--duration", "900"]
        p = procs.start("live", cli(*argv))
        url = p.wait_line(lambda ln: ln.startswith("live: ")).split(" ", 1)[1]
        yield p, url, out
    finally:
        procs.close()


@pytest.fixture(scope="module")
def chromium() -> Iterator[Any]:
    with browser() as b:
        yield b


@pytest.fixture(scope="module")
def page(server: tuple[Proc, str, Path], chromium: Any) -> Iterator[Any]:
    pg = open_page(chromium, server[1])
    wait_text(pg, "state_table", "running: paper-tracking")
    yield pg
    pg.close()


def test_the_page_shows_the_running_bench(page: Any, tmp_path: Path) -> None:
    wait_points(page, "position_source", 100)
    shot = tmp_path / "live.png"
    page.screenshot(path=str(shot), full_page=True)
    assert shot.stat().st_size > 50_000  # a page with plots, not a blank one
    for source in ("position_source", "error_source", "valve_source", "pressure_source"):
        assert points(page, source) >= 100, source
    state = text(page, "state_table")
    assert "running: paper-tracking, lock-step at 1x" in state
    assert "RUN, controller ilc" in state
    assert "E2E CRC failures\t0" in state
    assert "so far" in text(page, "verdict")


def test_a_gain_edited_on_the_page_is_committed_and_read_back(page: Any) -> None:
    push(page, "ilc_m1", "55")
    note = wait_text(page, "cal_note", "committed")
    assert "ilc_m1 = 55 V/m (read back over XCP, equal)" in note
    wait_gain_shown(page, "ilc_m1", "55")  # the table as rendered, not only its data
    assert "read over XCP after the push" in text(page, "gains_note")


@pytest.mark.parametrize(
    ("typed", "shown"),
    [
        ("30000", "ilc_m0: 30000 V/m is outside its range 0 .. 20000 V/m: nothing sent"),
        ("fifty", "ilc_m0: 'fifty' is not a number (range 0 .. 20000 V/m): nothing sent"),
    ],
)
def test_a_value_out_of_range_or_not_a_number_is_refused_on_the_page(
    page: Any, typed: str, shown: str
) -> None:
    before = gain_shown(page, "ilc_m0")
    push(page, "ilc_m0", typed)
    # the note of the previous refusal says "refused on the page" too: wait for this one's
    note = wait_text(page, "cal_note", shown)
    assert note.startswith("refused on the page")
    assert gain_shown(page, "ilc_m0") == before


def test_a_set_the_firmware_refuses_after_a_commit_shows_its_reason_and_the_set_kept(
    page: Any,
) -> None:
    push(page, "ilc_m0", "45")
    wait_text(page, "cal_note", "committed: ilc_m0 = 45 V/m")
    wait_gain_shown(page, "ilc_m0", "45")
    after_commit = text(page, "gains_note")
    push(page, "ilc_m0", "5000")
    note = wait_text(page, "cal_note", "firmware rejected the set")
    assert "ilc_m0 = 5000 V/m" in note and "saturation bound" in note
    # the set read back after the refusal (a read of its own), shown as the firmware holds it
    wait_text_changed(page, "gains_note", after_commit)
    assert gain_shown(page, "ilc_m0") == "45"  # refused: the committed 45 is kept, shown
    assert gain_shown(page, "ilc_m1") == "55"
    wait_text(page, "events_table", "gain_change_refused")  # the events table as rendered


def test_stop_choose_and_start_from_the_page_with_a_page_closed_mid_run(
    page: Any, server: tuple[Proc, str, Path], chromium: Any
) -> None:
    _, url, out = server
    page.locator(".pb-stop button").click()
    wait_text(page, "state_table", "stopped: paper-tracking")
    stopped = json.loads(next(out.glob("paper-tracking-ilc-*/metrics.json")).read_text())
    assert stopped["interrupted"] is True
    pushes = [(g["source"], g["applied"]) for g in stopped["gain_changes"]]
    assert pushes == [("live", True), ("live", True), ("live", False)]

    page.locator(".pb-controller select").select_option("pid")
    page.locator(".pb-speed select").select_option("10x")
    page.locator(".pb-start button").click()
    wait_text(page, "state_table", "running: paper-tracking, lock-step at 10x")
    page.close()  # the page goes away mid-run; the run must not notice

    again = open_page(chromium, url)
    try:
        wait_text(again, "state_table", "finished: paper-tracking")
        assert "paper Table 2 (PID)" in wait_text(again, "metrics", "this run")
        m = json.loads(next(out.glob("paper-tracking-pid-*/metrics.json")).read_text())
        validate(m)
        assert m["interrupted"] is False and m["controller"] == "pid"
        assert m["sim_time_s"] == pytest.approx(20.0)
    finally:
        again.close()
