"""The paper's comparison of controllers (Tables 2 and 3, Figs. 13-16), run on the bench.

Every entry (a firmware controller at its calibration defaults, or a tuned
gains set) runs ``paper-tracking`` and ``paper-disturbance`` in lock-step;
each run leaves its own trace and metrics.json, and the tables are taken from
those metrics.json files, so the comparison says nothing a run's own files do
not.  Beside each result: the paper's value, whether the run was clean (no
SAFE entry, no lost frame, the firmware still in RUN at the end), and the
evidence that explains a difference: the largest valve command and the share
of periods in which the valve was open at all (outside its dead band).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypedDict

from rich.console import Console
from rich.markup import escape
from rich.table import Table

from dbc.enums import CONTROLLER_NAMES, NodeState
from firmware_model.calibration import validate
from firmware_model.params import Params
from host.analysis.figures import plot_compare
from host.analysis.metrics import Series
from host.analysis.metrics_types import as_metrics
from host.analysis.summary import PAPER_TABLE2, PAPER_TABLE3_ISE
from host.analysis.verdict import Verdict, worst
from host.base.errors import BenchError, UsageError
from host.base.jsonfile import write_json
from host.base.outdir import writes_into
from host.bench import engines
from host.bench.lockstep import BenchOptions, BenchResult
from host.gains.files import load as load_gains
from host.gains.rules import explain
from host.scenarios.scenario import Scenario, load
from sim_bridge.params import PlantParams

PAPER_SCENARIOS = ("paper-tracking", "paper-disturbance")
DEFAULT_CONTROLLERS = ("ilc", "pid", "it2_fuzzy", "ts_observer")
PAPER_TABLE3_ORDER = ("ilc", "pid", "it2_fuzzy", "ts_observer")
"""Table 3's ranking, smallest disturbance ISE first."""

PARAM_PREFIX = {
    "ilc": "ilc_",
    "pid": "pid_",
    "learning_ilc": "lilc_",
    "it2_fuzzy": "it2_",
    "ts_observer": "tso_",
}
"""Which table rows belong to which controller (a tuned file is run with the laws it changes)."""

Progress = Callable[[int, int, str], None]
"""``progress(done, total, what)``."""


class CompareRow(TypedDict):
    """One run of the comparison as the tables use it (compare.json's ``runs``)."""

    scenario: str
    label: str
    controller: str
    tuned_from: str | None
    metrics_path: str
    trace_path: str
    rise_time_s: float | None
    overshoot_pct: float | None
    settling_time_s: float | None
    ise_m2s: float
    max_abs_error_m: float | None
    within_2mm: bool
    max_abs_valve_v: float | None
    valve_open_fraction: float | None
    safe_entries: int
    frames_lost: int
    clean: bool
    problems: list[str]
    verdict: str
    reasons: list[str]
    tracks: str | None


class Table2Row(TypedDict):
    """A row of Table 2 (paper-tracking) beside the paper's figures."""

    label: str
    rise_time_s: float | None
    overshoot_pct: float | None
    settling_time_s: float | None
    ise_m2s: float
    clean: bool
    verdict: str
    paper: dict[str, float | None] | None


class Table3Row(TypedDict):
    """A row of Table 3 (paper-disturbance) beside the paper's ISE."""

    label: str
    ise_m2s: float
    max_abs_error_m: float | None
    clean: bool
    verdict: str
    paper_ise_m2s: float | None


class Ordering(TypedDict):
    """Table 3's ranking beside the measured one."""

    paper: list[str]
    measured: list[str]
    ties: list[list[str]]
    reproduced: bool


class EntryJson(TypedDict):
    label: str
    controller: str
    tuned_from: str | None


class CompareReport(TypedDict):
    """compare.json."""

    scenarios: list[str]
    entries: list[EntryJson]
    bench_engine: dict[str, str | None]
    dead_band_v: float
    runs: list[CompareRow]
    table2: list[Table2Row]
    table3: list[Table3Row]
    table3_ordering: Ordering | None
    plots: list[str]


@dataclass(frozen=True)
class Entry:
    """One column of the comparison: a controller and the calibration it starts from."""

    label: str
    controller: str
    gains: dict[str, int] = field(default_factory=dict)
    tuned_from: str | None = None


def default_entries(controllers: list[str]) -> list[Entry]:
    """Each controller at the table's defaults (the paper's gains)."""
    unknown = [c for c in controllers if c not in CONTROLLER_NAMES]
    if unknown:
        raise UsageError(
            f"--controllers: unknown {', '.join(unknown)} (known: {', '.join(CONTROLLER_NAMES)})"
        )
    return [Entry(c, c) for c in controllers]


def tuned_entries(spec: str) -> list[Entry]:
    """Entries for ``FILE`` or ``FILE:CONTROLLER`` (a ``pneubench gains save`` file).

    Without ``:CONTROLLER`` the set runs with each controller whose own
    parameters it changes from the defaults.
    """

    path, controller = spec, None
    head, sep, tail = spec.rpartition(":")
    if sep and tail in CONTROLLER_NAMES:
        path, controller = head, tail
    raw = load_gains(path)
    defaults = Params().as_dict()
    gains = {k: v for k, v in raw.items() if v != defaults[k]}
    if controller is not None:
        chosen = [controller]
    else:
        chosen = [
            c for c, prefix in PARAM_PREFIX.items() if any(k.startswith(prefix) for k in gains)
        ]
    if not chosen:
        raise UsageError(
            f"--include-tuned {path}: no controller's parameters differ from the defaults "
            "(name one: FILE:CONTROLLER)"
        )
    name = Path(path).stem
    return [Entry(f"{c} ({name})", c, gains, str(path)) for c in chosen]


@writes_into("out_dir")
def run_compare(
    entries: list[Entry],
    out_dir: Path,
    *,
    scenarios: tuple[str, ...] = PAPER_SCENARIOS,
    duration_s: float | None = None,
    progress: Progress | None = None,
    engine: str = engines.DEFAULT,
    firmware: str | None = None,
) -> CompareReport:
    """Run every entry on every scenario; write each run's files and ``compare.json``.

    ``engine``, ``firmware``: the bench engine (:func:`host.bench.engines.resolve`).
    """

    labels = [e.label for e in entries]
    if len(set(labels)) != len(labels):
        raise UsageError(f"two entries share a label: {labels}")
    runs: list[CompareRow] = []
    curves: dict[str, dict[str, Series]] = {}
    payloads: dict[str, list[tuple[float, float]]] = {}
    total = len(entries) * len(scenarios)
    bases = {name: load(name, duration_s=duration_s) for name in scenarios}
    planned = [
        (
            name,
            entry,
            base.replace(controller=entry.controller, gains={**base.gains, **entry.gains}),
        )
        for name, base in bases.items()
        for entry in entries
    ]
    for _, entry, sc in planned:  # every set checked before anything runs
        _check_gains(sc, entry)
    for name, base in bases.items():
        payloads[name] = list(base.payload)
    bench = engines.resolve(engine, firmware, BenchOptions(scenario=planned[0][2], out_dir=out_dir))
    engines.say(bench)
    for name, entry, sc in planned:
        if progress is not None:
            progress(len(runs), total, f"{name}: {entry.label}")
        run_dir = out_dir / f"{name}-{_slug(entry.label)}"
        opts = BenchOptions(scenario=sc, out_dir=run_dir, plots=False, firmware=bench.firmware)
        res = engines.run(opts, bench.engine)
        row, series = _run_row(name, entry, res)
        runs.append(row)
        curves.setdefault(name, {})[entry.label] = series
    if progress is not None:
        progress(total, total, "done")

    plots = plot_compare(curves, payloads, out_dir)
    result: CompareReport = {
        "scenarios": list(scenarios),
        "entries": [
            {"label": e.label, "controller": e.controller, "tuned_from": e.tuned_from}
            for e in entries
        ],
        "bench_engine": bench.as_json(),
        "dead_band_v": _dead_band_v(),
        "runs": runs,
        "table2": _table2(runs),
        "table3": _table3(runs),
        "table3_ordering": _ordering(runs),
        "plots": [str(p) for p in plots],
    }
    write_json(out_dir / "compare.json", result)
    return result


def _check_gains(sc: Scenario, entry: Entry) -> None:
    values = Params(**sc.gains)
    rejection = validate(values)
    if rejection is not None:
        raise UsageError(
            f"{entry.label}: the firmware would refuse this set: {explain(values, rejection)}"
        )


def _slug(label: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "-" for ch in label).strip("-")


def _dead_band_v() -> float:
    return float(PlantParams().dead_band_v)


def _run_row(scenario: str, entry: Entry, res: BenchResult) -> tuple[CompareRow, Series]:
    """One run as the tables use it (its metrics' figures, its health, its valve
    evidence) and the per-tick series its metrics came from, for the plots."""
    m, series = res.metrics, res.series
    if series is None:
        raise BenchError(f"{scenario} with {entry.label}: the run recorded no frames")
    states = [int(s) for s in series.state if not math.isnan(s)]
    safe = int(NodeState.SAFE)
    safe_entries = sum(1 for a, b in zip([-1, *states], states, strict=False) if b == safe != a)
    volts = [abs(v) for v in series.valve_v if not math.isnan(v)]
    band = _dead_band_v()
    problems = []
    if safe_entries:
        problems.append(f"SAFE entered {safe_entries}x")
    if m["frames_lost"]:
        problems.append(f"{m['frames_lost']} frames lost")
    if any(m["ticks_missing"].values()):
        problems.append("ticks missing")
    if m["nodes"]["firmware"]["state"] != "RUN":
        problems.append(f"firmware ended in {m['nodes']['firmware']['state']}")
    if m.get("interrupted"):
        problems.append("interrupted")
    row: CompareRow = {
        "scenario": scenario,
        "label": entry.label,
        "controller": entry.controller,
        "tuned_from": entry.tuned_from,
        "metrics_path": str(res.metrics_path),
        "trace_path": str(res.trace_path),
        "rise_time_s": m["rise_time_s"],
        "overshoot_pct": m["overshoot_pct"],
        "settling_time_s": m["settling_time_s"],
        "ise_m2s": m["ise_m2s"],
        "max_abs_error_m": m["max_abs_error_m"],
        "within_2mm": m["within_2mm"],
        "max_abs_valve_v": round(max(volts), 4) if volts else None,
        "valve_open_fraction": round(sum(v > band for v in volts) / len(volts), 4)
        if volts
        else None,
        "safe_entries": safe_entries,
        "frames_lost": m["frames_lost"],
        "clean": not problems,
        "problems": problems,
        "verdict": m["verdict"],
        "reasons": [
            f"{c['name']}: {c['detail']}"
            for c in m["judgement"]["checks"]
            if c["verdict"] != "PASS"
        ],
        "tracks": tracking_words(m),
    }
    return row, series


def tracking_words(m: Mapping[str, object]) -> str | None:
    """ "does not track: ..." when a step's 90 % level is never reached (the law barely moves
    the rod), in the row's own words; None when every step was followed."""
    m = as_metrics(m)
    steps = m.get("steps") or []
    lost = [st for st in steps if st.get("rise_time_s") is None]
    if not lost:
        return None
    worst = max(float(st.get("max_abs_error_second_half_m") or 0.0) for st in lost)
    return (
        f"does not track: {len(lost)} of {len(steps)} steps never reach 90 % of their "
        f"change, up to {worst * 1e3:.1f} mm from the setpoint in a step's second half"
    )


def _table2(runs: list[CompareRow]) -> list[Table2Row]:
    rows: list[Table2Row] = []
    for r in runs:
        if r["scenario"] != "paper-tracking":
            continue
        paper = PAPER_TABLE2.get(r["controller"]) if r["tuned_from"] is None else None
        rows.append(
            {
                "label": r["label"],
                "rise_time_s": r["rise_time_s"],
                "overshoot_pct": r["overshoot_pct"],
                "settling_time_s": r["settling_time_s"],
                "ise_m2s": r["ise_m2s"],
                "clean": r["clean"],
                "verdict": r["verdict"],
                "paper": None
                if paper is None
                else dict(
                    zip(
                        ("rise_time_s", "overshoot_pct", "settling_time_s", "ise_m2s"),
                        paper,
                        strict=True,
                    )
                ),
            }
        )
    return rows


def _table3(runs: list[CompareRow]) -> list[Table3Row]:
    return [
        {
            "label": r["label"],
            "ise_m2s": r["ise_m2s"],
            "max_abs_error_m": r["max_abs_error_m"],
            "clean": r["clean"],
            "verdict": r["verdict"],
            "paper_ise_m2s": PAPER_TABLE3_ISE.get(r["controller"])
            if r["tuned_from"] is None
            else None,
        }
        for r in runs
        if r["scenario"] == "paper-disturbance"
    ]


def _ordering(runs: list[CompareRow]) -> Ordering | None:
    """Table 3's ranking beside the measured one, over the paper's four controllers at defaults."""
    ise = {
        r["controller"]: r["ise_m2s"]
        for r in runs
        if r["scenario"] == "paper-disturbance" and r["tuned_from"] is None
    }
    if not all(c in ise for c in PAPER_TABLE3_ORDER):
        return None
    measured = sorted(PAPER_TABLE3_ORDER, key=lambda c: ise[c])
    ties = [
        [a, b]
        for a, b in zip(measured, measured[1:], strict=False)
        if math.isclose(ise[a], ise[b], rel_tol=1e-3)
    ]
    return {
        "paper": list(PAPER_TABLE3_ORDER),
        "measured": measured,
        "ties": ties,
        "reproduced": measured == list(PAPER_TABLE3_ORDER) and not ties,
    }


def verdict_of(result: CompareReport) -> Verdict:
    """The comparison's verdict: the worst of its rows' (each judged on its scenario's
    declared expectations)."""
    return worst(Verdict.parse(r["verdict"]) for r in result["runs"])


def print_tables(result: CompareReport, console: Console | None = None) -> None:
    """Tables 2 and 3 beside the paper's values, each row its verdict (80 columns)."""
    console = console or Console()

    def fmt(x: object, spec: str) -> str:
        return "-" if x is None else format(x, spec)

    def pair(ours: object, paper: object, spec: str) -> str:
        return f"{fmt(ours, spec)}/{fmt(paper, 'g')}"

    t2 = Table(
        title="Table 2, paper-tracking (ours/paper)", box=None, pad_edge=False,
        title_justify="left",
    )  # fmt: skip
    for col in ("controller", "rise s", "overshoot %", "2 % settle s", "ISE m^2 s", "verdict"):
        t2.add_column(escape(col), justify="left" if col == "controller" else "right")
    for row in result["table2"]:
        p = row["paper"] or {}
        t2.add_row(
            escape(row["label"]),
            pair(row["rise_time_s"], p.get("rise_time_s"), ".2f"),
            pair(row["overshoot_pct"], p.get("overshoot_pct"), ".1f"),
            pair(row["settling_time_s"], p.get("settling_time_s"), ".2f"),
            pair(row["ise_m2s"], p.get("ise_m2s"), ".3g"),
            _styled(row["verdict"]),
        )
    console.print(t2)
    t3 = Table(
        title="Table 3, paper-disturbance (ours/paper)", box=None, pad_edge=False,
        title_justify="left",
    )  # fmt: skip
    for col in ("controller", "ISE m^2 s", "peak |error| mm", "verdict"):
        t3.add_column(escape(col), justify="left" if col == "controller" else "right")
    for row3 in result["table3"]:
        err = row3["max_abs_error_m"]
        t3.add_row(
            escape(row3["label"]),
            pair(row3["ise_m2s"], row3["paper_ise_m2s"], ".3g"),
            fmt(None if err is None else err * 1e3, ".2f"),
            _styled(row3["verdict"]),
        )
    console.print(t3)
    order = result["table3_ordering"]
    if order is not None:
        said = "reproduced" if order["reproduced"] else "NOT reproduced"
        ties = "".join(f"; {a} and {b} tie" for a, b in order["ties"])
        console.print(
            f"Table 3 ordering {said}: paper {' < '.join(order['paper'])}, "
            f"here {' < '.join(order['measured'])}{ties}"
        )
    for r in result["runs"]:
        head = f"{r['scenario']}, {r['label']}"
        if r.get("tracks"):
            console.print(escape(f"{head}: {r['tracks']}"))
        if r["valve_open_fraction"] is not None and r["valve_open_fraction"] == 0:
            console.print(
                f"{head}: the valve never left its dead band "
                f"(+-{result['dead_band_v']:.2f} V; largest command {r['max_abs_valve_v']:.3f} V)"
            )
        reasons = r.get("reasons") or []
        if reasons:
            more = f" (and {len(reasons) - 1} more)" if len(reasons) > 1 else ""
            console.print(escape(f"{head}: {r['verdict']}: {reasons[0]}{more}"))


def _styled(verdict: str) -> str:
    style = {"PASS": "green", "FAIL": "red", "INCONCLUSIVE": "yellow"}.get(verdict, "red")
    return f"[{style}]{verdict}[/{style}]"
