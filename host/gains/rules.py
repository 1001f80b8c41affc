"""A commit the firmware refused, explained in one line; values it accepts but should not get.

The rules themselves, and the exact integer test of each, are the
firmware's (:mod:`firmware_model.calibration`); :func:`explain` only says in
physical units which one a set broke and by how much.

:func:`advisories` is the other side: values that no design condition of the
paper excludes (so the firmware accepts them) but which this bench measured
to misbehave.  ``gains set`` and ``gains load`` print each as a warning with
its reason, and push anyway.  The thresholds are measurements of the shipped
scenarios in lock-step (the default plant), re-measured by
tests/test_gains_advice.py:

- ``pid_kp``: from :data:`PID_KP_LIMIT_CYCLE_V_M` the PID of eq. 60
  oscillates in paper-tracking's last hold (13-16 mm peak to peak from 1200
  to 10000 V/m, against 0.03 mm at 1100; at 10000 V/m 89 % of the ticks are
  at +-12 V).  The paper's Kp is 100.
- ``ilc_alpha``: below :data:`ILC_ALPHA_MIN` eq. 58 oscillates in the holds
  (paper-tracking's last 3 s: 31 mm peak to peak at 0, 27 mm at 0.02, 8 mm
  at 0.05, 0.03 mm at 0.1).  Eq. 57 allows [0, 1): with alpha = 0 the law
  is an integrator, and this plant integrates too.  The paper's is 0.25.
- ``max_step``: the rod moves up to :data:`ROD_STEP_MAX_M` per period in the
  shipped scenarios (paper-tracking's first step, both controllers); a
  smaller plausibility bound refuses genuine positions as ``rate`` and the
  node goes SAFE (5 mm does, on paper-tracking's first step).
"""

from __future__ import annotations

from collections.abc import Mapping

from firmware_model import calibration as calib
from firmware_model.params import PARAM_BY_NAME, Q16_ONE, Params
from host.gains.units import format_physical, resolve

PID_KP_LIMIT_CYCLE_V_M = 1200
"""pid_kp (V/m) from which paper-tracking's PID limit-cycles (measured; 1100 holds)."""
ILC_ALPHA_MIN = 0.1
"""ilc_alpha below which eq. 58 oscillates in paper-tracking's holds (measured; 0.05: 8 mm)."""
ROD_STEP_MAX_M = 0.0058
"""Largest rod movement in one period in the shipped scenarios (m, measured)."""


def explain(values: Params, rejection: calib.Rejection) -> str:
    """One line: which parameter, which rule, with the figures."""
    p = PARAM_BY_NAME[rejection.param]
    raw = getattr(values, p.name)
    shown = f"{p.name} = {format_physical(p, raw)} {p.unit} (raw {raw})"
    p1 = calib.P1_NUM / calib.P_DEN
    p2 = calib.P2_NUM / calib.P_DEN
    m0 = values.ilc_m0_q16 / Q16_ONE
    m1 = values.ilc_m1_q16 / Q16_ONE
    if rejection.rule == calib.Rule.RANGE:
        lo, hi = format_physical(p, p.min_raw), format_physical(p, p.max_raw)
        return f"{shown} is outside the table range [{lo}, {hi}] {p.unit}"
    if rejection.rule == calib.Rule.RHO:
        rho = 1 - m0 * p1
        return (
            f"{shown}: eqs. 52/57 need rho(I - MP) = 1 - m0*P1 in [0, 1), got {rho:.4f} "
            f"(0 < m0 <= {1 / p1:.0f} V/m)"
        )
    if rejection.rule == calib.Rule.SIGMA:
        a = 1 - m0 * p1
        b = m0 * p2 + m1 * p1
        sigma = (abs(b) + (4 * a * a + b * b) ** 0.5) / 4
        return f"{shown}: eq. 52 needs sigma((I - MP)/2) < 1, got {sigma:.4f} (m0 = {m0:g} V/m)"
    if rejection.rule == calib.Rule.SATURATION:
        bound = values.u_max_mv / 1000 / (calib.STROKE_UM / 1e6)
        return (
            f"{shown}: saturation bound |gain| <= u_max / 0.2 m = {bound:g} V/m "
            f"(u_max = {values.u_max_mv / 1000:g} V)"
        )
    return f"{shown}: rejected ({rejection.rule.name})"


def advisories(changes: Mapping[str, int]) -> list[str]:
    """One warning per raw value (by table or short name) that the bench measured to misbehave."""
    out = []
    for name, raw in changes.items():
        p = resolve(name)
        value = raw * p.scale_num / p.scale_den
        shown = f"{p.name} = {format_physical(p, raw)} {p.unit}"
        if p.name == "pid_kp_q16" and value >= PID_KP_LIMIT_CYCLE_V_M:
            out.append(
                f"{shown}: no design condition bounds Kp, but from {PID_KP_LIMIT_CYCLE_V_M} V/m "
                "the PID limit-cycles between the valve's stops on this plant (paper-tracking: "
                "13-16 mm peak to peak, 89 % of ticks at +-12 V at 10000 V/m; 1100 holds); "
                "the paper's Kp is 100"
            )
        elif p.name == "ilc_alpha_q16" and value < ILC_ALPHA_MIN:
            out.append(
                f"{shown}: eq. 57 allows [0, 1), but below {ILC_ALPHA_MIN:g} eq. 58 is (nearly) "
                "an integrator on a plant that integrates: the holds oscillate (paper-tracking: "
                "31 mm peak to peak at 0, 8 mm at 0.05, none at 0.1); the paper's is 0.25"
            )
        elif p.name == "max_step_um" and value < ROD_STEP_MAX_M:
            out.append(
                f"{shown}: the rod moves up to {ROD_STEP_MAX_M * 1e3:g} mm per period in the "
                "shipped scenarios; a smaller bound refuses genuine positions as 'rate' and the "
                "node goes SAFE (5 mm does on paper-tracking's first step)"
            )
    return out
