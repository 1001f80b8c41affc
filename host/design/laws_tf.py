"""The firmware's control laws as python-control transfer functions (small signal, T = 10 ms).

Each is the z-domain form of the law's difference equation in
:mod:`firmware_model.controllers` at a parameter set, error (m) in, command
(V) out, without its saturation; the fuzzy laws at zero error (rule weight
cos^2(0) = 1), where they are linear.  Used for loop margins on identified
plants (:mod:`host.studies.identify`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from dbc import PERIOD_S as T_S
from firmware_model.controllers import UM_PER_M
from firmware_model.params import Q16_ONE, Params
from host.base.errors import UsageError

if TYPE_CHECKING:  # python-control is imported when a law is built
    from control import TransferFunction

LINEAR_LAWS = ("ilc", "pid", "it2_fuzzy", "ts_observer")


def law_tf(name: str, params: Params) -> TransferFunction:
    """``control.TransferFunction`` (dt = 10 ms) of the law ``name`` at ``params``."""
    import control

    q = Q16_ONE
    if name == "ilc":  # (m0 + m1 z^-1) / (1 - (1 - alpha) z^-1)
        keep = 1 - params.ilc_alpha_q16 / q
        return control.tf([params.ilc_m0_q16 / q, params.ilc_m1_q16 / q], [1, -keep], T_S)
    if name == "pid":  # Kp + Ki T z/(z - 1) + Kd/(Tf + T) (z - 1)/(z - a)
        kp, ki = params.pid_kp_q16 / q, params.pid_ki_q16 / q
        kd, tf = params.pid_kd_q16 / q, params.pid_tf_q16 / q
        a = tf / (tf + T_S)
        c = control.tf([kp], [1], T_S) + control.tf([ki * T_S, 0], [1, -1], T_S)
        return c + control.tf([kd / (tf + T_S), -kd / (tf + T_S)], [1, -a], T_S)
    if name == "it2_fuzzy":  # eta_1 = 1: K1 + G1 z^-1
        return control.tf([params.it2_k1_q16 / q, params.it2_g1_q16 / q], [1, 0], T_S)
    if name == "ts_observer":  # h_1 = 1: K1 l z / (z - (1 - l)(a - b K1))
        k1, obs_l = params.tso_k1_q16 / q, params.tso_l_q16 / q
        a, b = params.tso_a_q16 / q, params.tso_b_q16 / q / UM_PER_M
        return control.tf([k1 * obs_l, 0], [1, -(1 - obs_l) * (a - b * k1)], T_S)
    raise UsageError(f"no linear form for controller {name!r} (have {', '.join(LINEAR_LAWS)})")
