"""Float reference of each firmware control law, for tests and benchmarks.

Same equations as ``firmware_model.controllers``, in SI units and doubles, with
no rounding: errors in metres, outputs in volts.  The fixed-point laws must stay
within a stated bound of these on the same error sequences
(tests/firmware_model/test_controllers_vs_float.py).
Coefficients are computed from the same calibration table, converted with
``raw / 2**16``.  The fuzzy laws' rule weight is ``math.cos(x) ** 2`` itself.
"""

from __future__ import annotations

import math

from dbc import PERIOD_S as T_S
from firmware_model.controllers import E_ABS_MAX_UM, TRANSFER_KEEP_Q16, UM_PER_M
from firmware_model.params import Q16_ONE, Params


class FloatIlc58:
    """u[n] = sat((1 - alpha) u[n-1] + m0 e[n] + m1 e[n-1]) in volts."""

    __slots__ = ("m0", "m1", "keep", "u_max", "u", "e_prev")

    def __init__(self, params: Params) -> None:
        self.m0 = params.ilc_m0_q16 / Q16_ONE
        self.m1 = params.ilc_m1_q16 / Q16_ONE
        self.keep = 1.0 - params.ilc_alpha_q16 / Q16_ONE
        self.u_max = params.u_max_mv / 1000.0
        self.reset()

    def reset(self) -> None:
        self.u = 0.0
        self.e_prev = 0.0

    def track(self, u: float, e_prev: float) -> None:
        self.u = min(max(u, -self.u_max), self.u_max)
        self.e_prev = e_prev

    def step(self, e: float) -> float:
        """Error in m -> valve command in V."""
        u = self.keep * self.u + self.m0 * e + self.m1 * self.e_prev
        lim = self.u_max
        if u > lim:
            u = lim
        elif u < -lim:
            u = -lim
        self.u = u
        self.e_prev = e
        return u


class FloatPid:
    """Kp + Ki/s + Kd s/(Tf s + 1), backward Euler, conditional integration, in volts."""

    __slots__ = ("kp", "ki_t", "a", "b", "i_max", "u_max", "i", "d", "e_prev", "primed")

    def __init__(self, params: Params) -> None:
        tf = params.pid_tf_q16 / Q16_ONE
        kd = params.pid_kd_q16 / Q16_ONE
        self.kp = params.pid_kp_q16 / Q16_ONE
        self.ki_t = params.pid_ki_q16 / Q16_ONE * T_S
        self.a = tf / (tf + T_S)
        self.b = kd / (tf + T_S)
        self.i_max = params.pid_i_limit_mv / 1000.0
        self.u_max = params.u_max_mv / 1000.0
        self.reset()

    def reset(self) -> None:
        self.i = 0.0
        self.d = 0.0
        self.e_prev = 0.0
        self.primed = False

    def track(self, u: float, e_prev: float) -> None:
        self.i = min(max(u - self.kp * e_prev, -self.i_max), self.i_max)
        self.d = 0.0
        self.e_prev = e_prev
        self.primed = True

    def step(self, e: float) -> float:
        """Error in m -> valve command in V."""
        if not self.primed:
            self.e_prev = e
            self.primed = True
        p = self.kp * e
        d = self.a * self.d + self.b * (e - self.e_prev)
        d = min(max(d, -24.0), 24.0)
        i = min(max(self.i + self.ki_t * e, -self.i_max), self.i_max)
        u = p + i + d
        lim = self.u_max
        if u > lim:
            u = lim
            if e > 0:
                i = self.i
        elif u < -lim:
            u = -lim
            if e < 0:
                i = self.i
        self.i = i
        self.d = d
        self.e_prev = e
        return u


class FloatLearningIlc:
    """Trial-domain learning ILC of firmware_model.controllers.LearningIlc, in volts.

    The same trials, validity rules and trial-end update (:meth:`learn`: the
    learning filter with its lead, then the zero-phase Q-filter forward and
    backward over the trial), in doubles with no rounding.
    """

    def __init__(self, params: Params) -> None:
        self.fb: FloatIlc58 | FloatPid = (
            FloatPid(params) if params.lilc_fb_select == 1 else FloatIlc58(params)
        )
        self.lp = params.lilc_lp_q16 / Q16_ONE
        self.ld = params.lilc_ld_q16 / Q16_ONE
        self.q = params.lilc_q_q16 / Q16_ONE
        self.keep = 1.0 - params.lilc_forget_q16 / Q16_ONE
        self.lead = params.lilc_lead
        self.n = params.lilc_trial_len
        self.sat_max = self.n * params.lilc_sat_pct // 100
        self.ff_max = params.lilc_ff_limit_mv / 1000.0
        self.u_max = params.u_max_mv / 1000.0
        self.uff = [0.0] * self.n
        self.ebuf = [0.0] * self.n
        self.reset()

    def reset(self) -> None:
        """Clear the trial in progress and the feedback law; the stored trial is kept."""
        self.idx = -1
        self.cur_valid = False
        self.sat_count = 0
        self.ff = 0.0
        self.fb.reset()

    def track(self, u: float, e_prev: float) -> None:
        self.fb.track(u - self.ff, e_prev)

    def note_missing(self) -> None:
        self.cur_valid = False
        if 0 <= self.idx < self.n:
            self._advance()

    def _advance(self) -> None:
        self.idx += 1
        if self.idx == self.n and self.cur_valid:
            self.learn()

    def step(self, e: float, trial_start: int) -> float:
        """Error in m (and the TrialStart bit) -> valve command in V."""
        if trial_start:
            self.idx = 0
            self.cur_valid = True
            self.sat_count = 0
        i = self.idx
        in_trial = 0 <= i < self.n
        if in_trial:
            self.ff = self.uff[i]
            self.ebuf[i] = e
        u = self.ff + self.fb.step(e)
        u = min(max(u, -self.u_max), self.u_max)
        saturated = abs(u) == self.u_max
        if in_trial:
            if saturated:
                self.sat_count += 1
                if self.sat_count > self.sat_max:
                    self.cur_valid = False
            self._advance()
        return u

    def learn(self) -> None:
        """uff <- Q[sat((1 - f) uff + Lp e(+l) + Ld (e(+l) - e(+l-1)))], Q forward then backward."""
        n, e, q = self.n, self.ebuf, self.q
        v = [0.0] * n
        s = 0.0
        for i in range(n):
            e1 = e[min(i + self.lead, n - 1)]
            e0 = e[min(i + self.lead - 1, n - 1)]
            w = self.keep * self.uff[i] + self.lp * e1 + self.ld * (e1 - e0)
            w = min(max(w, -self.ff_max), self.ff_max)
            s = w if i == 0 else q * s + (1.0 - q) * w
            v[i] = s
        s = v[n - 1]
        for i in range(n - 1, -1, -1):
            s = q * s + (1.0 - q) * v[i]
            self.uff[i] = s


class FloatTransfer:
    """Bumpless take-over offset of the fuzzy laws, in volts (BumplessTransfer's twin)."""

    __slots__ = ("bump", "pending", "armed", "keep")

    def __init__(self) -> None:
        self.keep = TRANSFER_KEEP_Q16 / Q16_ONE
        self.reset()

    def reset(self) -> None:
        self.bump = 0.0
        self.pending = 0.0
        self.armed = False

    def arm(self, u: float) -> None:
        self.pending = u
        self.armed = True

    def apply(self, u: float) -> float:
        if self.armed:
            self.bump = self.pending - u
            self.armed = False
        else:
            self.bump *= self.keep
        return u + self.bump


def _sat(u: float, lim: float) -> float:
    return min(max(u, -lim), lim)


class FloatIt2Fuzzy:
    """Eq. 61: eta1 (K1 x + G1 x_prev) + (1 - eta1) (K2 x + G2 x_prev), eta1 = cos^2 x, in volts."""

    __slots__ = ("k1", "k2", "g1", "g2", "u_max", "e_prev", "transfer")

    def __init__(self, params: Params) -> None:
        self.k1 = params.it2_k1_q16 / Q16_ONE
        self.k2 = params.it2_k2_q16 / Q16_ONE
        self.g1 = params.it2_g1_q16 / Q16_ONE
        self.g2 = params.it2_g2_q16 / Q16_ONE
        self.u_max = params.u_max_mv / 1000.0
        self.transfer = FloatTransfer()
        self.reset()

    def reset(self) -> None:
        self.e_prev = 0.0
        self.transfer.reset()

    def track(self, u: float, e_prev: float) -> None:
        self.e_prev = e_prev
        self.transfer.arm(u)

    def step(self, e: float) -> float:
        """Error in m -> valve command in V."""
        eta1 = math.cos(e) ** 2
        v1 = self.k1 * e + self.g1 * self.e_prev
        v2 = self.k2 * e + self.g2 * self.e_prev
        self.e_prev = e
        return _sat(self.transfer.apply(eta1 * v1 + (1.0 - eta1) * v2), self.u_max)


class FloatTsObserver:
    """T-S observer law: e_pred = a e_hat - b u, e_hat = e_pred + l (e - e_pred), in volts."""

    __slots__ = (
        "k1",
        "k2",
        "a",
        "b",
        "l",
        "u_max",
        "e_max",
        "ehat",
        "u_prev",
        "primed",
        "transfer",
    )

    def __init__(self, params: Params) -> None:
        self.k1 = params.tso_k1_q16 / Q16_ONE
        self.k2 = params.tso_k2_q16 / Q16_ONE
        self.a = params.tso_a_q16 / Q16_ONE
        self.b = params.tso_b_q16 / Q16_ONE / UM_PER_M  # m/V
        self.l = params.tso_l_q16 / Q16_ONE
        self.u_max = params.u_max_mv / 1000.0
        self.e_max = E_ABS_MAX_UM / UM_PER_M
        self.transfer = FloatTransfer()
        self.reset()

    def reset(self) -> None:
        self.ehat = 0.0
        self.u_prev = 0.0
        self.primed = False
        self.transfer.reset()

    def track(self, u: float, e_prev: float) -> None:
        self.ehat = e_prev
        self.u_prev = u
        self.primed = True
        self.transfer.arm(u)

    def step(self, e: float) -> float:
        """Error in m -> valve command in V."""
        pred = self.a * self.ehat - self.b * self.u_prev if self.primed else e
        self.primed = True
        ehat = _sat(pred + self.l * (e - pred), self.e_max)
        h1 = math.cos(ehat) ** 2
        u = _sat(self.transfer.apply((h1 * self.k1 + (1.0 - h1) * self.k2) * ehat), self.u_max)
        self.ehat = ehat
        self.u_prev = u
        return u
