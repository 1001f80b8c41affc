"""The linear test plant the learning ILC is designed and tested on."""

from __future__ import annotations

import math

from firmware_model.controllers import LearningIlc

UV_PER_V = 1_000_000

LINEAR_PLANT_GAINS = {"lilc_lp_q16": 200 << 16, "lilc_lead": 6}
"""Learning gains designed for the linear test plant below (tests/host/design/test_ilc_design.py:
its convergence condition gives 0.59 < 1 on the plant's exact model)."""


LINEAR_PLANT_POLE = math.exp(-0.01 / 0.02)
"""The linear test plant: an integrator behind a 20 ms velocity lag, 0.05 m/s per V."""


def linear_plant_run(
    lilc: LearningIlc, trials: int, n: int
) -> tuple[list[float], list[float], list[float]]:
    """Trials of a cosine cycle on the linear test plant: RMS error per trial (um), and the
    position (m) and valve command (V) at every tick."""
    y, v, u = 0.05, 0.0, 0
    a = LINEAR_PLANT_POLE
    rms, ys, us = [], [], []
    for _ in range(trials):
        se = 0
        for i in range(n):
            y += 0.01 * v
            v = a * v + (1 - a) * 0.05 * u / UV_PER_V
            e = round((0.1 - 0.05 * math.cos(2 * math.pi * i / n) - y) * 1e6)
            u = lilc.step(e, 1 if i == 0 else 0)
            se += e * e
            ys.append(y)
            us.append(u / UV_PER_V)
        rms.append(math.sqrt(se / n))
    return rms, ys, us
