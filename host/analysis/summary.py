"""The printed summary of a run: its verdict first, then the paper's table, steps, events, trials.

:func:`print_learning` adds ``pneubench learn``'s goals after it.

What is printed comes from metrics.json alone (``run`` and ``report`` print
the same for the same trace).  The paper's numbers are shown only where the
paper has the test: Table 2 beside paper-tracking, Table 3 beside
paper-disturbance, chosen by the scenario's name (from the run, or from the
trace's EXPERIMENT_INFO frames); nothing beside any other scenario.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, cast

from rich.console import Console
from rich.markup import escape
from rich.table import Table

from host.analysis.events import KIND_TEXT, PROBLEMS
from host.analysis.metrics_types import CheckRecord, EventRecord, LearnReport, Metrics, as_metrics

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
PAPER_TESTS = {"paper-tracking": "Table 2", "paper-disturbance": "Table 3"}
"""The scenarios the paper has, and the table each is compared with."""

TRIAL_ROWS = 12
"""At most this many trials are listed (first, evenly spaced, last)."""


def _fmt(x: object, spec: str) -> str:
    return "-" if x is None else format(x, spec)


def scenario_name(m: Mapping[str, object]) -> str | None:
    """The run's scenario: as the runner named it, else as the trace's EXPERIMENT_INFO did."""
    m = as_metrics(m)
    exp = m.get("experiment")
    return m.get("scenario") or (exp.get("name") if exp else None)


def title(m: Mapping[str, object]) -> str:
    m = as_metrics(m)
    ctrl = m.get("controller") or "controller unknown"
    clock = {"lockstep": "lock-step", "realtime": "real time"}.get(
        m.get("clock") or "", "from its trace"
    )
    if m.get("processes"):
        clock += ", one process per node"
    return f"{scenario_name(m) or 'unnamed scenario'}: {ctrl.upper()} ({clock})"


def _console(console: Console | None) -> Console:
    """The console given, or one to the terminal's width (100 columns into a file or pipe)."""
    if console is not None:
        return console
    console = Console()
    return console if console.is_terminal else Console(width=100)


def print_summary(m: Mapping[str, object], console: Console | None = None) -> None:
    """Print the summary (to a terminal's width, or 100 columns into a file or pipe)."""
    m = as_metrics(m)
    console = _console(console)
    console.print(f"[bold]{escape(title(m))}[/bold]")
    _verdict(m, console)
    _paper_table(m, console)
    _steps(m, console)
    _events(m, console)
    _trials(m, console)
    _frames(m, console)
    _measurement(m, console)
    if m.get("processes"):
        print_timing(m, console)


VERDICT_STYLE = {"PASS": "bold green", "FAIL": "bold red", "INCONCLUSIVE": "bold yellow"}


def verdict_lines(m: Mapping[str, object]) -> list[tuple[str, str]]:
    """The verdict as (style, text) lines: the verdict and its first reason first, then
    the other reasons, then the notes (observed, not declared: never judged)."""
    m = as_metrics(m)
    j = m.get("judgement")
    checks: list[CheckRecord] = (j.get("checks") if j else None) or []
    notes: list[CheckRecord] = (j.get("notes") if j else None) or []
    verdict = j.get("verdict") if j else None
    lines: list[tuple[str, str]] = []
    if verdict is None:
        lines.append(("bold", "described, not judged (report --describe)"))
    else:
        bad = [c for c in checks if c["verdict"] != "PASS"]
        style = VERDICT_STYLE.get(verdict, "bold red")
        if not bad:
            names = "; ".join(c["name"] for c in checks)
            if len(checks) > 2 or len(names) > 80:
                names = f"{len(checks)} of {len(checks)} expectations met"
            lines.append((style, f"{verdict}: {names}"))
            if len(checks) > 2:
                lines += [("", f"  met: {c['name']}") for c in checks]
        else:
            lines.append((style, f"{verdict}: {_reason(bad[0])}"))
            lines += [("", f"  also {c['verdict']}: {_reason(c)}") for c in bad[1:]]
            met = [c["name"] for c in checks if c["verdict"] == "PASS"]
            if met:
                lines.append(("", f"  met: {'; '.join(met)}"))
    for c in notes:  # an observation against a limit says whether it held; the rest inform
        seen = ("yes" if c["verdict"] == "PASS" else "no") if c.get("limit") else ""
        said = f"{seen} ({c['detail']})" if seen else c["detail"]
        lines.append(("dim", f"  note, not judged: {c['name']}: {said}"))
    return lines


def _reason(c: CheckRecord) -> str:
    return f"{c['name']}: {c['detail']}" if c.get("detail") else c["name"]


def _verdict(m: Metrics, console: Console) -> None:
    for style, text in verdict_lines(m):
        console.print(f"[{style}]{escape(text)}[/{style}]" if style else escape(text))


def paper_rows(m: Mapping[str, object]) -> tuple[str | None, list[tuple[str, str, str | None]]]:
    """The run's figures beside the paper's: the paper's table (None if it has not this test)
    and rows of (metric, this run, the paper's value or None); the live page shows the same."""
    m = as_metrics(m)
    ctrl = m.get("controller") or "?"
    table_name = PAPER_TESTS.get(scenario_name(m) or "")
    paper2 = PAPER_TABLE2.get(ctrl) if table_name == "Table 2" else None
    rows = [
        ("rise time (10-90 %) [s]", _fmt(m.get("rise_time_s"), ".3f"), paper2 and paper2[0]),
        ("overshoot [%]", _fmt(m.get("overshoot_pct"), ".1f"), paper2 and paper2[1]),
        ("2 % settling [s]", _fmt(m.get("settling_time_s"), ".3f"), paper2 and paper2[2]),
        (
            "ISE [m^2 s]",
            _fmt(m.get("ise_m2s"), ".3g"),
            paper2[3]
            if paper2
            else PAPER_TABLE3_ISE.get(ctrl)
            if table_name == "Table 3"
            else None,
        ),
    ]
    err = m.get("max_abs_error_m")
    label = "max |error|, 2nd half of each step [mm]" if m.get("steps") else "max |error| [mm]"
    rows.append((label, _fmt(None if err is None else err * 1e3, ".2f"), None))
    out = [(name, ours, None if ref is None else f"{ref:g}") for name, ours, ref in rows]
    return table_name, out


def _paper_table(m: Metrics, console: Console) -> None:
    ctrl = m.get("controller") or "?"
    table_name, rows = paper_rows(m)
    table = Table(box=None, pad_edge=False)
    table.add_column("metric")
    table.add_column("this run", justify="right")
    if table_name:
        table.add_column(f"paper {table_name} ({ctrl.upper()})", justify="right")
    for name, ours, ref in rows:
        cells = [escape(name), ours]
        if table_name:
            cells.append("-" if ref is None else ref)
        table.add_row(*cells)
    console.print(table)


def _steps(m: Metrics, console: Console) -> None:
    steps = m.get("steps") or []
    if not steps:  # the +-2 mm observation is in the verdict's lines (a check or a note)
        return
    table = Table(title="steps", box=None, pad_edge=False, title_justify="left")
    for col in (
        "t [s]",
        "step [m]",
        "rise [s]",
        "overshoot [%]",
        "2 % settle [s]",
        "max|e| [mm]",
        "+-2 mm",
    ):
        table.add_column(escape(col), justify="right")
    for st in steps:
        e2 = st.get("max_abs_error_second_half_m")
        ok = st.get("within_2mm")
        table.add_row(
            f"{st['t_s']:.2f}",
            f"{st['from_m']:.3f}->{st['to_m']:.3f}",
            _fmt(st.get("rise_time_s"), ".2f"),
            _fmt(st.get("overshoot_pct"), ".1f"),
            _fmt(st.get("settling_time_s"), ".2f"),
            _fmt(None if e2 is None else e2 * 1e3, ".2f"),
            "[green]yes[/green]" if ok else "[red]no[/red]",
        )
    console.print(table)


def _events(m: Metrics, console: Console) -> None:
    events = m.get("events") or []
    if not events:
        console.print("events: none")
        return
    by_kind: dict[str, list[EventRecord]] = {}
    for e in events:
        by_kind.setdefault(e["kind"], []).append(e)
    console.print("events:")
    for kind, items in by_kind.items():
        first = items[0]
        colour = "red" if kind in PROBLEMS else "default"
        more = f" (and {len(items) - 1} more)" if len(items) > 1 else ""
        console.print(
            f"  [{colour}]{escape(KIND_TEXT.get(kind, kind))}: {len(items)}[/{colour}]"
            f", first at {first['t_s']:.2f} s ({escape(first['node'])}): "
            f"{escape(first['detail'])}{more}"
        )


def _trials(m: Metrics, console: Console) -> None:
    trials = m.get("trials") or []
    if len(trials) < 2:
        return
    n = len(trials)
    picks = sorted(
        {round(i * (n - 1) / (TRIAL_ROWS - 1)) for i in range(TRIAL_ROWS)}
        if n > TRIAL_ROWS
        else range(n)
    )
    table = Table(
        title=f"learning curve ({n} trials)", box=None, pad_edge=False, title_justify="left"
    )
    for col in ("trial", "RMS error [mm]", "max |error| [mm]", "ISE [m^2 s]"):
        table.add_column(escape(col), justify="right")
    for i in picks:
        tr = trials[i]
        table.add_row(
            str(tr["trial"]),
            f"{tr['rms_error_m'] * 1e3:.2f}",
            f"{tr['max_abs_error_m'] * 1e3:.2f}",
            f"{tr['ise_m2s']:.3g}",
        )
    console.print(table)


def _frames(m: Metrics, console: Console) -> None:
    line = f"frames logged {m.get('frames_logged')}, lost {m.get('frames_lost')}"
    if m.get("realtime_factor") is not None:
        line += f"; {m['realtime_factor']:.1f}x real time"
    if m.get("clock") == "realtime":
        line += f"; deadline misses {m.get('deadline_misses')}"
    console.print(line)


def _measurement(m: Metrics, console: Console) -> None:
    """The XCP DAQ's line: what was measured, its frames per second and bus load."""
    meas = m.get("measurement")
    if not meas:
        return
    lists = ", ".join(
        f"{lst['name']} {lst['dtos_per_sample'] or '?'} DTO(s) x {lst['samples']} samples"
        for lst in meas.get("lists", [])
    )
    bus = meas.get("bus_load_pct")
    line = (
        f"XCP DAQ of {len(meas.get('variables', []))} variables ({lists}): "
        f"{meas.get('daq_frames_per_s', 0):g} frames/s, "
        f"{meas.get('daq_bus_load_pct', 0):g} % of {meas.get('bitrate', 0) / 1000:g} kbit/s"
    )
    if bus is not None:
        line += f" (whole bus {bus:g} %)"
    if meas.get("dtos_sent") is not None:
        line += f"; DTOs sent {meas['dtos_sent']}, decoded {meas.get('dtos_received')}"
    if meas.get("pid_integrator_at_clamp_s") is not None:
        line += f"; PID integrator at its clamp {meas['pid_integrator_at_clamp_s']:g} s"
    console.print(escape(line))


def print_timing(m: Mapping[str, object], console: Console) -> None:
    """Per node: period error, overruns, reply latency; the bus's round trip."""
    m = as_metrics(m)
    timing = cast("dict[str, Any]", m.get("timing") or {})  # free-form JSON to the types
    table = Table(title=f"timing across processes (firmware trigger {m.get('firmware_trigger')})")
    for col in (
        "node",
        "period error p50 / p99 / max [ms]",
        "overruns",
        "reply latency p50 / p99 [ms]",
        "missing / late frames",
    ):
        table.add_column(escape(col), justify="left" if col == "node" else "right")

    def trio(d: Mapping[str, float] | None, keys: tuple[str, ...]) -> str:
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
    _sides(m, console)


def _sides(m: Metrics, console: Console) -> None:
    """What scheduling the nodes got, and which side made the late frames and misses late."""
    # scheduling, timing, machine: free-form JSON to the types (no TypedDicts of their own yet)
    sched = cast("dict[str, Any]", m.get("scheduling") or {})
    if sched.get("note"):
        console.print(f"scheduling: {escape(sched['note'])}")
    timing = cast("dict[str, Any]", m.get("timing") or {})
    if "missed_by" not in timing:
        return
    sides = timing.get("sides") or {}
    if not sides:
        console.print("late frames: none; deadline misses in the scenario: none")
    else:
        parts = [
            f"{side} {v['late_frames']} late frame(s), {v['deadline_misses']} deadline miss(es)"
            for side, v in sides.items()
        ]
        console.print(f"missed by: {escape('; '.join(parts))}")
        first = (timing.get("late_frames") or [None])[0]
        if first:
            console.print(
                f"  first: {escape(first['frame'])} {escape(first['what'])} at the "
                f"{escape(first['at'])} at {first['t_s']:.2f} s: {escape(first['cause'])}"
            )
    load = m.get("load_average")
    machine = cast("dict[str, Any]", m.get("machine") or {})
    if load:
        steal = machine.get("steal_s")
        extra = f"; the hypervisor took {steal:.2f} s of CPU (steal)" if steal else ""
        preempt = machine.get("kernel_preemption")
        if preempt in ("none", "voluntary"):
            extra += (
                f"; kernel preemption {preempt}: a real-time process can wait for kernel "
                "work on its CPU"
            )
        console.print(f"load average {', '.join(f'{x:g}' for x in load)}{extra}")


def _learning_bench(report: LearnReport, console: Console) -> None:
    """Across processes: the scheduling, the trials the bench disturbed, who froze what."""
    bench = report.get("bench")
    if not bench:
        return
    console.print(f"scheduling: {escape(str(bench.get('scheduling')))}")
    disturbed = bench.get("disturbed_trials") or []
    frac = bench.get("disturbed_fraction")
    share = f" ({frac * 100:.0f} %)" if frac is not None else ""
    console.print(
        f"trials disturbed by the bench: {len(disturbed)} of {report['trials']}{share}"
        + (f": {', '.join(map(str, disturbed[:20]))}" if disturbed else "")
        + (" ..." if len(disturbed) > 20 else "")
        + "; the goals are judged on the others"
    )
    by_bench, by_fw = bench.get("frozen_by_bench") or [], bench.get("frozen_by_firmware") or []
    console.print(
        f"frozen by the bench's late frames: {len(by_bench)}; frozen by the firmware's own "
        f"rules in undisturbed trials: {len(by_fw)}"
        + (f" ({', '.join(map(str, by_fw))})" if by_fw else "")
    )
    first = next(iter((bench.get("disturbed_why") or {}).items()), None)
    if first:
        console.print(f"  first: trial {first[0]}: {escape(first[1])}")


def print_learning(report: LearnReport, console: Console | None = None) -> None:
    """``pneubench learn``'s goals beside the measured figures (learn.json), and what they say."""
    console = _console(console)
    firmware: Mapping[str, object] = report.get("firmware_learning") or {}
    frozen = report.get("frozen_trials") or []
    console.print(
        f"learning ILC: {report['trials']} trials of {report['trial_samples']} samples"
        + (
            f", payload {report['payload_kg']:g} kg (designed on {report['design_payload_kg']:g})"
            if report.get("robust")
            else ""
        )
        + f"; stored trial updated {firmware.get('updates', '-')} times, frozen on "
        + (f"trials {', '.join(map(str, frozen))}" if frozen else "no trial")
    )
    _learning_bench(report, console)
    table = Table(title="learning goals", box=None, pad_edge=False, title_justify="left")
    for col in ("goal", "measured", "met"):
        table.add_column(col)
    for g in report["goals"]:
        met = g["met"]
        cell = (
            "[green]yes[/green]"
            if met
            else "[yellow]not evaluated[/yellow]"
            if met is None
            else "[red]no[/red]"
        )
        table.add_row(escape(g["goal"]), escape(g["measured"]), cell)
    console.print(table)
