"""``faults.png``: the faulted run over the fault-free one, the faults' windows marked."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import TypedDict, cast

from host.analysis.metrics import Series
from host.analysis.plots import _pyplot, _save

MAX_WINDOWS_DRAWN = 2000
"""More windows than this are drawn as their first ones (the report holds them all)."""


class FaultWindow(TypedDict):
    """When a fault acted (s of scenario time)."""

    from_s: float
    to_s: float


class FaultsReportView(TypedDict):
    """What the plot reads of faults.json (:func:`host.studies.faults.run.run_faults`)."""

    scenario: str
    controller: str
    seed: int
    faults: list[str]
    windows: list[FaultWindow]


def plot_faults(
    clean: Series, faulted: Series, report: Mapping[str, object], out_dir: Path
) -> Path:
    """Position (both runs, and the reference), the firmware's state, the valve voltage."""
    report = cast(FaultsReportView, report)  # faults.json as run_faults builds it
    plt = _pyplot()
    fig, axes = plt.subplots(
        3, 1, figsize=(10, 8), sharex=True, gridspec_kw={"height_ratios": [2, 1, 1]}
    )
    ax = axes[0]
    ax.plot(faulted.t_s, faulted.setpoint_m, "k--", lw=0.9, label="reference")
    ax.plot(clean.t_s, clean.position_m, "C7", lw=1.2, label="fault-free run")
    ax.plot(faulted.t_s, faulted.position_m, "C0", lw=1.2, label="faulted run")
    ax.set_ylabel("position [m]")
    faults = ", ".join(report["faults"]) or "no fault"
    ax.set_title(f"{report['scenario']}: {report['controller']}, {faults} (seed {report['seed']})")
    ax.legend(loc="lower right", fontsize=8)
    state = [s if not math.isnan(s) else None for s in faulted.state]
    axes[1].step(faulted.t_s, state, "C3", where="post", lw=1.0)
    axes[1].set_yticks([0, 1, 2, 3, 4], ["INIT", "READY", "RUN", "SAFE", "FAULT"])
    axes[1].set_ylabel("firmware state")
    axes[2].plot(faulted.t_s, faulted.valve_v, "C2", lw=0.8)
    axes[2].set_ylabel("valve [V]")
    axes[2].set_xlabel("time [s]")
    axes[2].set_ylim(-13, 13)
    for i, w in enumerate(report["windows"][:MAX_WINDOWS_DRAWN]):
        for a in axes:
            a.axvspan(
                w["from_s"],
                w["to_s"],
                color="C1",
                alpha=0.15,
                lw=0,
                label="fault window" if i == 0 and a is axes[0] else None,
            )
    for a in axes:
        a.grid(True, alpha=0.3)
    axes[0].legend(loc="lower right", fontsize=8)
    return _save(fig, out_dir, "faults.png")
