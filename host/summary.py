"""The printed summary of a run, in the shape of the paper's Tables 2 and 3."""

from __future__ import annotations

from typing import Any

from rich.console import Console
from rich.markup import escape
from rich.table import Table

PAPER_TABLE2: dict[str, tuple[float, float, float | None, float]] = {
    # controller: rise time s, overshoot %, 2 % settling s, ISE m^2 s
    "ilc": (0.2, 13.5, 0.52, 0.0044),
    "pid": (0.26, 0.0, 0.46, 0.0049),
    "it2_fuzzy": (0.24, 0.0, 0.35, 0.0048),
    "ts_observer": (0.38, 0.0, None, 0.0081),  # "could not achieve the required precision"
}
PAPER_TABLE3_ISE: dict[str, float] = {
    "ilc": 2.6e-5,
    "pid": 3.3e-4,
    "it2_fuzzy": 3.8e-4,
    "ts_observer": 9.2e-4,
}


def _fmt(x: Any, spec: str) -> str:
    return "-" if x is None else format(x, spec)


def print_summary(m: dict[str, Any], console: Console | None = None) -> None:
    console = console or Console()
    ctrl = m.get("controller") or "?"
    table = Table(title=f"{m.get('scenario')}: {ctrl} ({m.get('clock', 'lockstep')})")
    table.add_column("metric")
    table.add_column("this run", justify="right")
    disturbance = m.get("scenario") == "paper-disturbance"
    paper = None if disturbance else PAPER_TABLE2.get(ctrl)
    label = "paper Table 3" if disturbance else "paper Table 2"
    table.add_column(f"{label} ({ctrl.upper()})", justify="right")
    rows = [
        ("rise time (10-90 %) [s]", _fmt(m.get("rise_time_s"), ".3f"), paper and paper[0]),
        ("overshoot [%]", _fmt(m.get("overshoot_pct"), ".1f"), paper and paper[1]),
        ("2 % settling [s]", _fmt(m.get("settling_time_s"), ".3f"), paper and paper[2]),
        ("ISE [m^2 s]", _fmt(m.get("ise_m2s"), ".3g"), paper and paper[3]),
    ]
    if disturbance and ctrl in PAPER_TABLE3_ISE:
        rows[-1] = (rows[-1][0], rows[-1][1], PAPER_TABLE3_ISE[ctrl])
    for name, ours, ref in rows:
        table.add_row(escape(name), ours, "-" if ref is None else f"{ref:g}")
    table.add_row("within +-2 mm after every step", str(m.get("within_2mm")), "yes")
    table.add_row(
        escape("max |error| after settling [mm]"),
        _fmt(None if m.get("max_abs_error_m") is None else m["max_abs_error_m"] * 1e3, ".2f"),
        "2",
    )
    table.add_row("frames logged / lost", f"{m.get('frames_logged')} / {m.get('frames_lost')}", "")
    if "realtime_factor" in m:
        table.add_row("realtime factor", _fmt(m.get("realtime_factor"), ".1f"), "")
        table.add_row("deadline misses", str(m.get("deadline_misses")), "")
    console.print(table)
    if m.get("processes"):
        print_timing(m, console)


def print_timing(m: dict[str, Any], console: Console) -> None:
    """Per node: period error, overruns, reply latency; the bus's round trip."""
    timing = m.get("timing") or {}
    table = Table(title=f"timing across processes (firmware trigger {m.get('firmware_trigger')})")
    for col in (
        "node",
        "period error p50 / p99 / max [ms]",
        "overruns",
        "reply latency p50 / p99 [ms]",
        "missing / late frames",
    ):
        table.add_column(col, justify="left" if col == "node" else "right")

    def trio(d: dict[str, Any] | None, keys: tuple[str, ...]) -> str:
        return "-" if not d else " / ".join(f"{d[k]:.2f}" for k in keys)

    for node in ("plant", "firmware", "host"):
        t = timing.get(node)
        if not t:
            table.add_row(node, "no figures", "", "", "")
            continue
        missing = sum(v for k, v in t.items() if k.startswith("missing_"))
        late = sum(v for k, v in t.items() if k.startswith("late_"))
        table.add_row(
            node,
            trio(t.get("period_error_ms"), ("p50", "p99", "max")),
            str(t.get("overruns")),
            trio(t.get("reply_latency_ms"), ("p50", "p99")),
            f"{missing} / {late}",
        )
    table.add_row(
        "bus (trace)", "", "", trio(timing.get("bus_reply_latency_ms"), ("p50", "p99")), ""
    )
    console.print(table)
    for kill in m.get("kills", []):
        console.print(f"SIGKILL {kill['node']} at t = {kill['t_s']:.2f} s")
