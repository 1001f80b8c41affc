"""The paper's plant characterisation (Figs. 6-9), recomputed on this plant.

:func:`characterize` returns one JSON-ready dict and :func:`write_plots`
draws the four figures (matplotlib, Agg):

- Fig. 6: orifice area vs voltage (supply-side orifice: P->A for positive,
  P->B for negative voltage), eq. 19, with the dead band;
- Fig. 7: mass flow from the supply into chamber A vs voltage, valve alone
  and valve + pipe (series restriction), chamber at 1 bar and at 5 bar;
- Fig. 8: +12 / 0 / -12 / 0 V applied to the rod with a 10 kg payload;
- Fig. 9: frequency response of rod position to a sine voltage, from sine
  runs at each frequency (gain and phase of the fundamental).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from sim_bridge.params import PlantParams
from sim_bridge.plant import PERIOD_S, Plant
from sim_bridge.valve import Valve, orifice_area_m2, pipe_effective_area_m2, spool_target_m

Progress = Callable[[str, float], None]
"""``progress(task, fraction_done)``."""

FIG8_SEGMENTS = ((12.0, 4.0), (0.0, 2.0), (-12.0, 4.0), (0.0, 2.0))
"""(voltage V, duration s) of the Fig. 8 input."""


def _noop(task: str, fraction: float) -> None:
    pass


def valve_area(p: PlantParams, n: int = 481) -> dict[str, Any]:
    """Fig. 6: supply-side orifice area (eq. 19) over the voltage range."""
    volts = np.linspace(-p.voltage_max_v, p.voltage_max_v, n)
    area = [orifice_area_m2(p, abs(spool_target_m(p, float(v)))) for v in volts]
    return {
        "voltage_v": volts.tolist(),
        "supply_orifice_area_m2": area,
        "dead_band_v": p.dead_band_v,
        "leak_area_m2": p.orifice_area_leak_m2,
        "max_area_m2": p.orifice_area_max_m2,
    }


def mass_flow(p: PlantParams, n: int = 481) -> dict[str, Any]:
    """Fig. 7: steady supply flow into chamber A vs voltage (kg/s)."""
    volts = np.linspace(-p.voltage_max_v, p.voltage_max_v, n)
    curves: dict[str, list[float]] = {}
    for label, params in (
        ("valve_and_pipe", p.replace(pipe_lumping="series_restriction")),
        ("valve_only", p.replace(pipe_lumping="none")),
    ):
        valve = Valve(params)
        for p_down in (1e5, 5e5):
            flows = []
            for v in volts:
                a_pa = valve.areas(spool_target_m(params, float(v)))[0]
                flows.append(
                    valve.flow(
                        params.supply_abs_pa, params.supply_temperature_k,
                        p_down, params.atmosphere_temperature_k, a_pa,
                    )
                )  # fmt: skip
            curves[f"{label}_chamber_{p_down / 1e5:.0f}bar_kg_s"] = flows
    # where the slope halves: valve area equals the pipe's equivalent area
    a_pipe = pipe_effective_area_m2(p)
    slope_v = None
    if math.isfinite(a_pipe):
        a_valve = a_pipe / p.discharge_coefficient
        frac = (a_valve - p.orifice_area_leak_m2) / (p.orifice_area_max_m2 - p.orifice_area_leak_m2)
        spool = p.spool_leak_m + frac * (p.spool_max_m - p.spool_leak_m)
        slope_v = spool / p.spool_max_m * p.voltage_max_v if frac <= 1.0 else None
    return {
        "voltage_v": volts.tolist(),
        **curves,
        "dead_band_v": p.dead_band_v,
        "pipe_equivalent_area_m2": a_pipe if math.isfinite(a_pipe) else None,
        "voltage_where_valve_area_equals_pipe_area_v": slope_v,
    }


def step_response(p: PlantParams, progress: Progress = _noop) -> dict[str, Any]:
    """Fig. 8: the rod under +12 / 0 / -12 / 0 V with the given payload."""
    plant = Plant(p)
    t, x, u, pa, pb = (
        [0.0],
        [plant.output().position_m],
        [0.0],
        [p.initial_p_a_pa],
        [p.initial_p_b_pa],
    )
    total = sum(d for _, d in FIG8_SEGMENTS)
    seg_info = []
    for volts, seconds in FIG8_SEGMENTS:
        t0 = plant.time_s
        x0 = plant.output().position_m
        reach = None
        for _ in range(round(seconds / PERIOD_S)):
            out = plant.step(volts)
            t.append(out.time_s)
            x.append(out.position_m)
            u.append(volts)
            pa.append(out.p_a_pa)
            pb.append(out.p_b_pa)
            if reach is None and volts and abs(out.position_m - x0) >= 0.9 * p.stroke_m:
                reach = out.time_s - t0
        xs = x[-round(seconds / PERIOD_S) :]
        seg_info.append(
            {
                "voltage_v": volts,
                "start_s": t0,
                "duration_s": seconds,
                "start_position_m": x0,
                "end_position_m": xs[-1],
                "time_to_90pct_stroke_s": reach,
                "position_change_m": xs[-1] - x0,
                "max_drift_m": max(abs(v - x0) for v in xs) if volts == 0.0 else None,
            }
        )
        progress("Fig. 8 step response", plant.time_s / total)
    return {
        "payload_kg": p.payload_kg,
        "orientation": p.orientation,
        "segments": seg_info,
        "time_s": t,
        "voltage_v": u,
        "position_m": x,
        "p_a_pa": pa,
        "p_b_pa": pb,
    }


HOLD_MEAN_PRESSURE_PA = 4e5
"""Mean chamber pressure of the held, pressurised actuator Fig. 9 starts from."""


def operating_point(
    p: PlantParams, position_m: float | None = None, mean_pressure_pa: float = HOLD_MEAN_PRESSURE_PA
) -> PlantParams:
    """``p`` starting at rest at ``position_m`` (default mid-stroke), chamber pressures
    about ``mean_pressure_pa`` whose difference carries the moving mass's weight."""
    fg = p.moving_mass_kg * p.gravity_m_s2 if p.orientation == "vertical" else 0.0
    half = fg / p.piston_area_m2 / 2
    return p.replace(
        initial_position_m=p.stroke_m / 2 if position_m is None else position_m,
        initial_velocity_m_s=0.0,
        initial_p_b_pa=mean_pressure_pa - half,
        initial_p_a_pa=mean_pressure_pa + half,
    )


def frequency_response(
    p: PlantParams,
    amplitude_v: float = 6.0,
    frequencies_hz: list[float] | None = None,
    cycles: int = 4,
    progress: Progress = _noop,
    *,
    position_m: float | None = None,
    mean_pressure_pa: float = HOLD_MEAN_PRESSURE_PA,
) -> dict[str, Any]:
    """Fig. 9: gain and phase from rod position to a sine voltage about 0 V.

    Each frequency starts at rest at :func:`operating_point` (mid-stroke and
    chamber pressures that balance gravity around 4 bar, a held, pressurised
    actuator, unless given), and runs ``cycles`` sine cycles after one settling
    cycle (at least 1 s).
    The fundamental is fitted by least squares together with an offset and a
    linear drift (the closed-centre plant integrates, so any asymmetry makes
    it creep).  Voltage is held per 1/(40 f) but at most 1 ms.
    """
    if frequencies_hz is None:
        frequencies_hz = np.geomspace(0.5, 100.0, 16).tolist()
    start = operating_point(p, position_m, mean_pressure_pa)
    rows: list[dict[str, Any]] = []
    for i, f in enumerate(frequencies_hz):
        rows.append(_sine_response(start, f, amplitude_v, cycles))
        progress("Fig. 9 frequency response", (i + 1) / len(frequencies_hz))
    # continuous phase across frequencies (the resonance takes it past -180 deg)
    unwrapped = np.degrees(np.unwrap(np.radians([r["phase_deg"] for r in rows])))
    for r, ph in zip(rows, unwrapped, strict=True):
        r["phase_deg"] = float(ph)
    # low-frequency slope (dB/decade) from the two lowest points
    slope = None
    if len(rows) >= 2 and rows[0]["gain_db"] is not None and rows[1]["gain_db"] is not None:
        slope = (rows[1]["gain_db"] - rows[0]["gain_db"]) / math.log10(
            rows[1]["frequency_hz"] / rows[0]["frequency_hz"]
        )
    return {
        "amplitude_v": amplitude_v,
        "cycles_fitted": cycles,
        "start": {
            "position_m": start.initial_position_m,
            "p_a_pa": start.initial_p_a_pa,
            "p_b_pa": start.initial_p_b_pa,
        },
        "points": rows,
        "low_frequency_slope_db_per_decade": slope,
        "paper_model": "P(s) = 0.01 / (s + 1) m/V (eq. 53), bandwidth ~1.6 rad/s (Fig. 9)",
    }


def _sine_response(start: PlantParams, f: float, amplitude_v: float, cycles: int) -> dict[str, Any]:
    """One point of Fig. 9: the plant from rest at ``start`` under a sine of ``f`` Hz, its
    fundamental fitted with an offset and a drift over ``cycles`` cycles after the settling."""
    plant = Plant(start)
    dt = min(1e-3, 1.0 / (40.0 * f))
    n_settle = max(1, math.ceil(1.0 * f)) if f < 1.0 else max(1, round(0.5 * f))
    n_total = round((n_settle + cycles) / f / dt)
    n_fit0 = round(n_settle / f / dt)
    w = 2.0 * math.pi * f
    tt, xx = [], []
    contact = False
    for k in range(n_total):
        tm = (k + 0.5) * dt  # midpoint sample of the held voltage
        out = plant.hold(amplitude_v * math.sin(w * tm), dt)
        contact = contact or out.hard_stop_contact
        if k >= n_fit0:
            tt.append(out.time_s)
            xx.append(out.position_m)
    ta = np.asarray(tt)
    basis = np.column_stack([np.sin(w * ta), np.cos(w * ta), np.ones_like(ta), ta - ta[0]])
    coef, *_ = np.linalg.lstsq(basis, np.asarray(xx), rcond=None)
    # x = G sin(w t + phi) = G cos(phi) sin(w t) + G sin(phi) cos(w t)
    gain = math.hypot(coef[0], coef[1]) / amplitude_v
    phase = math.degrees(math.atan2(coef[1], coef[0]))
    return {
        "frequency_hz": f,
        "omega_rad_s": w,
        "gain_m_per_v": gain,
        "gain_db": 20.0 * math.log10(gain) if gain > 0 else None,
        "phase_deg": phase,
        "drift_m_per_s": float(coef[3]),
        "position_amplitude_m": gain * amplitude_v,
        "hard_stop_contact": contact,
    }


def characterize(
    p: PlantParams | None = None, *, quick: bool = False, progress: Progress = _noop
) -> dict[str, Any]:
    """All four characterisations as one JSON-ready dict.

    ``quick`` uses 5 frequencies and 2 fitted cycles for Fig. 9 (tests).
    """
    p = p if p is not None else PlantParams()
    freqs = [0.5, 2.0, 8.0, 30.0, 100.0] if quick else None
    return {
        "params": p.to_dict(),
        "supply_abs_pa": p.supply_abs_pa,
        "fig6_valve_area": valve_area(p),
        "fig7_mass_flow": mass_flow(p),
        "fig8_step_response": step_response(p, progress=progress),
        "fig9_frequency_response": frequency_response(
            p, frequencies_hz=freqs, cycles=2 if quick else 4, progress=progress
        ),
    }


def write_plots(result: dict[str, Any], out_dir: Path) -> list[Path]:
    """Draw Figs. 6-9 as PNGs into ``out_dir``; returns the paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []

    f6 = result["fig6_valve_area"]
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(f6["voltage_v"], np.asarray(f6["supply_orifice_area_m2"]) * 1e6)
    for s in (-1, 1):
        ax.axvline(s * f6["dead_band_v"], ls=":", c="grey")
    ax.set_xlabel("valve voltage (V)")
    ax.set_ylabel("supply orifice area (mm$^2$)")
    ax.set_title(f"Fig. 6: orifice area (P->B | P->A), dead band +-{f6['dead_band_v']:.2f} V")
    ax.grid(True, alpha=0.3)
    paths.append(_save(fig, out_dir / "fig6_valve_area.png"))

    f7 = result["fig7_mass_flow"]
    fig, ax = plt.subplots(figsize=(6, 4))
    for key, val in f7.items():
        if key.endswith("_kg_s"):
            ax.plot(f7["voltage_v"], np.asarray(val) * 1e3, label=key[:-5].replace("_", " "))
    ax.axvline(f7["dead_band_v"], ls=":", c="grey")
    if f7["voltage_where_valve_area_equals_pipe_area_v"]:
        ax.axvline(f7["voltage_where_valve_area_equals_pipe_area_v"], ls="--", c="grey",
                   label="valve area = pipe equivalent area")  # fmt: skip
    ax.set_xlabel("valve voltage (V)")
    ax.set_ylabel("mass flow P->A (g/s)")
    ax.set_title("Fig. 7: supply mass flow into chamber A")
    ax.legend(fontsize=7)
    ax.grid(True, alpha=0.3)
    paths.append(_save(fig, out_dir / "fig7_mass_flow.png"))

    f8 = result["fig8_step_response"]
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    ax1.plot(f8["time_s"], np.asarray(f8["position_m"]) * 1e3, label="rod position")
    ax1.set_ylabel("position (mm)")
    ax1b = ax1.twinx()
    ax1b.step(f8["time_s"], f8["voltage_v"], where="post", c="C1", alpha=0.6)
    ax1b.set_ylabel("voltage (V)", color="C1")
    ax1.set_title(f"Fig. 8: +12/0/-12/0 V, payload {f8['payload_kg']:g} kg, {f8['orientation']}")
    ax2.plot(f8["time_s"], np.asarray(f8["p_a_pa"]) / 1e5, label="p_A")
    ax2.plot(f8["time_s"], np.asarray(f8["p_b_pa"]) / 1e5, label="p_B")
    ax2.set_ylabel("pressure (bar abs)")
    ax2.set_xlabel("time (s)")
    ax2.legend()
    for a in (ax1, ax2):
        a.grid(True, alpha=0.3)
    paths.append(_save(fig, out_dir / "fig8_step_response.png"))

    f9 = result["fig9_frequency_response"]
    pts = f9["points"]
    f = np.asarray([r["omega_rad_s"] for r in pts]) / (2 * np.pi)  # Hz, as the sweep is given
    g = np.asarray([r["gain_m_per_v"] for r in pts])
    ph = np.asarray([r["phase_deg"] for r in pts])
    ff = np.geomspace(f.min() / 2, f.max() * 2, 200)
    paper = 0.01 / (1j * 2 * np.pi * ff + 1.0)
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(6, 5.4), sharex=True)
    ax1.semilogx(f, 20 * np.log10(g), "o-", label=f"this plant, {f9['amplitude_v']:g} V sine")
    ax1.semilogx(ff, 20 * np.log10(np.abs(paper)), "--", label="paper eq. 53: 0.01/(s+1)")
    ax1.set_ylabel("gain (dB re 1 m/V)")
    ax1.legend(fontsize=7)
    top = ax1.secondary_xaxis("top", functions=(lambda x: 2 * np.pi * x, lambda w: w / (2 * np.pi)))
    top.set_xlabel("frequency (rad/s)")
    ax2.semilogx(f, ph, "o-")
    ax2.semilogx(ff, np.degrees(np.angle(paper)), "--")
    ax2.set_ylabel("phase (deg)")
    ax2.set_xlabel("frequency (Hz)")
    ax1.set_title("Fig. 9: rod position / valve voltage")
    for a in (ax1, ax2):
        a.grid(True, which="both", alpha=0.3)
    paths.append(_save(fig, out_dir / "fig9_frequency_response.png"))
    return paths


def _save(fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path
