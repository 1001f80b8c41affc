"""A faulted run beside the fault-free one: what was injected, detected, survived, and at what cost.

:func:`run_faults` runs a scenario twice on the in-process bench, with the
same seed: once clean, once with the faults on the nodes' bus connections
(:class:`host.bench.lockstep.NodeFaults`), and :func:`compare` reports, as plain data
(``faults.json``):

- ``injected``: what each fault did (frames dropped, delayed, corrupted,
  injected ...) and in how many windows;
- ``detected``: what the nodes counted beyond the clean run: frames refused
  by reason, dropped by kind, timeouts, transmit failures, re-arms; and the
  problem events of the run's verdict (:data:`host.analysis.events.PROBLEMS`:
  a silent node, a firmware that did not run, ...) beyond the clean run's;
- ``safe``: entries into SAFE, when, and for each the time since the run of
  consecutive periods the faults acted in that led to it began (a burst of
  three lost position frames: 30 ms), entries with no fault before them,
  and recoveries (SAFE to READY, counted in the faulted run: never negative);
- ``tracking``: ISE and largest error of both runs, and the largest
  difference between the two runs' rod positions;
- ``stale_ticks``: ticks at which the firmware's reported tracking error is
  neither the setpoint minus the position of that tick's own frames (as
  the trace, the bus beside the faults, has them) nor the previous tick's
  report (a held period): where it would have used old data
  (:func:`stale_ticks`).

The faults' windows are marked on ``faults.png`` (:mod:`host.studies.faults.plot`).

The experiment's verdict (:func:`judge_faults`, ``judgement`` and ``verdict`` in
faults.json; the command's exit status follows it) is on what the firmware promises under
faults, not on the faulted run's own expectations (a faulted run is not clean by design:
its verdict is a note, as is the fault-free run's): the fault-free run is clean; no tick used
old data; every SAFE entry had a fault before it; the firmware never entered FAULT.  The
time from the faults' onset to each SAFE entry is a note: the onset is the start of the
faults' consecutive periods, which dense faults make long before the frames stopped being
valid.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from functools import partial
from pathlib import Path
from typing import Any, TypedDict

from dbc import PERIOD_S
from dbc.enums import NodeState
from host.analysis.events import PROBLEMS
from host.analysis.metrics import Series
from host.analysis.metrics_types import Metrics, as_metrics
from host.analysis.verdict import Check, Judgement, Verdict, worst
from host.base.errors import BenchError, UsageError
from host.base.jsonfile import write_json
from host.base.outdir import writes_into
from host.bench.lockstep import BenchOptions, BenchResult, run
from host.interfaces.faultspec import FaultSpec
from host.scenarios.scenario import Scenario, initial_params
from host.studies.faults.plot import FaultWindow, plot_faults

SAFE = int(NodeState.SAFE)
READY = int(NodeState.READY)


class InjectedFault(TypedDict):
    """What one fault did over the run (summed over its node's connections)."""

    node: str
    windows: int
    injected: dict[str, int]
    affected_periods: list[list[int]]


class TimeToSafe(TypedDict):
    """Seconds from the start of the faults' run of periods to each SAFE entry."""

    max: float | None
    median: float | None
    each: list[float]


class SafeReport(TypedDict):
    """faults.json's ``safe``: the SAFE entries of both runs."""

    clean_entries: int
    entries: int
    entry_times_s: list[float]
    recoveries: int
    windows: int
    time_to_safe_s: TimeToSafe
    entries_without_fault_before: int
    final_state: object


class RunTracking(TypedDict):
    ise_m2s: float
    max_abs_error_m: float | None


class SettledError(TypedDict):
    clean: float | None
    faulted: float | None


class TrackingReport(TypedDict):
    """faults.json's ``tracking``: both runs' errors, and how far apart the rods went."""

    clean: RunTracking
    faulted: RunTracking
    settled_max_abs_error_m: SettledError
    max_position_difference_m: float | None


class FaultsReport(TypedDict, total=False):
    """faults.json (:func:`run_faults`): :func:`compare`'s keys, then the run's seed, clock,
    firmware, judgement, verdict and plot."""

    scenario: str
    controller: str
    duration_s: float
    faults: list[str]
    injected: dict[str, InjectedFault]
    detected: dict[str, dict[str, object]]
    safe: SafeReport
    tracking: TrackingReport
    stale_ticks: int
    windows: list[FaultWindow]
    runs: dict[str, str]
    seed: int
    clock: str
    firmware: str
    judgement: dict[str, object]
    verdict: str
    plot: str


@writes_into("out_dir")
def run_faults(
    scenario: Scenario,
    faults: tuple[FaultSpec, ...],
    *,
    seed: int,
    out_dir: Path,
    clock: str = "lockstep",
    plots: bool = True,
    progress: Callable[[int, int], None] | None = None,
    firmware: str = "python",
) -> FaultsReport:
    """Run clean and faulted; write ``clean/``, ``faulted/``, ``faults.json`` (and the plot).

    ``firmware``: the firmware both runs use (:mod:`host.bench.firmware`).
    """
    if not faults:
        raise UsageError("no fault given: --fault NAME[:key=value,...] or a [[fault]] table")
    out = Path(out_dir)
    both = partial(one_run, scenario, seed=seed, clock=clock, progress=progress, firmware=firmware)
    clean = both((), out_dir=out / "clean")
    faulted = both(faults, out_dir=out / "faulted")
    s_clean, s_fault = clean.series, faulted.series
    if s_clean is None or s_fault is None:
        raise BenchError(f"{scenario.name}: a run recorded no frames to compare")
    report = compare(scenario, clean, faulted, s_clean, s_fault)
    report["seed"] = seed
    report["clock"] = clock
    report["firmware"] = firmware
    verdict = judge_faults(scenario, report, clean.metrics, faulted.metrics)
    report["judgement"] = verdict.to_json()
    report["verdict"] = verdict.verdict.name
    if plots:
        report["plot"] = str(plot_faults(s_clean, s_fault, report, out))
    write_json(out / "faults.json", report)
    return report


def judge_faults(
    scenario: Scenario,
    report: FaultsReport,
    clean: Mapping[str, object],
    faulted: Mapping[str, object],
) -> Judgement:
    """What the firmware promises under faults, judged (the module docstring)."""
    clean, faulted = as_metrics(clean), as_metrics(faulted)  # the two runs' metrics.json
    params = initial_params(scenario)
    periods = max(params.fb_timeout_periods, params.sp_timeout_periods) + 1
    limit_s = round(periods * PERIOD_S, 6)
    safe = report["safe"]
    times = safe["time_to_safe_s"]
    baseline = [c for c in clean["judgement"]["checks"] if c["name"] == "clean run"]
    checks = [
        Check(
            "the fault-free run is clean",
            worst(Verdict.parse(c["verdict"]) for c in baseline),
            "; ".join(c["detail"] for c in baseline if c["verdict"] != "PASS") or "clean",
        ),
        _count("no tick used old data", report["stale_ticks"], "tick(s) used old data"),
        _count(
            "every SAFE entry had a fault before it",
            safe["entries_without_fault_before"],
            "SAFE entr(ies) with no fault in the period or the one before",
        ),
        _count(
            "the firmware never entered FAULT",
            sum(1 for e in faulted["events"] if e["kind"] == "fault"),
            "FAULT entr(ies)",
        ),
    ]
    onset = [
        Check(
            f"SAFE within {periods} periods of the faults' onset",
            Verdict.PASS
            if times["max"] is None or times["max"] <= limit_s + 1e-9
            else Verdict.FAIL,
            "no SAFE entry"
            if times["max"] is None
            else f"at most {times['max'] * 1e3:.0f} ms "
            f"after the onset (limit {limit_s * 1e3:.0f} ms: the longest timeout, "
            f"{periods - 1} periods, and one)",
            times["max"],
            f"<= {limit_s:g}",
            "s",
            note=True,  # from the start of the faults' consecutive periods: dense faults
        ),  # (one every period) make that onset long before the frames stopped being valid
    ]
    noted = [
        Check(
            f"the {name} run's own expectations" + (" (not clean by design)" if bad else ""),
            Verdict.parse(m["verdict"]) if m["verdict"] else Verdict.PASS,
            "; ".join(_failed(m)) or "met",
            limit="as declared",
            note=True,
        )
        for name, m, bad in (("fault-free", clean, False), ("faulted", faulted, True))
    ]
    return Judgement((*checks, *noted, *onset))


def _failed(m: Metrics) -> list[str]:
    return [
        f"{c['name']}: {c['detail']}" for c in m["judgement"]["checks"] if c["verdict"] != "PASS"
    ]


def _count(name: str, n: int, what: str) -> Check:
    return Check(name, Verdict.FAIL if n else Verdict.PASS, f"{n} {what}", float(n), "== 0")


def one_run(
    scenario: Scenario,
    faults: tuple[FaultSpec, ...],
    *,
    seed: int,
    out_dir: Path,
    clock: str = "lockstep",
    progress: Callable[[int, int], None] | None = None,
    firmware: str = "python",
) -> BenchResult:
    """One bench run of the scenario with exactly these faults (none: the fault-free run)."""
    return run(
        BenchOptions(
            scenario=scenario,
            out_dir=Path(out_dir),
            clock=clock,
            plots=False,
            progress=progress,
            faults=tuple(faults),
            fault_seed=seed,
            firmware=firmware,
        )
    )


def _diff(a: dict[str, int], b: dict[str, int]) -> dict[str, int]:
    keys = sorted(set(a) | set(b))
    return {k: b.get(k, 0) - a.get(k, 0) for k in keys if b.get(k, 0) != a.get(k, 0)}


def _problems(m: dict[str, Any]) -> dict[str, int]:
    """Problem events of a run by kind."""
    out: dict[str, int] = {}
    for e in m.get("events") or []:
        if e["kind"] in PROBLEMS:
            out[e["kind"]] = out.get(e["kind"], 0) + 1
    return out


def _recoveries(series: Series) -> int:
    """Times the firmware went from SAFE to READY (a re-armed recovery)."""
    out = 0
    prev = math.nan
    for s in series.state:
        if math.isnan(s):
            continue
        out += int(prev == SAFE and s == READY)
        prev = s
    return out


def _entries(series: Series, state: int) -> list[float]:
    """Times at which NodeState became ``state`` (from another state)."""
    out = []
    prev = math.nan
    for t, s in zip(series.t_s, series.state, strict=True):
        if s == state and prev != state and not math.isnan(s):
            out.append(t)
        if not math.isnan(s):
            prev = s
    return out


ERROR_LSB_M = 1e-5
"""CONTROLLER_STATUS.TrackingError's resolution."""


def stale_ticks(series: Series) -> int:
    """RUN ticks whose reported error matches neither that tick's frames nor a held period."""
    run_state = int(NodeState.RUN)
    bad = 0
    for k in range(1, len(series.t_s)):
        e, r, y = series.tracking_error_m[k], series.setpoint_m[k], series.position_m[k]
        if math.isnan(e) or math.isnan(r) or math.isnan(y) or series.state[k] != run_state:
            continue
        if abs(e - (r - y)) <= 0.6 * ERROR_LSB_M or e == series.tracking_error_m[k - 1]:
            continue
        bad += 1
    return bad


def _errors(series: Series) -> list[float]:
    return [
        r - y
        for r, y in zip(series.setpoint_m, series.position_m, strict=True)
        if not (math.isnan(r) or math.isnan(y))
    ]


def compare(
    scenario: Scenario,
    clean: BenchResult,
    faulted: BenchResult,
    s_clean: Series,
    s_fault: Series,
) -> FaultsReport:
    """The report of the module docstring from the two runs."""
    mc, mf = clean.metrics, faulted.metrics
    fault_info = mf.get("faults") or {"faults": {}, "windows": []}
    windows = fault_info["windows"]
    return {
        "scenario": scenario.name,
        "controller": scenario.controller,
        "duration_s": scenario.duration_s,
        "faults": list(fault_info["faults"]),
        "injected": fault_info["faults"],
        "detected": _detected(mc, mf),
        "safe": _safe(s_clean, s_fault, fault_info, mf["nodes"]["firmware"]["state"]),
        "tracking": _tracking(mc, mf, s_clean, s_fault),
        "stale_ticks": stale_ticks(s_fault),
        "windows": windows[:10_000],
        "runs": {"clean": str(clean.metrics_path), "faulted": str(faulted.metrics_path)},
    }


def _detected(mc: dict[str, Any], mf: dict[str, Any]) -> dict[str, Any]:
    """What each node counted in the faults' run beyond the clean one's counts."""
    nodes_c, nodes_f = mc["nodes"], mf["nodes"]
    detected: dict[str, Any] = {}
    for node in ("plant", "firmware"):
        c, f = nodes_c[node], nodes_f[node]
        detected[node] = {
            "rejected": _diff(c["rejected"], f["rejected"]),
            "dropped": _diff(c["dropped"], f["dropped"]),
        }
    detected["firmware"]["timeouts"] = (
        nodes_f["firmware"]["timeouts"] - nodes_c["firmware"]["timeouts"]
    )
    detected["firmware"]["tx_failures"] = (
        nodes_f["firmware"]["tx_failures"] - nodes_c["firmware"]["tx_failures"]
    )
    detected["plant"]["valve_timeouts"] = (
        nodes_f["plant"]["valve_timeouts"] - nodes_c["plant"]["valve_timeouts"]
    )
    detected["host"] = {
        "send_errors": nodes_f["host"]["send_errors"] - nodes_c["host"]["send_errors"],
        "rearms": nodes_f["host"]["rearms"] - nodes_c["host"]["rearms"],
    }
    detected["events"] = _diff(_problems(mc), _problems(mf))
    return detected


def _safe(
    s_clean: Series, s_fault: Series, fault_info: dict[str, Any], final_state: object
) -> SafeReport:
    """The SAFE entries of both runs, and the time from each fault to the SAFE it caused."""
    safe_times = _entries(s_fault, SAFE)
    reached, unexplained = _time_to_safe(safe_times, fault_info)
    return {
        "clean_entries": len(_entries(s_clean, SAFE)),
        "entries": len(safe_times),
        "entry_times_s": safe_times[:1000],
        "recoveries": _recoveries(s_fault),
        "windows": len(fault_info["windows"]),
        "time_to_safe_s": {
            "max": max(reached) if reached else None,
            "median": sorted(reached)[len(reached) // 2] if reached else None,
            "each": reached[:1000],
        },
        "entries_without_fault_before": unexplained,
        "final_state": final_state,
    }


def _time_to_safe(safe_times: list[float], fault_info: dict[str, Any]) -> tuple[list[float], int]:
    """For each SAFE entry, the time from the start of the faults' run of periods that ended
    in it (inclusive); and how many entries no fault acted just before."""
    affected = {
        k
        for entry in fault_info["faults"].values()
        for a, b in entry.get("affected_periods", [])
        for k in range(a, b + 1)
    }
    reached = []  # periods from the start of the faults' run to each SAFE entry, inclusive
    unexplained = 0
    for t in safe_times:
        k = round(t / PERIOD_S)
        end = k if k in affected else k - 1 if k - 1 in affected else None
        if end is None:  # no fault acted in this period or the one before
            unexplained += 1
            continue
        start = end
        while start - 1 in affected:
            start -= 1
        reached.append(round((k - start + 1) * PERIOD_S, 6))
    return reached, unexplained


def _tracking(
    mc: dict[str, Any], mf: dict[str, Any], s_clean: Series, s_fault: Series
) -> TrackingReport:
    """The tracking error of both runs, and how far apart the rods went."""
    e_c, e_f = _errors(s_clean), _errors(s_fault)
    dy = [
        abs(a - b)
        for a, b in zip(s_clean.position_m, s_fault.position_m, strict=False)
        if not (math.isnan(a) or math.isnan(b))
    ]
    return {
        "clean": {
            "ise_m2s": mc["ise_m2s"],
            "max_abs_error_m": round(max(map(abs, e_c)), 7) if e_c else None,
        },
        "faulted": {
            "ise_m2s": mf["ise_m2s"],
            "max_abs_error_m": round(max(map(abs, e_f)), 7) if e_f else None,
        },
        "settled_max_abs_error_m": {
            "clean": mc["max_abs_error_m"],
            "faulted": mf["max_abs_error_m"],
        },
        "max_position_difference_m": round(max(dy), 7) if dy else None,
    }
