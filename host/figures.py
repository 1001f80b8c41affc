"""The design workflow's figures: identification Bode plots (Fig. 9), sigma against m1
(Fig. 10) and the controllers compared (Figs. 13-16).

Drawn with matplotlib on the Agg backend through :mod:`host.plots`' helpers.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from host.metrics import BAND_2MM_M
from host.plots import _pyplot, _save

SCENARIO_FIGURES = {
    "paper-tracking": ("compare_tracking.png", "Figs. 13 and 14: reference tracking"),
    "paper-disturbance": ("compare_disturbance.png", "Figs. 15 and 16: payload disturbance"),
}


def plot_compare(
    curves: dict[str, dict[str, Any]],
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
