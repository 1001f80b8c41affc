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
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dbc.enums import CONTROLLER_NAMES, NodeState
from firmware_model.calibration import validate
from firmware_model.params import Params
from host.analysis.figures import plot_compare
from host.analysis.metrics import Series
from host.analysis.summary import PAPER_TABLE2, PAPER_TABLE3_ISE
from host.bench.lockstep import BenchOptions, BenchResult
from host.bench.lockstep import run as bench_run
from host.errors import BenchError, UsageError
from host.gains.files import load as load_gains
from host.gains.rules import explain
from host.jsonfile import write_json
from host.scenario import load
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


def run_compare(
    entries: list[Entry],
    out_dir: Path,
    *,
    scenarios: tuple[str, ...] = PAPER_SCENARIOS,
    duration_s: float | None = None,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Run every entry on every scenario; write each run's files and ``compare.json``."""

    labels = [e.label for e in entries]
    if len(set(labels)) != len(labels):
        raise UsageError(f"two entries share a label: {labels}")
    runs: list[dict[str, Any]] = []
    curves: dict[str, dict[str, Any]] = {}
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
    for name, entry, sc in planned:
        if progress is not None:
            progress(len(runs), total, f"{name}: {entry.label}")
        run_dir = out_dir / f"{name}-{_slug(entry.label)}"
        res = bench_run(BenchOptions(scenario=sc, out_dir=run_dir, plots=False))
        row, series = _run_row(name, entry, res)
        runs.append(row)
        curves.setdefault(name, {})[entry.label] = series
    if progress is not None:
        progress(total, total, "done")

    plots = plot_compare(curves, payloads, out_dir)
    result = {
        "scenarios": list(scenarios),
        "entries": [
            {"label": e.label, "controller": e.controller, "tuned_from": e.tuned_from}
            for e in entries
        ],
        "dead_band_v": _dead_band_v(),
        "runs": runs,
        "table2": _table2(runs),
        "table3": _table3(runs),
        "table3_ordering": _ordering(runs),
        "plots": [str(p) for p in plots],
    }
    write_json(out_dir / "compare.json", result)
    return result


def _check_gains(sc: Any, entry: Entry) -> None:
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


def _run_row(scenario: str, entry: Entry, res: BenchResult) -> tuple[dict[str, Any], Series]:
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
    row = {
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
    }
    return row, series


def _table2(runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    rows = []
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


def _table3(runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [
        {
            "label": r["label"],
            "ise_m2s": r["ise_m2s"],
            "max_abs_error_m": r["max_abs_error_m"],
            "clean": r["clean"],
            "paper_ise_m2s": PAPER_TABLE3_ISE.get(r["controller"])
            if r["tuned_from"] is None
            else None,
        }
        for r in runs
        if r["scenario"] == "paper-disturbance"
    ]


def _ordering(runs: list[dict[str, Any]]) -> dict[str, Any] | None:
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


def print_tables(result: dict[str, Any], console: Any = None) -> None:
    """Tables 2 and 3 beside the paper's values (rich)."""
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    console = console or Console()

    def fmt(x: Any, spec: str) -> str:
        return "-" if x is None else format(x, spec)

    def status(row: dict[str, Any]) -> str:
        return "ok" if row["clean"] else "NOT CLEAN"

    t2 = Table(title="Table 2: tracking (paper-tracking); ours / paper")
    for col in (
        "controller",
        "rise [s]",
        "overshoot [%]",
        "2 % settling [s]",
        "ISE [m^2 s]",
        "run",
    ):
        t2.add_column(escape(col), justify="left" if col == "controller" else "right")
    for row in result["table2"]:
        p = row["paper"] or {}
        t2.add_row(
            row["label"],
            f"{fmt(row['rise_time_s'], '.2f')} / {fmt(p.get('rise_time_s'), 'g')}",
            f"{fmt(row['overshoot_pct'], '.1f')} / {fmt(p.get('overshoot_pct'), 'g')}",
            f"{fmt(row['settling_time_s'], '.2f')} / {fmt(p.get('settling_time_s'), 'g')}",
            f"{fmt(row['ise_m2s'], '.3g')} / {fmt(p.get('ise_m2s'), 'g')}",
            status(row),
        )
    console.print(t2)
    t3 = Table(title="Table 3: disturbance rejection (paper-disturbance); ours / paper")
    for col in ("controller", "ISE [m^2 s]", "peak |error| [mm]", "run"):
        t3.add_column(escape(col), justify="left" if col == "controller" else "right")
    for row in result["table3"]:
        err = row["max_abs_error_m"]
        t3.add_row(
            row["label"],
            f"{fmt(row['ise_m2s'], '.3g')} / {fmt(row['paper_ise_m2s'], 'g')}",
            fmt(None if err is None else err * 1e3, ".2f"),
            status(row),
        )
    console.print(t3)
    order = result["table3_ordering"]
    if order is not None:
        verdict = "reproduced" if order["reproduced"] else "NOT reproduced"
        ties = "".join(f"; {a} and {b} tie" for a, b in order["ties"])
        console.print(
            f"Table 3 ordering {verdict}: paper {' < '.join(order['paper'])}, "
            f"here {' < '.join(order['measured'])}{ties}"
        )
    for r in result["runs"]:
        if r["valve_open_fraction"] is not None and r["valve_open_fraction"] == 0:
            console.print(
                f"{r['scenario']}, {r['label']}: the valve never left its dead band "
                f"(+-{result['dead_band_v']:.2f} V; largest command {r['max_abs_valve_v']:.3f} V)"
            )
        if not r["clean"]:
            console.print(f"{r['scenario']}, {r['label']}: {', '.join(r['problems'])}")
