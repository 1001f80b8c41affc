"""A closed tab costs the bench nothing for long: its document is dropped, its updates stop.

Bokeh keeps a tab's document (and runs its periodic update, in the bench's process) until it
has had no connection for a while: 15 s by default, checked every 17 s.  The live server drops
it after :data:`host.live.server.UNUSED_SESSION_MS` (checked every second).
"""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from host.live import page as live_page
from host.live.server import make_server
from host.live.session import LiveBench
from tests.helpers.browser import browser, open_page

pytestmark = [pytest.mark.browser, pytest.mark.xdist_group("live-page")]
HANG_S = 120.0
"""Bounds every wait (a hung server or browser only)."""
BOKEH_DEFAULT_LIFETIME_S = 15.0
"""Bokeh's default unused_session_lifetime_milliseconds, in s."""


@pytest.fixture
def served(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[tuple[Any, list[int]]]:
    """The live server on a thread of its own (no run); the count of every tab's updates."""
    calls = [0]
    update = live_page.LivePage.update

    def counted(self: live_page.LivePage) -> None:
        calls[0] += 1
        update(self)

    monkeypatch.setattr(live_page.LivePage, "update", counted)
    bench = LiveBench(tmp_path)
    box: dict[str, Any] = {}
    ready = threading.Event()

    def serve() -> None:
        asyncio.set_event_loop(asyncio.new_event_loop())
        box["server"] = server = make_server(bench, 0)
        server.start()
        ready.set()
        server.io_loop.start()

    thread = threading.Thread(target=serve, name="bokeh", daemon=True)
    thread.start()
    assert ready.wait(HANG_S)
    server = box["server"]
    try:
        yield server, calls
    finally:
        server.io_loop.add_callback(server.io_loop.stop)
        thread.join(HANG_S)
        server.stop()
        bench.close()


def test_a_closed_tab_is_dropped_and_its_updates_stop(served: tuple[Any, list[int]]) -> None:
    server, calls = served
    with browser() as b:
        pg = open_page(b, f"http://127.0.0.1:{server.port}/")
        deadline = time.monotonic() + HANG_S
        while calls[0] < 2:  # the tab's own periodic update runs
            assert time.monotonic() < deadline, "the tab was never updated"
            time.sleep(0.05)
        assert len(server.get_sessions("/")) == 1
        pg.close()
        closed = time.monotonic()
        while server.get_sessions("/"):
            assert time.monotonic() < closed + HANG_S, "the closed tab's document was kept"
            time.sleep(0.1)
        dropped_after = time.monotonic() - closed
    seen = calls[0]
    time.sleep(3 * live_page.UPDATE_MS / 1000)
    assert calls[0] == seen, "a dropped document was still updated"
    # Bokeh's own default can never drop it within 15 s of its close (its lifetime); this
    # server drops it within 6 s, so a busy machine has 9 s to spare
    assert dropped_after < BOKEH_DEFAULT_LIFETIME_S, f"dropped {dropped_after:.1f} s after"
