"""Plots of a run, in the shape of the paper's Figs. 13-16."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from host.metrics import BAND_2MM_M, Series


def _pyplot() -> Any:
    """matplotlib's pyplot on the Agg backend (files only, no display); imported when used."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, out_dir: Path, name: str) -> Path:
    """Lay out, write ``out_dir/name`` at 110 dpi and release the figure."""
    fig.tight_layout()
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / name
    fig.savefig(path, dpi=110)
    _pyplot().close(fig)
    return path


def plot_run(
    series: Series, out_dir: Path, *, title: str, payload: list[tuple[float, float]] | None = None
) -> list[Path]:
    """Write ``tracking.png`` (position and reference, valve voltage, error)."""
    plt = _pyplot()

    t = series.t_s
    fig, axes = plt.subplots(
        3, 1, figsize=(9, 8), sharex=True, gridspec_kw={"height_ratios": [2, 1, 1]}
    )
    ax = axes[0]
    ax.plot(t, series.setpoint_m, "k--", lw=1.0, label="reference")
    ax.plot(t, series.position_m, "C0", lw=1.3, label="rod position")
    ax.set_ylabel("position [m]")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    if payload and len(payload) > 1:
        ax2 = ax.twinx()
        times = [p[0] for p in payload] + [t[-1]]
        masses = [p[1] for p in payload] + [payload[-1][1]]
        ax2.step(times, masses, "C3", where="post", lw=1.0, label="payload")
        ax2.set_ylabel("payload [kg]", color="C3")
    ax.legend(loc="lower right")
    axes[1].plot(t, series.valve_v, "C2", lw=1.0)
    axes[1].set_ylabel("valve [V]")
    axes[1].set_ylim(-13, 13)
    axes[1].grid(True, alpha=0.3)
    err_mm = [(r - y) * 1e3 for r, y in zip(series.setpoint_m, series.position_m, strict=True)]
    axes[2].plot(t, err_mm, "C1", lw=1.0)
    band = BAND_2MM_M * 1e3
    axes[2].axhspan(-band, band, color="C2", alpha=0.15, label="+-2 mm")
    axes[2].set_ylabel("error [mm]")
    axes[2].set_xlabel("time [s]")
    axes[2].set_ylim(-25, 25)
    axes[2].legend(loc="upper right")
    axes[2].grid(True, alpha=0.3)
    path = _save(fig, out_dir, "tracking.png")
    return [path]


def plot_trials(trials: list[dict], out_dir: Path, *, title: str) -> list[Path]:
    """Write ``learning.png``: ISE and largest error per trial (the learning curve)."""
    if len(trials) < 2:
        return []
    plt = _pyplot()

    n = [tr["trial"] for tr in trials]
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.semilogy(n, [tr["ise_m2s"] for tr in trials], "o-", label="ISE per trial [m^2 s]")
    ax.semilogy(
        n, [tr["max_abs_error_m"] for tr in trials], "s--", label="max |error| per trial [m]"
    )
    ax.set_xlabel("trial")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    path = _save(fig, out_dir, "learning.png")
    return [path]


def plot_timing(
    round_trip: list[tuple[float, float]],
    feedback_phase: list[tuple[float, float]],
    out_dir: Path,
    *,
    title: str,
    kills: list[dict] | None = None,
) -> list[Path]:
    """Write ``timing.png``: a real-time run's round trip and the plant's jitter per period.

    Both from the trace's timestamps (s from scenario time 0): the time from
    each PLANT_FEEDBACK to the next VALVE_COMMAND, and how far after its 10 ms
    grid point each PLANT_FEEDBACK reached the bus.  Killed nodes are marked.
    """
    if not round_trip and not feedback_phase:
        return []
    plt = _pyplot()

    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for ax, data, label, colour in (
        (axes[0], round_trip, "feedback -> valve command [ms]", "C0"),
        (axes[1], feedback_phase, "feedback after its grid point [ms]", "C1"),
    ):
        ms = sorted(v * 1e3 for _, v in data)
        # the scale shows the bulk; stalls beyond it are drawn as triangles on the top edge
        top = max(2.0 * ms[min(len(ms) - 1, int(0.99 * len(ms)))], 1.0) if ms else 1.0
        ax.plot(
            [t for t, v in data if v * 1e3 <= top],
            [v * 1e3 for _, v in data if v * 1e3 <= top],
            ".",
            ms=2,
            color=colour,
        )
        over = [t for t, v in data if v * 1e3 > top]
        if over:
            ax.plot(
                over,
                [top] * len(over),
                "^",
                ms=4,
                color="C3",
                label=f"{len(over)} beyond {top:.1f} ms (max {ms[-1]:.1f} ms)",
            )
            ax.legend(loc="upper left", fontsize=8)
        ax.set_ylim(min(0.0, ms[0] if ms else 0.0), top * 1.05)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
        for kill in kills or []:
            ax.axvline(kill["t_s"], color="C3", lw=1.0)
            ax.annotate(
                f"SIGKILL {kill['node']}",
                (kill["t_s"], 0.9),
                color="C3",
                xycoords=("data", "axes fraction"),
                fontsize=8,
            )
    axes[0].set_title(title)
    axes[1].set_xlabel("time [s]")
    path = _save(fig, out_dir, "timing.png")
    return [path]
