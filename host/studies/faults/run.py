"""A faulted run beside the fault-free one: what was injected, detected, survived, and at what cost.

:func:`run_faults` runs a scenario twice on the in-process bench, with the
same seed: once clean, once with the faults on the nodes' bus connections
(:class:`host.bench.lockstep.NodeFaults`), and :func:`compare` reports, as plain data
(``faults.json``):

- ``injected``: what each fault did (frames dropped, delayed, corrupted,
  injected ...) and in how many windows;
- ``detected``: what the nodes counted beyond the clean run: frames refused
  by reason, dropped by kind, timeouts, transmit failures, re-arms;
- ``safe``: entries into SAFE, when, and for each the time since the run of
  consecutive periods the faults acted in that led to it began (a burst of
  three lost position frames: 30 ms), entries with no fault before them,
  and recoveries (SAFE to READY);
- ``tracking``: ISE and largest error of both runs, and the largest
  difference between the two runs' rod positions;
- ``stale_ticks``: ticks at which the firmware's reported tracking error is
  neither the setpoint minus the position of that tick's own frames (as
  the trace, the bus beside the faults, has them) nor the previous tick's
  report (a held period): where it would have used old data
  (:func:`stale_ticks`).

The faults' windows are marked on ``faults.png`` (:mod:`host.studies.faults.plot`).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from dbc import PERIOD_S
from dbc.enums import NodeState
from host.analysis.metrics import Series
from host.bench.lockstep import BenchOptions, BenchResult, run
from host.errors import BenchError, UsageError
from host.interfaces.faultspec import FaultSpec
from host.jsonfile import write_json
from host.scenario import Scenario
from host.studies.faults.plot import plot_faults

SAFE = int(NodeState.SAFE)
READY = int(NodeState.READY)


def run_faults(
    scenario: Scenario,
    faults: tuple[FaultSpec, ...],
    *,
    seed: int,
    out_dir: Path,
    clock: str = "lockstep",
    plots: bool = True,
    progress: Any = None,
    firmware: str = "python",
) -> dict[str, Any]:
    """Run clean and faulted; write ``clean/``, ``faulted/``, ``faults.json`` (and the plot).

    ``firmware``: the firmware both runs use (:mod:`host.bench.firmware`).
    """
    if not faults:
        raise UsageError("no fault given: --fault NAME[:key=value,...] or a [[fault]] table")
    out = Path(out_dir)
    both = {"seed": seed, "clock": clock, "progress": progress, "firmware": firmware}
    clean = one_run(scenario, (), out_dir=out / "clean", **both)
    faulted = one_run(scenario, faults, out_dir=out / "faulted", **both)
    s_clean, s_fault = clean.series, faulted.series
    if s_clean is None or s_fault is None:
        raise BenchError(f"{scenario.name}: a run recorded no frames to compare")
    report = compare(scenario, clean, faulted, s_clean, s_fault)
    report["seed"] = seed
    report["clock"] = clock
    report["firmware"] = firmware
    if plots:
        report["plot"] = str(plot_faults(s_clean, s_fault, report, out))
    write_json(out / "faults.json", report)
    return report


def one_run(
    scenario: Scenario,
    faults: tuple[FaultSpec, ...],
    *,
    seed: int,
    out_dir: Path,
    clock: str = "lockstep",
    progress: Any = None,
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
) -> dict[str, Any]:
    """The report of the module docstring from the two runs."""
    mc, mf = clean.metrics, faulted.metrics
    nodes_c, nodes_f = mc["nodes"], mf["nodes"]
    detected = {}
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
    fault_info = mf.get("faults") or {"faults": {}, "windows": []}
    windows = fault_info["windows"]
    safe_times = _entries(s_fault, SAFE)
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
    e_c, e_f = _errors(s_clean), _errors(s_fault)
    dy = [
        abs(a - b)
        for a, b in zip(s_clean.position_m, s_fault.position_m, strict=False)
        if not (math.isnan(a) or math.isnan(b))
    ]
    return {
        "scenario": scenario.name,
        "controller": scenario.controller,
        "duration_s": scenario.duration_s,
        "faults": list(fault_info["faults"]),
        "injected": fault_info["faults"],
        "detected": detected,
        "safe": {
            "clean_entries": len(_entries(s_clean, SAFE)),
            "entries": len(safe_times),
            "entry_times_s": safe_times[:1000],
            "recoveries": len(_entries(s_fault, READY)) - len(_entries(s_clean, READY)),
            "windows": len(windows),
            "time_to_safe_s": {
                "max": max(reached) if reached else None,
                "median": sorted(reached)[len(reached) // 2] if reached else None,
                "each": reached[:1000],
            },
            "entries_without_fault_before": unexplained,
            "final_state": nodes_f["firmware"]["state"],
        },
        "tracking": {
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
        },
        "stale_ticks": stale_ticks(s_fault),
        "windows": windows[:10_000],
        "runs": {"clean": str(clean.metrics_path), "faulted": str(faulted.metrics_path)},
    }
