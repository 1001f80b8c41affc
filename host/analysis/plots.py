"""Plots of a run, in the shape of the paper's Figs. 13-16."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

from host.analysis.events import KIND_TEXT, PROBLEMS
from host.analysis.measurement import Measurement
from host.analysis.metrics import BAND_2MM_M, PERIOD_S, Series
from host.analysis.metrics_types import EventRecord, as_metrics

if TYPE_CHECKING:  # matplotlib is imported when a plot is drawn (_pyplot)
    from matplotlib.axes import Axes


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


def mark_events(axes: Sequence[Axes], events: Sequence[EventRecord] | None) -> None:
    """Vertical lines at the run's events on every axis, labelled on the first (problems red)."""

    seen: set[tuple[str, float]] = set()
    for e in events or []:
        key = (e["kind"], round(e["t_s"], 1))
        if key in seen or e["kind"] in ("overrun",):
            continue
        seen.add(key)
        colour = "C3" if e["kind"] in PROBLEMS else "0.5"
        for ax in axes:
            ax.axvline(e["t_s"], color=colour, lw=0.8, ls=":" if colour == "0.5" else "-")
        axes[0].annotate(
            KIND_TEXT.get(e["kind"], e["kind"]),
            (e["t_s"], 1.0),
            color=colour,
            xycoords=("data", "axes fraction"),
            fontsize=7,
            rotation=90,
            va="top",
            ha="right",
        )


def verdict_title(title: str, m: Mapping[str, object] | None) -> str:
    """The plot's title with the run's verdict (and INTERRUPTED when it was)."""
    if m is None:
        return title
    tag = str(m.get("verdict") or "not judged")
    if m.get("interrupted"):
        tag += ", INTERRUPTED"
    return f"{title}  [{tag}]"


ZOOM_MM = 10.0
"""Half-height of the error panel around the +-2 mm band; the wide panel shows the rest."""


def plot_run(
    series: Series, out_dir: Path, *, title: str, metrics: Mapping[str, object] | None = None
) -> list[Path]:
    """Write ``tracking.png``: position, reference and payload; valve voltage; the error twice.

    The error is drawn near the +-2 mm band (clipped values marked) and over
    its whole range, so a large error cannot hide; the run's events are
    marked on every panel and its verdict is in the title.  Times are
    seconds from tick 0; the payload is the one the host announced on the
    bus (EXPERIMENT), so a report shows it too.
    """
    plt = _pyplot()

    t = series.t_s
    fig, axes = plt.subplots(
        4, 1, figsize=(9, 10), sharex=True, gridspec_kw={"height_ratios": [2, 1, 1, 1]}
    )
    ax = axes[0]
    ax.plot(t, series.setpoint_m, "k--", lw=1.0, label="reference")
    ax.plot(t, series.position_m, "C0", lw=1.3, label="rod position")
    ax.set_ylabel("position [m]")
    ax.set_title(verdict_title(title, metrics))
    ax.grid(True, alpha=0.3)
    payload = [(ti, kg) for ti, kg in zip(t, series.payload_kg, strict=False) if kg == kg]
    if len({kg for _, kg in payload}) > 1:
        ax2 = ax.twinx()
        ax2.step([p[0] for p in payload], [p[1] for p in payload], "C3", where="post", lw=1.0)
        ax2.set_ylabel("payload [kg]", color="C3")
    ax.legend(loc="lower right")
    axes[1].plot(t, series.valve_v, "C2", lw=1.0)
    axes[1].set_ylabel("valve [V]")
    axes[1].set_ylim(-13, 13)
    axes[1].grid(True, alpha=0.3)
    err_mm = [(r - y) * 1e3 for r, y in zip(series.setpoint_m, series.position_m, strict=True)]
    band = BAND_2MM_M * 1e3
    zoom = axes[2]
    zoom.plot(t, [min(max(e, -ZOOM_MM), ZOOM_MM) for e in err_mm], "C1", lw=1.0)
    clipped = [
        (ti, ZOOM_MM if e > 0 else -ZOOM_MM)
        for ti, e in zip(t, err_mm, strict=True)
        if abs(e) > ZOOM_MM
    ]
    if clipped:
        zoom.plot(
            [c[0] for c in clipped],
            [c[1] for c in clipped],
            "|",
            color="C3",
            ms=4,
            label=f"beyond +-{ZOOM_MM:g} mm (see below)",
        )
    zoom.axhspan(-band, band, color="C2", alpha=0.15, label="+-2 mm")
    zoom.set_ylim(-ZOOM_MM * 1.05, ZOOM_MM * 1.05)
    zoom.set_ylabel("error [mm]")
    zoom.legend(loc="upper right", fontsize=8)
    zoom.grid(True, alpha=0.3)
    wide = axes[3]
    wide.plot(t, err_mm, "C1", lw=1.0)
    wide.axhspan(-band, band, color="C2", alpha=0.15)
    wide.set_ylabel("error, whole range [mm]")
    wide.set_xlabel("time from the start [s]")
    wide.grid(True, alpha=0.3)
    mark_events(list(axes), as_metrics(metrics or {}).get("events"))
    path = _save(fig, out_dir, "tracking.png")
    return [path]


def plot_trials(
    trials: list[dict],
    out_dir: Path,
    *,
    title: str,
    frozen: list[int] | None = None,
    goal_rms_m: float | None = None,
) -> list[Path]:
    """Write ``learning.png``: RMS and largest error per trial, log scale (the learning curve).

    ``frozen``: trials the firmware did not learn from (marked); ``goal_rms_m``:
    a target RMS drawn as a line (``pneubench learn``'s goal).
    """
    if len(trials) < 2:
        return []
    plt = _pyplot()

    n = [tr["trial"] for tr in trials]
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.semilogy(n, [tr["rms_error_m"] * 1e3 for tr in trials], "o-", ms=3, label="RMS error")
    ax.semilogy(n, [tr["max_abs_error_m"] * 1e3 for tr in trials], "s--", ms=3, label="max |error|")
    if frozen:
        by_trial = {tr["trial"]: tr for tr in trials}
        marked = [k for k in frozen if k in by_trial]
        ax.semilogy(
            marked,
            [by_trial[k]["rms_error_m"] * 1e3 for k in marked],
            "x",
            color="C3",
            ms=8,
            label="learning frozen",
        )
    if goal_rms_m is not None:
        ax.axhline(goal_rms_m * 1e3, color="C2", lw=0.8, ls=":", label="goal (RMS)")
    ax.set_xlabel("trial")
    ax.set_ylabel("error per trial [mm]")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    path = _save(fig, out_dir, "learning.png")
    return [path]


def plot_trial_errors(
    errors_m: dict[int, list[float]], out_dir: Path, *, title: str, reference_m: list[float]
) -> list[Path]:
    """Write ``trials.png``: the error over the cycle of a few trials, and the reference.

    ``errors_m``: trial number -> its per-sample error (m); ``reference_m``: one cycle.
    """
    if not errors_m:
        return []
    plt = _pyplot()

    t = [k * PERIOD_S for k in range(len(reference_m))]
    fig, (top, bottom) = plt.subplots(
        2, 1, figsize=(9, 6), sharex=True, gridspec_kw={"height_ratios": [1, 2]}
    )
    top.plot(t, [r * 1e3 for r in reference_m], "k", lw=1)
    top.set_ylabel("reference [mm]")
    top.set_title(title)
    top.grid(True, alpha=0.3)
    for trial, e in errors_m.items():
        bottom.plot(t[: len(e)], [x * 1e3 for x in e], lw=1, label=f"trial {trial}")
    bottom.axhspan(-BAND_2MM_M * 1e3, BAND_2MM_M * 1e3, color="C2", alpha=0.1, label="+-2 mm")
    bottom.set_yscale("symlog", linthresh=0.1)
    bottom.set_ylabel("error [mm] (log beyond +-0.1 mm)")
    bottom.set_xlabel("time in the cycle [s]")
    bottom.grid(True, which="both", alpha=0.3)
    bottom.legend(fontsize=8)
    path = _save(fig, out_dir, "trials.png")
    return [path]


def plot_timing(
    round_trip: list[tuple[float, float]],
    feedback_phase: list[tuple[float, float]],
    out_dir: Path,
    *,
    title: str,
    metrics: Mapping[str, object] | None = None,
) -> list[Path]:
    """Write ``timing.png``: a real-time run's round trip and the plant's jitter per period.

    Both from the trace's timestamps (s from scenario time 0): the time from
    each PLANT_FEEDBACK to the next VALVE_COMMAND, and how far after its 10 ms
    grid point each PLANT_FEEDBACK reached the bus.  The run's events (kills,
    SAFE entries, silent nodes ...) are marked, its verdict is in the title.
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
    mark_events(list(axes), as_metrics(metrics or {}).get("events"))
    axes[0].set_title(verdict_title(title, metrics))
    axes[1].set_xlabel("time from the start [s]")
    path = _save(fig, out_dir, "timing.png")
    return [path]


def plot_convergence(
    evaluations: Sequence[Mapping[str, float]], out_dir: Path, *, title: str, refused_cost: float
) -> list[Path]:
    """Write ``convergence.png``: every evaluation's cost and the best so far (log scale)."""
    if not evaluations:
        return []
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.5))
    ran = [(e["n"], e["cost"]) for e in evaluations if e["cost"] < refused_cost]
    refused = [e["n"] for e in evaluations if e["cost"] >= refused_cost]
    if ran:
        ax.semilogy(
            [n for n, _ in ran], [c for _, c in ran], ".", ms=3, color="0.6", label="evaluation"
        )
    best, best_so_far = math.inf, []
    for e in evaluations:
        best = min(best, e["cost"])
        best_so_far.append((e["n"], best))
    shown = [(n, c) for n, c in best_so_far if c < refused_cost]
    if shown:
        ax.semilogy(
            [n for n, _ in shown], [c for _, c in shown], "C0-", lw=1.5, label="best so far"
        )
    if refused:
        ax.plot(
            refused,
            [ax.get_ylim()[1]] * len(refused),
            "x",
            color="C3",
            ms=4,
            label=f"{len(refused)} refused by the firmware's validation (not run)",
        )
    ax.set_xlabel("evaluation")
    ax.set_ylabel("cost [m^2 s]")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    return [_save(fig, out_dir, "convergence.png")]


def plot_pareto(
    points: list[tuple[float, float, bool]], out_dir: Path, *, title: str, goal: tuple[float, float]
) -> list[Path]:
    """Write ``pareto.png``: first-step 2 % settling against overshoot of every run evaluation.

    ``points``: (settling s, overshoot %, held within +-2 mm); the Pareto front
    (no other point better in both) is drawn, with the goal's corner.
    """
    pts = [p for p in points if math.isfinite(p[0]) and math.isfinite(p[1])]
    if not pts:
        return []
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 5))
    held = [p for p in pts if p[2]]
    other = [p for p in pts if not p[2]]
    ax.plot(
        [p[0] for p in other],
        [p[1] for p in other],
        ".",
        color="0.7",
        ms=3,
        label="not within +-2 mm after every step",
    )
    ax.plot(
        [p[0] for p in held],
        [p[1] for p in held],
        ".",
        color="C0",
        ms=4,
        label="within +-2 mm after every step",
    )
    front = sorted(pareto_front([(p[0], p[1]) for p in held]))
    if front:
        ax.plot(
            [p[0] for p in front],
            [p[1] for p in front],
            "C1o-",
            ms=4,
            lw=1,
            label="Pareto front (held)",
        )
    ax.axvline(goal[0], color="C2", lw=0.8, ls="--")
    ax.axhline(goal[1], color="C2", lw=0.8, ls="--", label="goal: settling, overshoot")
    ax.set_xlabel("first step's 2 % settling [s]")
    ax.set_ylabel("first step's overshoot [%]")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return [_save(fig, out_dir, "pareto.png")]


def pareto_front(points: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """The points no other point beats in both coordinates (smaller is better)."""
    return [p for p in points if not any(q[0] <= p[0] and q[1] <= p[1] and q != p for q in points)]


def plot_comparison(
    runs: list[tuple[str, Series]], out_dir: Path, *, title: str, name: str = "comparison.png"
) -> list[Path]:
    """Write ``comparison.png``: position and error of several runs of one scenario on one axis."""
    plt = _pyplot()
    fig, axes = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    for i, (label, s) in enumerate(runs):
        if i == 0:
            axes[0].plot(s.t_s, s.setpoint_m, "k--", lw=1.0, label="reference")
        axes[0].plot(s.t_s, s.position_m, f"C{i}", lw=1.2, label=label)
        axes[1].plot(
            s.t_s,
            [(r - y) * 1e3 for r, y in zip(s.setpoint_m, s.position_m, strict=True)],
            f"C{i}",
            lw=1.0,
        )
    band = BAND_2MM_M * 1e3
    axes[1].axhspan(-band, band, color="C2", alpha=0.15)
    axes[0].set_ylabel("position [m]")
    axes[0].legend(fontsize=8)
    axes[0].set_title(title)
    axes[1].set_ylabel("error [mm]")
    axes[1].set_xlabel("time from the start [s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    return [_save(fig, out_dir, name)]


def plot_sweep(
    points: list[dict[str, float]],
    results: Sequence[Mapping[str, object]],
    names: list[str],
    out_dir: Path,
    *,
    title: str,
) -> list[Path]:
    """Write ``sweep.png`` (ISE and largest error against each varied parameter, held runs
    blue, others red) and ``sweep_hist.png`` (the metrics' histograms)."""
    ran = [(p, r) for p, r in zip(points, results, strict=True) if "ise_m2s" in r]
    if not ran:
        return []
    plt = _pyplot()
    rows = (("ise_m2s", "ISE [m^2 s]", 1.0), ("max_abs_error_m", "max |error| [mm]", 1e3))
    fig, axes = plt.subplots(len(rows), len(names), figsize=(4 * len(names), 6), squeeze=False)
    for j, name in enumerate(names):
        for i, (key, label, scale) in enumerate(rows):
            ax = axes[i][j]
            for held, colour in ((True, "C0"), (False, "C3")):
                sel = [
                    (p[name], cast(float, v) * scale)
                    for p, r in ran
                    if bool(r.get("within_2mm")) is held and (v := r.get(key)) is not None
                ]
                if sel:
                    ax.plot(
                        [a for a, _ in sel],
                        [b for _, b in sel],
                        ".",
                        color=colour,
                        ms=4,
                        label="within +-2 mm" if held else "not within +-2 mm",
                    )
            ax.set_xlabel(name)
            ax.set_ylabel(label)
            ax.grid(True, alpha=0.3)
    axes[0][0].legend(fontsize=8)
    axes[0][0].set_title(title, loc="left")
    paths = [_save(fig, out_dir, "sweep.png")]
    fig, axes2 = plt.subplots(1, 3, figsize=(12, 3.5))
    for ax, (key, label, scale) in zip(
        axes2, (*rows, ("overshoot_pct", "overshoot [%]", 1.0)), strict=True
    ):
        values = [cast(float, v) * scale for _, r in ran if (v := r.get(key)) is not None]
        ax.hist(values, bins=min(30, max(5, len(values) // 5)), color="C0")
        ax.set_xlabel(label)
        ax.grid(True, alpha=0.3)
    axes2[0].set_ylabel("runs")
    paths.append(_save(fig, out_dir, "sweep_hist.png"))
    return paths


MEASUREMENT_PANELS_MAX = 12
"""Variables drawn in measurements.png (the rest are in the MF4 file)."""


def plot_measurement(
    series: Series,
    measurement: Measurement,
    out_dir: Path,
    *,
    title: str,
    metrics: Mapping[str, object] | None = None,
    t0_abs: float | None = None,
) -> list[Path]:
    """Write ``measurements.png``: the bus's position and setpoint, then each measured variable.

    The firmware's internal variables (XCP DAQ, physical units) under the bus
    signals on one time axis, seconds from tick 0; ``t0_abs`` is the Unix time
    of the series' tick 0 (default ``series.t0``, a trace whose stamps are Unix
    times).  The run's events are marked on every panel.
    """
    plt = _pyplot()
    t0 = series.t0 if t0_abs is None else t0_abs
    names = measurement.names[:MEASUREMENT_PANELS_MAX]
    fig, axes = plt.subplots(
        len(names) + 1, 1, figsize=(9, 2.0 + 1.6 * len(names)), sharex=True, squeeze=False
    )
    axes = [row[0] for row in axes]
    ax = axes[0]
    ax.plot(series.t_s, series.setpoint_m, "k--", lw=1.0, label="reference (bus)")
    ax.plot(series.t_s, series.position_m, "C0", lw=1.2, label="rod position (bus)")
    ax.set_ylabel("position [m]")
    ax.set_title(verdict_title(f"{title}: XCP DAQ", metrics))
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(True, alpha=0.3)
    for i, (name, axis) in enumerate(zip(names, axes[1:], strict=True)):
        t, ch = measurement.channel(name)
        x = [measurement.epoch_s + ti - t0 for ti in t]
        axis.step(x, ch.physical(), where="post", color=f"C{(i + 1) % 10}", lw=1.0)
        axis.set_ylabel(f"{name}\n[{ch.unit}]", fontsize=8)
        axis.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time from the start [s]")
    mark_events(axes, as_metrics(metrics or {}).get("events"))
    return [_save(fig, out_dir, "measurements.png")]
