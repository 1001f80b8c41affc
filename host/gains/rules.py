"""A commit the firmware refused, explained in one line with its figures; values it takes but
should not get, said as warnings.

The rules themselves, and the exact integer test of each, are the
firmware's (:mod:`firmware_model.calibration`, and the learning ILC's own
DC condition in :mod:`firmware_model.controllers`); this module only says in
physical units which one a set broke and by how much, with the host's one
computation of rho and sigma (:mod:`host.design.ilc`, on eq. 53's nominal P).

:func:`learning_warning` and :func:`advisories` are the other side: sets the
firmware accepts but which misbehave.  The learning ILC will not learn with
a set that fails its DC condition.  :func:`advisories` covers values that no
design condition of the paper excludes but which this bench measured to
misbehave; ``gains set`` and ``gains load`` print each as a warning with its
reason, and push anyway.  The thresholds are measurements of the shipped
scenarios in lock-step (the default plant), re-measured by
tests/host/gains/test_gains_advice.py:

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
from firmware_model.controllers import learning_dc_ok
from firmware_model.params import PARAM_BY_NAME, Q16_ONE, ParamDef, Params
from host.design import ilc as design
from host.design.ilc import FirmwareVerdict
from host.gains.units import format_physical, resolve, short_name, to_raw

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
    shown = f"{short_name(p)} = {format_physical(p, raw)} {p.unit} (raw {raw})"

    p1, p2 = design.P1_EQ53, design.P2_EQ53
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
        sigma = design.sigma(m0, m1, p1, p2)
        return f"{shown}: eq. 52 needs sigma((I - MP)/2) < 1, got {sigma:.4f} (m0 = {m0:g} V/m)"
    if rejection.rule == calib.Rule.SATURATION:
        bound = design.saturation_gain(values.u_max_mv / 1000)
        return (
            f"{shown}: saturation bound |gain| <= u_max / 0.2 m = {bound:g} V/m "
            f"(u_max = {values.u_max_mv / 1000:g} V)"
        )
    return f"{shown}: rejected ({rejection.rule.name})"


def accepted_range(p: ParamDef, values: Params | None = None) -> tuple[int, int, str]:
    """The raw range a commit of ``p`` passes with the other parameters at ``values``
    (default: the table's defaults), and why it is narrower than the table's ('' if not).

    The ILC gains are bounded by the saturation bound of eqs. 52/57 (``|gain| * 0.2 m <=
    u_max``: 60 V/m at 12 V), ``ilc_m0`` also by rho (``m0 > 0``); sigma < 1 allows far
    more than the saturation bound at the default gains (see ``pneubench design``).
    """
    values = values if values is not None else Params()
    lo, hi = p.min_raw, p.max_raw
    if p.name not in ("ilc_m0_q16", "ilc_m1_q16"):
        return lo, hi, ""
    u_max = values.u_max_mv
    bound = u_max * Q16_ONE * 1000 // calib.STROKE_UM  # the largest |raw| the firmware takes
    lo, hi = max(lo, -bound), min(hi, bound)
    why = (
        f"saturation bound |gain| <= u_max / 0.2 m = {design.saturation_gain(u_max / 1000):g} "
        f"V/m at u_max = {u_max / 1000:g} V"
    )
    if p.name == "ilc_m0_q16":
        lo = max(lo, 1)
        why += "; rho needs m0 > 0"
    return lo, hi, why


def advisories(changes: Mapping[str, int]) -> list[str]:
    """One warning per raw value (by table or short name) that the bench measured to misbehave."""
    out = []
    for name, raw in changes.items():
        p = resolve(name)
        value = raw * p.scale_num / p.scale_den
        shown = f"{short_name(p)} = {format_physical(p, raw)} {p.unit}"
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


def firmware_verdict(m0: float, m1: float, alpha: float, u_max_v: float) -> FirmwareVerdict:
    """What the firmware's commit check says of these gains (exact integers, eq. 53's P)."""
    raw = {}
    for name, value in (("ilc_m0", m0), ("ilc_m1", m1), ("ilc_alpha", alpha), ("u_max", u_max_v)):
        p = resolve(name)
        raw[p.name] = to_raw(p, repr(float(value)))
    values = Params(**raw)
    rejection = calib.validate(values)
    return {
        "accepted": rejection is None,
        "raw": raw,
        "reason": None if rejection is None else explain(values, rejection),
    }


def learning_warning(values: Params) -> str | None:
    """Why the learning ILC will not learn with this set, or None.

    The firmware accepts such a set (eq. 58's gains are shared with the
    learning ILC's feedback and may be tuned for ControllerSelect 0), and the
    learning ILC then freezes every trial: :func:`firmware_model.controllers.
    learning_dc_ok`, here in physical units, with the largest Lp it allows.
    """
    if learning_dc_ok(values):
        return None
    p = PARAM_BY_NAME["lilc_lp_q16"]
    shown = f"{short_name(p)} = {format_physical(p, values.lilc_lp_q16)} {p.unit}"
    return f"the learning ILC will not learn with {shown}: {_learning_dc(values)}"


def _learning_dc(values: Params) -> str:
    """The DC condition in physical units: Lp / C(1) against its bounds, the largest Lp."""
    lp = values.lilc_lp_q16 / Q16_ONE
    f = values.lilc_forget_q16 / Q16_ONE
    if values.lilc_fb_select == 1:
        c1 = values.pid_kp_q16 / Q16_ONE
        fb = "the PID's DC gain C(1) = Kp"
    else:
        alpha = values.ilc_alpha_q16 / Q16_ONE
        c1 = (values.ilc_m0_q16 + values.ilc_m1_q16) / Q16_ONE / alpha
        fb = "the eq. 58 feedback's DC gain C(1) = (m0 + m1) / alpha"
    if c1 == 0:
        return f"it would diverge at DC ({fb} is 0: only Lp = 0 is safe)"
    return (
        f"it would diverge at DC (needs {-f + 0.0:g} <= Lp / C(1) < {2 - f:g}, got "
        f"{lp / c1:.3g}; {fb} = {c1:.4g} V/m, so Lp < {(2 - f) * c1:.4g} V/m)"
    )
