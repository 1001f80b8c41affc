"""Bode plots in the unit the options take: Hz below, rad/s on top, both axes labelled."""

from __future__ import annotations

import math

import numpy as np

from host.analysis.figures import bode_figure


def _result() -> dict:
    f_hz = np.geomspace(0.5, 10.0, 12)
    w = 2 * math.pi * f_hz
    mag = list(-20 * np.log10(w))
    est = {
        "omega_rad_s": list(w), "good": [True] * 12,
        "indirect": {"mag_db": mag, "phase_deg": [-90.0] * 12},
        "h1": {"mag_db": mag, "phase_deg": [-90.0] * 12},
        "coherence_ry": [0.99] * 12, "coherence_ru": [0.99] * 12,
    }  # fmt: skip
    run = {"estimate": est, "fits": {}, "plant_response": None, "valid": True, "problems": [],
           "amplitude_v": 3.0}  # fmt: skip
    return {"amplitudes": [run], "coherence_min": 0.9, "experiment": {"kind": "sweep"}}


def test_the_identify_bode_plot_is_in_hz_with_rad_s_on_top() -> None:
    import matplotlib.pyplot as plt

    fig = bode_figure(_result())
    try:
        mag_ax, coh_ax = fig.axes[0], fig.axes[2]
        assert coh_ax.get_xlabel() == "frequency [Hz]"
        x = mag_ax.get_lines()[0].get_xdata()
        assert min(x) == np.float64(0.5) and max(x) == np.float64(10.0)  # Hz, as --band
        tops = [a for a in mag_ax.child_axes + fig.axes if a.get_xlabel() == "frequency [rad/s]"]
        assert len(tops) == 1  # the secondary axis over the magnitude panel
        assert mag_ax.get_ylabel() and coh_ax.get_ylabel()
    finally:
        plt.close(fig)
