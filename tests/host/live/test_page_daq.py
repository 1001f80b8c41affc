"""``run --live --measure``: the firmware's measured variables on the page, in their units.

A person's run: ``run --live`` with two variables measured over XCP DAQ, the page opened in
headless Chromium.  The measured ``valve_command`` is the firmware's own record of what it
sent: where a tick has both, it equals the VALVE_COMMAND frame the page decoded through the
DBC, in volts (a value shown raw, in mV, or a sample put on the wrong tick would differ).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.helpers.browser import browser, open_page, points, push, text, wait_text
from tests.helpers.procutil import Proc, Procs, cli

pytestmark = pytest.mark.browser

MEASURED = ("valve_command", "law_output")
PAIRS_JS = """() => {
  const doc = Bokeh.documents[0];
  const d = doc.get_model_by_name('daq_source').data;
  const v = doc.get_model_by_name('valve_source').data;
  const sent = new Map();
  v.x.forEach((x, i) => sent.set(x, v['VALVE_COMMAND.ValveVoltage'][i]));
  const out = [];
  d.x.forEach((x, i) => {
    const m = d['daq.valve_command'][i];
    if (sent.has(x) && !isNaN(m) && !isNaN(sent.get(x))) out.push([m, sent.get(x)]);
  });
  return out;
}"""
"""(measured valve_command, VALVE_COMMAND frame) of every tick both plots hold, in V."""


@pytest.fixture(scope="module")
def page(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Any, Proc]]:
    out = Path(tmp_path_factory.mktemp("live-daq")) / "run"
    procs = Procs()
    try:
        argv = ["run", "--live", "--live-port", "0", "--out", str(out), "--quiet",
                "--measure", ",".join(MEASURED), "--duration", "600"]  # fmt: skip
        p = procs.start("run-live", cli(*argv))
        url = p.wait_line(lambda ln: ln.startswith("live: ")).split(" ", 1)[1]
        with browser() as b:
            pg = open_page(b, url)
            wait_text(pg, "state_table", "running: paper-tracking")
            yield pg, p
            pg.close()
    finally:
        procs.close()


def test_measured_variables_are_plotted_in_their_units(
    page: tuple[Any, Proc], tmp_path: Path
) -> None:
    pg, _ = page
    pg.wait_for_function(
        "() => { const m = Bokeh.documents[0].get_model_by_name('daq_source');"
        " return m && m.data.x.length >= 100 }"
    )
    shot = tmp_path / "live-daq.png"
    pg.screenshot(path=str(shot), full_page=True, timeout=300_000)  # a loaded machine: slow
    assert shot.stat().st_size > 50_000
    assert pg.evaluate("() => Bokeh.documents[0].get_model_by_name('daq_plot').visible")
    legend = pg.evaluate(
        "() => Bokeh.documents[0].get_model_by_name('daq_plot').center"
        ".filter(r => r.items).flatMap(l => l.items.map(i => i.label.value))"
    )
    assert sorted(legend) == ["law_output [V]", "valve_command [V]"]
    pairs = pg.evaluate(PAIRS_JS)
    assert len(pairs) >= 10, pairs  # ticks the page shows in both plots
    assert all(abs(measured - sent) < 1e-9 for measured, sent in pairs), pairs
    assert any(abs(sent) > 0.1 for _, sent in pairs)  # volts, not a line of zeros
    assert points(pg, "position_source") >= 100


def test_a_push_beside_the_measurement_is_refused_on_the_page_with_why(
    page: tuple[Any, Proc],
) -> None:
    pg, _ = page
    assert "by the measurement's session" in text(pg, "gains_note")
    push(pg, "ilc_m0", "45")
    note = wait_text(pg, "cal_note", "refused on the page")
    assert "measurement holds the firmware's one XCP session" in note
    assert note.endswith("nothing sent")
