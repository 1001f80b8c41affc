"""The design workflow's figures: identification Bode plots (Fig. 9), sigma against m1
(Fig. 10) and the controllers compared (Figs. 13-16).

Drawn with matplotlib on the Agg backend through :mod:`host.analysis.plots`' helpers.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

from host.analysis.identify_types import IdentifyReport
from host.analysis.metrics import BAND_2MM_M, Series
from host.analysis.plots import _pyplot, _save
from host.design import ilc as design
from host.design.ilc import PAPER_DEN, PAPER_NUM, zoh_response

if TYPE_CHECKING:  # matplotlib is imported when a figure is drawn (plots._pyplot)
    from matplotlib.figure import Figure

SCENARIO_FIGURES = {
    "paper-tracking": ("compare_tracking.png", "Figs. 13 and 14: reference tracking"),
    "paper-disturbance": ("compare_disturbance.png", "Figs. 15 and 16: payload disturbance"),
}


def plot_compare(
    curves: Mapping[str, Mapping[str, Series]],
    payloads: dict[str, list[tuple[float, float]]],
    out_dir: Path,
) -> list[Path]:
    """One figure per scenario: every controller's position on one axis, then its error."""
    plt = _pyplot()
    paths = []
    for scenario, by_label in curves.items():
        name, title = SCENARIO_FIGURES.get(scenario, (f"compare_{scenario}.png", scenario))
        fig, (ax, ax_e) = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
        ref_drawn = False
        for i, (label, s) in enumerate(by_label.items()):
            if not ref_drawn:
                ax.plot(s.t_s, s.setpoint_m, "k--", lw=1.0, label="reference")
                ref_drawn = True
            ax.plot(s.t_s, s.position_m, f"C{i}", lw=1.2, label=label)
            err_mm = [
                (r - y) * 1e3 if not (math.isnan(r) or math.isnan(y)) else math.nan
                for r, y in zip(s.setpoint_m, s.position_m, strict=True)
            ]
            ax_e.plot(s.t_s, err_mm, f"C{i}", lw=1.0, label=label)
        load = payloads.get(scenario) or []
        if len(load) > 1:
            ax2 = ax.twinx()
            t_end = max(s.t_s[-1] for s in by_label.values())
            ax2.step([p[0] for p in load] + [t_end], [p[1] for p in load] + [load[-1][1]],
                     "C7", where="post", lw=1.0, alpha=0.7)  # fmt: skip
            ax2.set_ylabel("payload [kg]", color="C7")
        ax.set_ylabel("position [m]")
        ax.set_title(title)
        ax.legend(loc="lower right", fontsize=8)
        ax.grid(True, alpha=0.3)
        band = BAND_2MM_M * 1e3
        ax_e.axhspan(-band, band, color="C2", alpha=0.12, label="+-2 mm")
        ax_e.set_ylabel("error [mm]")
        ax_e.set_xlabel("time [s]")
        ax_e.grid(True, alpha=0.3)
        paths.append(_save(fig, out_dir, name))
    return paths


def plot_sigma(result: Mapping[str, object], out_dir: Path) -> Path:
    """Fig. 10: sigma((I - MP)/2) against m1, within the saturation bound (left, as the
    paper draws it) and out to where sigma reaches 1 (right, with eq. 57's printed
    Frobenius value and the limit 1); the gains given are marked."""
    import numpy as np

    plt = _pyplot()
    result = cast(design.DesignReport, result)  # design.json, as design.design() makes it
    model = result["model"]
    p1, p2 = model["p1_m_per_v"], model["p2_m_per_v"]
    g = result["gains"]
    sat = result["saturation_gain_v_per_m"]
    wide = result["m1_sigma_interval"]
    span = 1.2 * max(abs(wide[0]), abs(wide[1])) if wide else 10 * sat
    m0s = sorted({g["m0_v_per_m"], sat / 2, sat / 6})
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    for ax, lim in ((axes[0], sat), (axes[1], span)):
        m1 = np.linspace(-lim, lim, 241)
        for i, m0 in enumerate(m0s):
            ax.plot(
                m1, [design.sigma(m0, x, p1, p2) for x in m1], f"C{i}", label=f"m0 = {m0:g} V/m"
            )
        ax.plot([g["m1_v_per_m"]], [result["sigma"]], "ko",
                label=f"given: sigma = {result['sigma']:.3f}")  # fmt: skip
        ax.set_xlabel("m1 [V/m]")
        ax.grid(True, alpha=0.3)
    m1 = np.linspace(-span, span, 241)
    axes[1].plot(m1, [design.sigma_frobenius(g["m0_v_per_m"], x, p1, p2) for x in m1], "k--",
                 lw=0.9, label="eq. 57 as printed (Frobenius)")  # fmt: skip
    axes[1].axhline(1.0, color="C3", lw=1.0, label="sigma = 1 (eq. 52)")
    axes[1].axvspan(-sat, sat, color="C2", alpha=0.15, label="saturation bound")
    axes[0].set_ylabel("sigma((I - MP)/2)")
    axes[0].set_title(f"Fig. 10: within the saturation bound (+-{sat:g} V/m)", fontsize=10)
    axes[1].set_title(f"{model['name']}, P1 = {p1:.4g} m/V: where sigma reaches 1", fontsize=10)
    axes[0].legend(fontsize=8)
    axes[1].legend(fontsize=8)
    return _save(fig, out_dir, "sigma.png")


def plot_bode(result: IdentifyReport, out_dir: Path) -> Path:
    """Fig. 9 from the bus: one column per amplitude (magnitude, phase, coherence).

    The indirect estimate (poor-coherence bins as grey crosses), H1, the fits,
    the paper's eq. 53 and, for the bench's plant, its own sine response.  Frequencies
    in Hz, the unit ``identify --band`` takes (bottom axis), and in rad/s (top axis).
    """
    return _save(bode_figure(result), out_dir, "identify.png")


def bode_figure(result: IdentifyReport) -> Figure:
    """The figure of :func:`plot_bode` (matplotlib), not saved."""
    import numpy as np  # deferred: with matplotlib, only where a figure is drawn

    plt = _pyplot()
    runs = result["amplitudes"]
    fig, axes = plt.subplots(3, len(runs), figsize=(5.2 * len(runs), 8.5), sharex=True,
                             squeeze=False, gridspec_kw={"height_ratios": [3, 2, 1.2]})  # fmt: skip
    for col, run in enumerate(runs):
        est = run["estimate"]
        w = np.asarray(est["omega_rad_s"]) / (2 * np.pi)  # Hz, as --band takes them
        good = np.asarray(est["good"], dtype=bool)
        ax_m, ax_p, ax_c = axes[0][col], axes[1][col], axes[2][col]
        mag, ph = np.asarray(est["indirect"]["mag_db"]), np.asarray(est["indirect"]["phase_deg"])
        ax_m.semilogx(w[good], mag[good], "o", ms=3, color="C0", label="indirect S_ry/S_ru")
        ax_p.semilogx(w[good], ph[good], "o", ms=3, color="C0")
        if (~good).any():
            ax_m.semilogx(w[~good], mag[~good], "x", ms=4, color="0.6", label="poor coherence")
            ax_p.semilogx(w[~good], ph[~good], "x", ms=4, color="0.6")
        ax_m.semilogx(w, est["h1"]["mag_db"], "-", lw=0.7, color="C7", label="H1 S_uy/S_uu")
        ax_p.semilogx(w, est["h1"]["phase_deg"], "-", lw=0.7, color="C7")
        ww = np.geomspace(w.min(), w.max(), 200)
        for i, (name, f) in enumerate((run["fits"] or {}).items()):
            if f is None:
                continue
            h = zoh_response(f["num"], f["den"], 2 * np.pi * ww)
            style = "-" if name == "integrator_lag" else ":"
            ax_m.semilogx(ww, 20 * np.log10(np.abs(h)), style, color=f"C{i + 1}",
                          label=f"fit {name} ({f['fit_pct']:.0f} %)")  # fmt: skip
            ax_p.semilogx(ww, np.degrees(np.unwrap(np.angle(h))), style, color=f"C{i + 1}")
        hp = zoh_response(PAPER_NUM, PAPER_DEN, 2 * np.pi * ww)
        ax_m.semilogx(ww, 20 * np.log10(np.abs(hp)), "k--", lw=0.9, label="paper eq. 53")
        ax_p.semilogx(ww, np.degrees(np.angle(hp)), "k--", lw=0.9)
        beside = run.get("plant_response")
        if beside:
            wb = np.asarray(beside["frequency_hz"])
            ax_m.semilogx(wb, beside["mag_db"], "s", mfc="none", color="C3",
                          label="plant's own sine response")  # fmt: skip
            ax_p.semilogx(wb, beside["phase_deg"], "s", mfc="none", color="C3")
        ax_c.semilogx(w, est["coherence_ry"], ".-", ms=2, lw=0.6, label="r -> y")
        ax_c.semilogx(w, est["coherence_ru"], ".-", ms=2, lw=0.6, label="r -> u")
        ax_c.axhline(result["coherence_min"], color="C3", lw=0.8)
        ax_c.set_ylim(0, 1.05)
        flag = "" if run["valid"] else "  NOT VALID: " + "; ".join(run["problems"])
        ax_m.set_title(f"{result['experiment']['kind']} {run['amplitude_v']:g} V{flag}",
                       fontsize=9)  # fmt: skip
        ax_c.set_xlabel("frequency [Hz]")
        top = ax_m.secondary_xaxis(
            "top", functions=(lambda f: 2 * np.pi * f, lambda om: om / (2 * np.pi))
        )
        top.set_xlabel("frequency [rad/s]")
        for a in (ax_m, ax_p, ax_c):
            a.grid(True, which="both", alpha=0.3)
        ax_c.xaxis.set_major_formatter(_plain_ticks())
        ax_c.xaxis.set_minor_formatter(_plain_ticks(minor=True))
        if col == 0:
            ax_m.set_ylabel("|y/u| [dB re 1 m/V]")
            ax_p.set_ylabel("phase [deg]")
            ax_c.set_ylabel("coherence")
            ax_c.legend(fontsize=7, loc="lower left")
        ax_m.legend(fontsize=6.5, loc="lower left")
    fig.suptitle("Fig. 9 over CAN: rod position / valve voltage, closed-loop identification")
    return fig


def _plain_ticks(*, minor: bool = False) -> Any:
    """Log-axis tick labels as plain numbers (minor ones only at 2, 3 and 5 of a decade)."""
    from matplotlib.ticker import FuncFormatter

    def label(x: float, _pos: int) -> str:
        lead = x / 10 ** math.floor(math.log10(x)) if x > 0 else 0
        if minor and round(lead) not in (2, 3, 5):
            return ""
        return f"{x:g}"

    return FuncFormatter(label)
