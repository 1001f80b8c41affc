"""The live page: one Bokeh document per browser tab, reading the :class:`LiveBench` it shows.

Bokeh's server keeps a document per connected tab and sends it what changed over its
websocket; this module builds that document and updates it every :data:`UPDATE_MS`:

- scrolling plots (simulated time from tick 0; the last :data:`WINDOW_S` seconds
  followed): setpoint and position (mm), tracking error with the +-2 mm band (mm),
  valve voltage (V), both chamber pressures (bar), and every measured DAQ variable
  (``daq.*``) in its unit; every event of the run marked on each (red: a problem);
- the state table: the run, the firmware's state and active controller, the gain
  set, the E2E and timeout counters; the events table; the verdict so far, and when
  the run has ended its metrics beside the paper's;
- the controls: scenario, controller, clock (lock-step or one process per node),
  speed, Start, Stop; and calibration: a parameter, a value in its unit, Push, the
  active set as read back over XCP, and what the firmware did with each push.

Decimation is the page's: each update streams at most :data:`POINTS_PER_UPDATE`
points per line (every m-th tick of what came since the last), so a page keeps up
with a bench at any speed and the bench never waits for it.  A tab that stops reading
(a browser stalled or gone) only stalls its own document: Bokeh sends a document's
changes one after the other and its periodic callback waits for the last to finish,
so nothing piles up for it, and the feed behind it is the bench's, not the page's.

Models that tests and users look for carry a ``name`` (and CSS class ``pb-<name>``).
"""

from __future__ import annotations

import html
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from bokeh.document import Document
from bokeh.layouts import column, row
from bokeh.models import ColumnDataSource, DataRange1d
from bokeh.models.annotations import BoxAnnotation
from bokeh.models.widgets import Button, Div, Select, TextInput
from bokeh.plotting import figure

from firmware_model.params import PARAMS, Params
from host.analysis.metrics import BAND_2MM_M
from host.analysis.metrics_types import EventRecord
from host.analysis.summary import paper_rows
from host.base.errors import PneubenchError
from host.gains.daq import resolve as daq_resolve
from host.gains.units import range_text, short_name
from host.live.runs import SPEEDS
from host.live.session import (
    Feed,
    PageBench,
    RunRequest,
    Snapshot,
    active_controller,
    is_problem,
    node_state,
    parameter_rows,
)
from host.live.stream import ERROR_KEY
from host.scenarios.scenario import CONTROLLERS, shipped_names

UPDATE_MS = 500
"""How often a tab is updated: twice a second keeps a software-rendered page (a loaded
machine, no GPU) drawing its four plots, and is as often as an eye follows a table."""
WINDOW_S = 20.0
"""Seconds of simulated time the plots follow."""
POINTS_PER_UPDATE = 100
"""At most this many points per line per update (200 a second: every tick at 1x, every
5th at 10x, decimated further as fast as it goes)."""
CATCHUP_POINTS = 2000
"""...and this many in a tab's first update (a page opened mid-run: the run so far)."""
ROLLOVER = 4000
"""Points each plot keeps (older ones scroll out): the 20 s window at 1x twice over."""
DIV_SIZES = {"verdict": 56, "state_table": 250, "metrics": 130, "cal_note": 40,
             "gains_note": 20, "gains_table": 260, "cal_log": 130, "control_note": 20,
             "range": 20}  # fmt: skip
"""Fixed heights (px) of the page's text blocks: a text that changes then never moves the
rest of the page (no relayout of every plot at each update)."""
SIDE_WIDTH = 560
SCENARIO_DEFAULT = "(the scenario's)"

# plot: (title, y label, [(key, legend, scale, color)])
PLOTS: list[tuple[str, str, str, list[tuple[str, str, float, str]]]] = [
    (
        "position",
        "setpoint and position",
        "mm",
        [
            ("SETPOINT.PositionSetpoint", "setpoint", 1e3, "#888888"),
            ("PLANT_FEEDBACK.RodPosition", "position", 1e3, "#1f77b4"),
        ],
    ),
    ("error", "tracking error (+-2 mm band)", "mm", [(ERROR_KEY, "error", 1e3, "#d62728")]),
    ("valve", "valve voltage", "V", [("VALVE_COMMAND.ValveVoltage", "valve", 1.0, "#2ca02c")]),
    (
        "pressure",
        "chamber pressures",
        "bar",
        [
            ("PLANT_FEEDBACK.PressureA", "chamber A", 1e-5, "#9467bd"),
            ("PLANT_FEEDBACK.PressureB", "chamber B", 1e-5, "#8c564b"),
        ],
    ),
]
DAQ_PREFIX = "daq."
DAQ_COLORS = ("#17becf", "#bcbd22", "#e377c2", "#7f7f7f", "#ff7f0e", "#1f77b4")


def daq_legend(key: str) -> str:
    """A measured variable's legend: its name and its unit, from the A2L's table."""
    name = key[len(DAQ_PREFIX) :]
    try:
        unit = daq_resolve(name).unit
    except KeyError:
        return name
    return f"{name} [{unit}]" if unit else name


def _options(items: Any) -> list[str | None]:
    """Select's options (Bokeh's type for them is a list of str or None)."""
    return [str(i) for i in items]


def _div(name: str, text: str = "", **kw: Any) -> Div:
    if name in DIV_SIZES:
        kw.setdefault("width", SIDE_WIDTH - 10)
        kw.setdefault("height", DIV_SIZES[name])
    return Div(text=text, name=name, css_classes=[f"pb-{name}"], **kw)


class LivePage:
    """One tab's document (see the module docstring)."""

    def __init__(self, bench: PageBench, doc: Document) -> None:
        self.bench = bench
        self.doc = doc
        self.run_id = -1
        self.cursor = 0
        self.events_seen: list[EventRecord] | None = None
        self._shown: dict[str, str] = {}
        self.x_range = DataRange1d(follow="end", follow_interval=WINDOW_S, range_padding=0)
        self.sources: dict[str, ColumnDataSource] = {}
        self.events = ColumnDataSource({"t": [], "color": []}, name="events_source")
        self.plots = [self._plot(*spec) for spec in PLOTS]
        self.daq_plot = figure(
            title="measured (XCP DAQ)", height=170, sizing_mode="stretch_width",
            x_range=self.x_range, name="daq_plot", visible=False,
        )  # fmt: skip
        self.daq_plot.line(x=[], y=[])  # a renderer until the measured variables come
        self.daq_keys: list[str] = []
        self._controls()
        self._calibration()
        self._tables()
        doc.add_root(self._layout())
        doc.title = "pneubench live"
        doc.add_periodic_callback(self.update, UPDATE_MS)
        self.update()

    # -- building --------------------------------------------------------------------
    def _plot(self, name: str, title: str, unit: str, lines: list[Any]) -> Any:
        f = figure(
            title=f"{title} [{unit}]", height=170, sizing_mode="stretch_width",
            x_range=self.x_range, name=f"{name}_plot", tools="xpan,xwheel_zoom,reset,save",
        )  # fmt: skip
        f.xaxis.axis_label = "t [s from tick 0]"
        f.yaxis.axis_label = unit
        data: dict[str, list[float]] = {"x": []}
        data.update({key: [] for key, *_ in lines})
        src = self.sources[name] = ColumnDataSource(data, name=f"{name}_source")
        for key, legend, _, color in lines:
            f.line("x", key, source=src, color=color, legend_label=legend, line_width=1.5)
        if name == "error":
            band = BAND_2MM_M * 1e3
            f.add_layout(BoxAnnotation(bottom=-band, top=band, fill_alpha=0.12, fill_color="green"))
        f.vspan(x="t", source=self.events, line_color="color", line_width=2, line_alpha=0.7)
        f.legend.location = "top_left"
        f.legend.click_policy = "hide"
        return f

    def _controls(self) -> None:
        req = self.bench.request
        self.scenario = Select(
            title="scenario",
            value=req.scenario,
            options=_options(shipped_names()),
            name="scenario",
            css_classes=["pb-scenario"],
        )
        self.controller = Select(
            title="controller",
            value=req.controller or SCENARIO_DEFAULT,
            options=_options([SCENARIO_DEFAULT, *sorted(CONTROLLERS)]),
            name="controller",
            css_classes=["pb-controller"],
        )
        self.mode = Select(
            title="clock",
            value="real time, one process per node" if req.processes else "lock-step",
            options=_options(["lock-step", "real time, one process per node"]),
            name="mode",
            css_classes=["pb-mode"],
        )
        self.speed = Select(
            title="speed (lock-step)",
            value=req.speed,
            options=_options(SPEEDS),
            name="speed",
            css_classes=["pb-speed"],
        )
        self.speed.on_change("value", lambda attr, old, new: self._set_speed(new))
        self.start = Button(
            label="Start", button_type="success", name="start", css_classes=["pb-start"]
        )
        self.stop = Button(label="Stop", button_type="danger", name="stop", css_classes=["pb-stop"])
        self.start.on_click(self._start)
        self.stop.on_click(self.bench.stop)
        self.control_note = _div("control_note")

    def _calibration(self) -> None:
        names = [short_name(p) for p in PARAMS]
        self.param = Select(
            title="parameter",
            value=names[0],
            options=_options(names),
            name="param",
            css_classes=["pb-param"],
        )
        self.value = TextInput(title="value", name="value", css_classes=["pb-value"])
        self.push = Button(
            label="Push", button_type="primary", name="push", css_classes=["pb-push"]
        )
        self.push.on_click(self._push)
        self.param.on_change("value", lambda attr, old, new: self._show_range(new))
        self.range_div = _div("range")
        self._show_range(names[0])
        self.cal_note = _div("cal_note")
        self.cal_log = _div("cal_log")
        # an HTML table, as the state table: BokehJS's DataTable redraws only when its row
        # count changes (its CDSView's indices), so a value changed in place (45 after 60)
        # was never drawn, though its data source held it
        self.gains_table = _div("gains_table", gains_html(None), styles={"overflow-y": "auto"})
        self.gains_note = _div("gains_note")

    def _tables(self) -> None:
        self.verdict = _div("verdict")
        self.state_table = _div("state_table")
        self.metrics_div = _div("metrics")
        # HTML, as the gains table: a DataTable would not redraw a list of events replaced
        # by another of the same length (the events so far by the run's own at its end)
        self.events_table = _div(
            "events_table", events_html([]),
            styles={"overflow-y": "auto", "max-height": "200px"}, sizing_mode="stretch_width",
        )  # fmt: skip

    def _layout(self) -> Any:
        controls = row(
            self.scenario, self.controller, self.mode, self.speed,
            column(Div(text="&nbsp;"), row(self.start, self.stop)), sizing_mode="stretch_width",
        )  # fmt: skip
        calibration = column(
            Div(text="<b>calibration over XCP</b>"),
            row(self.param, self.value, column(Div(text="&nbsp;"), self.push)),
            self.range_div, self.cal_note, self.gains_note, self.gains_table, self.cal_log,
            sizing_mode="stretch_width",
        )  # fmt: skip
        side = column(
            self.verdict, self.state_table, self.metrics_div, Div(text="<b>events</b>"),
            self.events_table, calibration, width=SIDE_WIDTH,
        )  # fmt: skip
        plots = column(*self.plots, self.daq_plot, sizing_mode="stretch_width")
        head = _div("title", "<h2 style='margin:4px 0'>pneubench live</h2>")
        return column(
            head, controls, self.control_note, row(plots, side, sizing_mode="stretch_width"),
            sizing_mode="stretch_width",
        )  # fmt: skip

    # -- actions ---------------------------------------------------------------------
    def _request(self) -> RunRequest:
        ctrl = self.controller.value
        given = self.bench.request
        lockstep = self.mode.value == "lock-step"
        return RunRequest(
            scenario=self.scenario.value,
            controller=None if ctrl == SCENARIO_DEFAULT else ctrl,
            processes=not lockstep,
            speed=self.speed.value if lockstep else "1x",
            firmware=given.firmware,
            # the measurement the bench was started with (--measure): lock-step runs only
            measure=self.bench.measure if lockstep else (),
            prescaler=self.bench.prescaler,
        )

    def _start(self) -> None:
        try:
            req = self._request()
            unmeasured = not req.measure and bool(self.bench.measure)
            self.bench.start(req)
            self._set(
                "control_note", self.control_note,
                "a real-time run: the measurement (DAQ) is lock-step only" if unmeasured else "",
            )  # fmt: skip
        except PneubenchError as exc:
            self._set("control_note", self.control_note, _error(str(exc)))

    def _set_speed(self, speed: str) -> None:
        try:
            self.bench.set_speed(speed)
        except PneubenchError as exc:
            self._set("control_note", self.control_note, _error(str(exc)))

    def _push(self) -> None:
        note = self.bench.request_push(self.param.value, self.value.value)
        self._set("cal_note", self.cal_note, _note_html(note.status, note.detail))

    def _show_range(self, name: str) -> None:
        p = next(p for p in PARAMS if short_name(p) == name)
        self.range_div.text = f"range {html.escape(range_text(p))}: {html.escape(p.description)}"

    # -- the update ------------------------------------------------------------------
    def update(self) -> None:
        snap = self.bench.snapshot()
        if snap.run_id != self.run_id:
            self._new_run(snap)
        self._stream(snap)
        self._events(snap)
        self._set("verdict", self.verdict, verdict_html(snap))
        self._set("state_table", self.state_table, state_html(snap))
        self._set("metrics", self.metrics_div, metrics_html(snap))
        self._set("cal_log", self.cal_log, log_html(snap))
        self._set("gains_note", self.gains_note, f"active set: {html.escape(snap.active_note)}")
        self._set("gains_table", self.gains_table, gains_html(snap.active))
        if snap.notes and self._shown.get("cal_note") and snap.notes[-1].status != "pushing":
            last = snap.notes[-1]
            self._set("cal_note", self.cal_note, _note_html(last.status, last.detail))

    def _new_run(self, snap: Snapshot) -> None:
        self.run_id = snap.run_id
        self.cursor = 0
        for src in self.sources.values():
            src.data = {k: [] for k in src.data}
        self.events_seen = None

    def _stream(self, snap: Snapshot) -> None:
        feed = self.bench.feed
        if not isinstance(feed, Feed):  # none yet (a view in this process decodes: a Feed)
            return
        daq = [k for k in snap.keys if k.startswith(DAQ_PREFIX)]
        if daq != self.daq_keys:
            self._add_daq(daq)
        keys = ["timestamp", *(k for *_, lines in PLOTS for k, *_ in lines), *daq]
        first = self.cursor == 0
        self.cursor, cols = feed.store.since(self.cursor, keys)
        n = len(cols.get("timestamp", []))
        if not n:
            return
        budget = CATCHUP_POINTS if first else POINTS_PER_UPDATE
        arrays = {k: np.asarray(v, dtype=np.float64) for k, v in cols.items()}
        ts = arrays["timestamp"]
        specs = [(name, [(k, scale) for k, _, scale, _ in lines]) for name, _, _, lines in PLOTS]
        if daq and "daq" in self.sources:
            specs.append(("daq", [(key, 1.0) for key in daq]))
        for name, lines in specs:
            # a measured sample that came after its tick's frames is a row of its own (nothing
            # but its values): each plot takes the rows that hold its lines, then decimates
            # (in numpy: in lock-step at full speed this runs under the bench's interpreter lock)
            have = [a for key, _ in lines if (a := arrays.get(key)) is not None]
            if not have:
                continue
            rows = np.flatnonzero(~np.logical_and.reduce([np.isnan(a) for a in have]))
            if not len(rows):
                continue
            step = max(1, math.ceil(len(rows) / budget))
            idx = rows[::-1][::step][::-1]  # the newest sample always shown
            new: dict[str, Any] = {"x": ts[idx].tolist()}
            for key, scale in lines:
                col = arrays.get(key)
                new[key] = (col[idx] * scale).tolist() if col is not None else [math.nan] * len(idx)
            self.sources[name].stream(new, rollover=ROLLOVER)

    def _add_daq(self, keys: list[str]) -> None:
        """A plot line per measured variable (their units in the legend)."""
        self.daq_keys = keys
        data: dict[str, list[float]] = {"x": []}
        data.update({k: [] for k in keys})
        src = self.sources["daq"] = ColumnDataSource(data, name="daq_source")
        self.daq_plot.renderers = []
        for i, key in enumerate(keys):
            self.daq_plot.line(
                "x", key, source=src, legend_label=daq_legend(key),
                color=DAQ_COLORS[i % len(DAQ_COLORS)], line_width=1.5,
            )  # fmt: skip
        self.daq_plot.visible = bool(keys)
        self.cursor = 0  # the new lines start from the run's first sample, and so, again,
        for name, other in self.sources.items():  # do the others (not drawn twice)
            if name != "daq":
                other.data = {k: [] for k in other.data}

    def _events(self, snap: Snapshot) -> None:
        if snap.events == self.events_seen:
            return
        self.events_seen = snap.events
        ev = snap.events
        self.events.data = {
            "t": [e["t_s"] for e in ev],
            "color": ["#d62728" if is_problem(e) else "#999999" for e in ev],
        }
        self.events_table.text = events_html(ev)

    def _set(self, key: str, div: Div, text: str) -> None:
        if self._shown.get(key) != text:
            self._shown[key] = text
            div.text = text


# -- the HTML of the page's text blocks (plain functions: tested without a browser) ---------
def _error(text: str) -> str:
    return f"<span style='color:#b00'>{html.escape(text)}</span>"


NOTE_COLORS = {"committed": "#070", "refused": "#b00", "failed": "#b00",
               "refused on the page": "#b00", "pushing": "#555"}  # fmt: skip


def _note_html(status: str, detail: str) -> str:
    color = NOTE_COLORS.get(status, "#333")
    return f"<span style='color:{color}'><b>{html.escape(status)}</b>: {html.escape(detail)}</span>"


def verdict_html(snap: Snapshot) -> str:
    """The run's verdict: the final one once it has ended, else the verdict so far."""
    if snap.metrics is not None:
        v = str(snap.metrics.get("verdict", "?")).upper()
        why = "; ".join(snap.metrics.get("problems") or []) or "clean, within +-2 mm"
        head = f"{v} (the run's verdict, metrics.json)"
    elif snap.so_far is not None:
        v = snap.so_far.verdict.upper()
        why = "; ".join(snap.so_far.problems) or "no problem so far"
        judged = f"{snap.so_far.ticks * 0.01:.2f} s"
        steps = f", {snap.so_far.steps_judged} whole steps" if snap.so_far.steps_judged else ""
        head = f"{v} so far (the first {judged} judged{steps})"
    else:
        return "<div class='pb-v'><b>verdict</b>: nothing judged yet</div>"
    color = "#070" if v == "PASS" else "#b00"
    if snap.metrics is None and snap.dropped.get("frames"):  # judged on what the page got
        why += f"; judged without {dropped_text(snap.dropped)}"
    return (
        f"<div style='font-size:1.3em;color:{color}'><b>{html.escape(head)}</b></div>"
        f"<div>{html.escape(why)}</div>"
    )


def state_html(snap: Snapshot) -> str:
    """The state table: run, nodes, controller, gain set, counters."""
    req, c, latest = snap.request, snap.counters, snap.latest
    mode = "real time, one process per node" if req.processes else f"lock-step at {req.speed}"
    t = f"{snap.ticks * 0.01:.2f} / {snap.n_ticks * 0.01:.2f} s"
    rows = [
        (
            "run",
            f"{snap.state}: {req.scenario}, {mode}" + (f" ({snap.error})" if snap.error else ""),
        ),
        ("time", t),
        ("firmware", f"{node_state(latest)}, controller {active_controller(latest)}"),
        ("gain set", snap.active_note),
        ("frames", _counts(c.get("frames"))),
        ("E2E CRC failures", _counts(c.get("crc_failures")) or "0"),
        ("lost (alive counter)", _counts(c.get("lost")) or "0"),
        ("firmware counters", _fw_counters(latest)),
        ("output", snap.out_dir or "-"),
    ]
    if snap.udp is not None:
        rows.append(("UDP stream", f"{snap.udp['sent']} sent, {snap.udp['dropped']} dropped"))
    if snap.dropped:
        rows.append(("dropped for the page", dropped_text(snap.dropped)))
    cells = "".join(
        f"<tr><td style='padding-right:8px'><b>{html.escape(k)}</b></td>"
        f"<td>{html.escape(v)}</td></tr>"
        for k, v in rows
    )
    return f"<table class='pb-state'>{cells}</table>"


def dropped_text(dropped: dict[str, int]) -> str:
    """What the view's channel dropped (the page's loss only: the run's trace is whole)."""
    frames, batches = dropped.get("frames", 0), dropped.get("batches", 0)
    if not batches:
        return "nothing"
    return (
        f"{frames} frames ({batches} batches) dropped for the page (the view fell behind); "
        "the run's trace and results are whole"
    )


def _counts(d: Any) -> str:
    return ", ".join(f"{k} {v}" for k, v in (d or {}).items())


def _fw_counters(latest: dict[str, float]) -> str:
    keys = (("RejectedFrames", "rejected"), ("TimeoutCount", "timeouts"),
            ("OverrunCount", "overruns"))  # fmt: skip
    parts = []
    for key, label in keys:
        v = latest.get(f"CONTROLLER_STATUS.{key}")
        parts.append(f"{label} {'-' if v is None else int(v)}")
    return ", ".join(parts)


def metrics_html(snap: Snapshot) -> str:
    """Once the run has ended: its metrics beside the paper's (where the paper has the test)."""
    m = snap.metrics
    if m is None:
        return ""
    table_name, rows = paper_rows(m)
    ctrl = str(m.get("controller") or "?").upper()
    head = "<tr><th align=left>metric</th><th align=right>this run</th>"
    if table_name:
        head += f"<th align=right>paper {table_name} ({html.escape(ctrl)})</th>"
    body = ""
    for name, ours, ref in rows:
        paper = f"<td align=right>{ref or '-'}</td>" if table_name else ""
        body += f"<tr><td>{html.escape(name)}</td><td align=right>{ours}</td>{paper}</tr>"
    note = (
        "" if table_name else f" (the paper has no test like {html.escape(str(m.get('scenario')))})"
    )
    return f"<b>the run's metrics{note}</b><table class='pb-metrics'>{head}</tr>{body}</table>"


def gains_html(active: Params | None) -> str:
    """The gains table: every parameter's active value as last read over XCP ("-" before)."""
    head = "".join(f"<th align=left>{t}</th>" for t in ("parameter", "active", "unit", "range"))
    body = "".join(
        "<tr>"
        + "".join(f"<td style='padding-right:10px'>{html.escape(c)}</td>" for c in r)
        + "</tr>"
        for r in parameter_rows(active)
    )
    return f"<table class='pb-gains'><tr>{head}</tr>{body}</table>"


def events_html(events: Sequence[EventRecord]) -> str:
    """The events table: time, node, kind and detail of each, problems in red."""
    head = "".join(f"<th align=left>{t}</th>" for t in ("t [s]", "node", "kind", "detail"))
    body = "".join(
        f"<tr style='color:{'#b00' if is_problem(e) else 'inherit'}'>"
        + "".join(f"<td style='padding-right:10px'>{html.escape(c)}</td>"
                  for c in (f"{e['t_s']:.2f}", str(e["node"]), str(e["kind"]), str(e["detail"])))
        + "</tr>"
        for e in events
    )  # fmt: skip
    return f"<table class='pb-events'><tr>{head}</tr>{body}</table>"


def log_html(snap: Snapshot) -> str:
    lines = [f"{n.wall} {_note_html(n.status, n.detail)}" for n in reversed(snap.notes[-8:])]
    return "<br>".join(lines)


def build(bench: PageBench, doc: Document) -> None:
    """The Bokeh application's handler: a page for each new tab."""
    LivePage(bench, doc)
