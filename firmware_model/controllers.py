"""The position control laws, in fixed point, as the MCU runs them.

CMSIS-DSP shape: one instance type per law; :meth:`init` derives runtime
coefficients from the :class:`~firmware_model.params.Params` struct (done once,
and again only when a calibration commit changes the set; state is kept),
:meth:`reset` clears state only, :meth:`step` is the one hot path, called once
per 100 Hz period.  :meth:`track` makes a law take over from whatever output
was applied before (bumpless switching).

Units (integer, see docs/firmware.md for the full table):

====================  ===========================================
``*_um``              micrometres, int32 (rod position, error)
``*_uv``              microvolts, int32 (controller outputs)
``*_mv``              millivolts, int32 (limits, valve command)
``*_q16``             Q16.16, int32 (gains in V/m: gain * um = uV)
``*_q30``, ``*_q32``  derived coefficients, Q2.30 int32 / Q32 int64
``*_q8``              Q8 microvolts (the fuzzy laws' rule outputs)
====================  ===========================================

The laws: eq. 58 ILC (:class:`Ilc58`), eq. 60 PID (:class:`Pid`), the
trial-domain learning ILC (:class:`LearningIlc`), and the paper's two
comparison controllers, the IT2 T-S fuzzy memory state feedback of eq. 61
(:class:`It2Fuzzy`) and the T-S fuzzy observer-based controller
(:class:`TsObserver`).

Every input error is bounded by validation in the node: ``|e_um| <= E_ABS_MAX_UM``
(both position and setpoint are in [-1000, 201000] um).  With that bound and the
parameter table's raw limits, no int64 accumulator below can overflow: each
step's "Scaling and overflow" note gives the worst case.

Pure: standard library only, integers only.
"""

from __future__ import annotations

from array import array

from firmware_model.fixedpoint import c_div, clamp, div_round, rshift_round
from firmware_model.params import Q16_ONE, Params

PERIOD_HZ = 100
"""Control rate; the sample time is 1 / PERIOD_HZ = 10 ms."""

E_ABS_MAX_UM = 202_000
"""Largest |setpoint - position| the node can pass on (both in [-1000, 201000] um)."""

U_ABS_MAX_UV = 12_000_000
"""Largest valve command the hardware takes: 12 V."""

D_ABS_MAX_UV = 2 * U_ABS_MAX_UV
"""PID derivative term clamp (twice the output range: the clamp never bites in normal use)."""

LILC_N_MAX = 1000
"""Learning ILC trial buffer capacity in samples (10 s at 100 Hz)."""

LILC_BUFFER_BYTES = LILC_N_MAX * (4 + 4)
"""Trial memory: one int32 feedforward (uV) and one int32 error (um) per sample = 8000 bytes."""

LILC_MID_SHIFT = 9
"""Between the Q-filter's two passes the stored trial holds Q7 uV (Q16 >> 9): fits int32."""

CTRL_ILC = 0
CTRL_PID = 1
CTRL_LEARNING_ILC = 2
CTRL_IT2_FUZZY = 3
CTRL_TS_OBSERVER = 4

Q30_ONE = 1 << 30
UM_PER_M = 1_000_000

# cos^2(x) = 1 - s (1 - s (1/3 - s (2/45 - s/315))) with s = x^2: its Taylor series to x^8
COS2_C3_Q30 = 357_913_941  # 1/3 in Q30, rounded
COS2_C4_Q30 = 47_721_859  # 2/45 in Q30, rounded
COS2_C5_Q30 = 3_408_704  # 1/315 in Q30, rounded

TRANSFER_KEEP_Q16 = 57_344
"""Fuzzy laws' take-over: the offset keeps 7/8 per period (a half-life of ~50 ms)."""


def cos2_q30(x_q16: int) -> int:
    """cos^2(x) in Q30 for an error x in metres, given as Q16 micrometres.

    The rule weight of eq. 61, ``eta_1(x) = cos^2(x)``, with x in metres as
    the gains are in V/m.  |x| is clamped to E_ABS_MAX_UM (0.202 m), where the
    series to x^8 is exact to 1.6e-11 (its first omitted term, 2 x^10 / 14175).

    Scaling and overflow: x_q30 = |x_q16| * 2^14 / 10^6 <= 2.17e8 (the product
    1.32e10 * 2^14 < 2^48); s = x_q30^2 >> 30 <= 4.4e7 (product < 2^56); each
    Horner product s * t <= 4.4e7 * 2^30 < 2^56.  Five roundings of <= 0.5 LSB,
    damped by s <= 0.041: the result is within 2 LSB (1.9e-9) of cos^2(x).
    """
    ax = x_q16 if x_q16 >= 0 else -x_q16
    lim = E_ABS_MAX_UM * Q16_ONE
    if ax > lim:
        ax = lim
    x_q30 = div_round(ax * (1 << 14), UM_PER_M)
    s = rshift_round(x_q30 * x_q30, 30)
    t = COS2_C4_Q30 - rshift_round(s * COS2_C5_Q30, 30)
    t = COS2_C3_Q30 - rshift_round(s * t, 30)
    t = Q30_ONE - rshift_round(s * t, 30)
    return Q30_ONE - rshift_round(s * t, 30)


class Ilc58:
    """ILC of eq. 58, read sample by sample (the paper's N = 2 reading).

    ``u[n] = sat((1 - alpha) u[n-1] + m0 e[n] + m1 e[n-1])`` with the defaults
    ``alpha = 0.25``, ``m0 = m1 = 60 V/m``: the lag compensator
    60 (1 + z^-1) / (1 - 0.75 z^-1), DC gain 480 V/m, no integrator.  ``u[n-1]``
    is the saturated output of the previous step; ``e[n]`` is computed from the
    feedback measured at the end of period n and ``u[n]`` is applied during
    period n + 1 (zero-order hold, no extra delay).  After :meth:`reset` the
    previous output and error are zero.
    """

    __slots__ = ("m0_q16", "m1_q16", "keep_q16", "u_max_uv", "u_uv", "e_prev_um")

    def __init__(self, params: Params) -> None:
        self.init(params)
        self.reset()

    def init(self, params: Params) -> None:
        """Derive coefficients: keep = 1 - alpha (Q16), output limit in uV."""
        self.m0_q16 = params.ilc_m0_q16
        self.m1_q16 = params.ilc_m1_q16
        self.keep_q16 = Q16_ONE - params.ilc_alpha_q16
        self.u_max_uv = params.u_max_mv * 1000

    def reset(self) -> None:
        self.u_uv = 0
        self.e_prev_um = 0

    def track(self, u_uv: int, e_prev_um: int) -> None:
        """Take over from an applied output ``u_uv`` and the previous error (bumpless)."""
        self.u_uv = clamp(u_uv, -self.u_max_uv, self.u_max_uv)
        self.e_prev_um = e_prev_um

    def step(self, e_um: int) -> int:
        """One period: error in um -> valve command in uV.

        Scaling and overflow: one int64 accumulator in Q16 uV,
        ``keep_q16 * u_uv + m0_q16 * e + m1_q16 * e_prev``; worst case
        2**16 * 1.2e7 + 2 * 1.31e9 * 2.02e5 < 2**49.  One rounding
        (:func:`rshift_round` by 16, half away from zero, <= 0.5 uV), then
        saturation to +-u_max.  Multiplying 0.75 * u as ``u * 49152`` in int32
        would overflow for |u| > 43.7 mV; the int64 accumulator cannot.
        """
        lim = self.u_max_uv
        acc = self.keep_q16 * self.u_uv + self.m0_q16 * e_um + self.m1_q16 * self.e_prev_um
        # rshift_round(acc, 16), inlined as the C static inline would be
        u = (acc + 0x8000) >> 16 if acc >= 0 else -((0x8000 - acc) >> 16)
        if u > lim:
            u = lim
        elif u < -lim:
            u = -lim
        self.u_uv = u
        self.e_prev_um = e_um
        return u


class Pid:
    """PID of eq. 60: C(s) = Kp + Ki/s + Kd s / (Tf s + 1), Kp = 100, Ki = 10, Kd = 1, Tf = 1/8.

    Discretisation (T = 10 ms), on the error (eq. 60 sits in a unity feedback loop):

    * P: ``Kp e[n]``
    * I: backward Euler, ``I[n] = I[n-1] + Ki T e[n]``, kept in Q32 uV (2.3e-10 uV
      resolution, so it never stalls: 1 um of error adds 0.1 uV per sample);
      clamped to +-pid_i_limit; conditional integration for anti-windup: when the
      output saturates and the error pushes further into saturation the
      integrator keeps its previous value.
    * D: backward Euler of the filtered derivative,
      ``D[n] = Tf/(Tf+T) D[n-1] + Kd/(Tf+T) (e[n] - e[n-1])``, clamped to +-24 V;
      the first step after :meth:`reset` uses ``e[n-1] = e[n]`` (no derivative kick).
    * output ``sat(P + I + D)`` at +-u_max.
    """

    __slots__ = (
        "kp_q16",
        "ki_t_q32",
        "a_q30",
        "b_q16",
        "i_max_q32",
        "u_max_uv",
        "i_q32",
        "d_uv",
        "e_prev_um",
        "primed",
        "p_uv",
        "i_uv",
    )

    def __init__(self, params: Params) -> None:
        self.init(params)
        self.reset()

    def init(self, params: Params) -> None:
        """Derive the period-dependent coefficients once.

        ``ki_t_q32 = Ki T`` in Q32 (uV per um per sample); ``a_q30 = Tf/(Tf+T)``
        in Q30; ``b_q16 = Kd/(Tf+T)`` in Q16 V/m.  Each is rounded half away from
        zero: relative error <= 2**-31 (a), 2**-33 (Ki T), 0.5 / b_q16 (b).
        """
        tf_x100_q16 = PERIOD_HZ * params.pid_tf_q16  # 100 Tf in Q16
        den_q16 = tf_x100_q16 + Q16_ONE  # (Tf + T) / T in Q16
        self.kp_q16 = params.pid_kp_q16
        self.ki_t_q32 = div_round(params.pid_ki_q16 << 16, PERIOD_HZ)
        self.a_q30 = div_round(tf_x100_q16 << 30, den_q16)
        self.b_q16 = div_round((PERIOD_HZ * params.pid_kd_q16) << 16, den_q16)
        self.i_max_q32 = (params.pid_i_limit_mv * 1000) << 32
        self.u_max_uv = params.u_max_mv * 1000

    def reset(self) -> None:
        self.i_q32 = 0
        self.d_uv = 0
        self.e_prev_um = 0
        self.primed = False
        self.p_uv = 0
        self.i_uv = 0

    def track(self, u_uv: int, e_prev_um: int) -> None:
        """Take over bumplessly: set I so that P(e_prev) + I = u_uv, D = 0."""
        i_uv = u_uv - rshift_round(self.kp_q16 * e_prev_um, 16)
        self.i_q32 = clamp(i_uv << 32, -self.i_max_q32, self.i_max_q32)
        self.d_uv = 0
        self.e_prev_um = e_prev_um
        self.primed = True

    def step(self, e_um: int) -> int:
        """One period: error in um -> valve command in uV.

        Scaling and overflow (worst cases from the table's raw limits):
        P = kp_q16 * e <= 6.6e8 * 2.02e5 < 2**57, rounded by 16 -> uV;
        I in Q32 uV, |I| <= 1.2e7 * 2**32 < 2**56 after the clamp, increment
        <= 4.3e11 * 2.02e5 < 2**57; D: a_q30 * d <= 2**30 * 2.4e7 < 2**55 and
        b_q16 * de <= 3.3e9 * 4.04e5 < 2**51, each rounded to uV, sum clamped
        to +-24 V.  Output clamped to +-u_max.
        """
        if not self.primed:
            self.e_prev_um = e_um
            self.primed = True
        p_uv = rshift_round(self.kp_q16 * e_um, 16)
        d_uv = rshift_round(self.a_q30 * self.d_uv, 30) + rshift_round(
            self.b_q16 * (e_um - self.e_prev_um), 16
        )
        if d_uv > D_ABS_MAX_UV:
            d_uv = D_ABS_MAX_UV
        elif d_uv < -D_ABS_MAX_UV:
            d_uv = -D_ABS_MAX_UV
        i_max = self.i_max_q32
        i_q32 = self.i_q32 + self.ki_t_q32 * e_um
        if i_q32 > i_max:
            i_q32 = i_max
        elif i_q32 < -i_max:
            i_q32 = -i_max
        i_uv = rshift_round(i_q32, 32)
        u = p_uv + i_uv + d_uv
        lim = self.u_max_uv
        if u > lim:
            u = lim
            if e_um > 0:  # pushing further up: freeze the integrator
                i_q32 = self.i_q32
        elif u < -lim:
            u = -lim
            if e_um < 0:
                i_q32 = self.i_q32
        self.i_q32 = i_q32
        self.d_uv = d_uv
        self.e_prev_um = e_um
        self.p_uv = p_uv
        self.i_uv = i_uv
        return u


def learning_dc_ok(params: Params) -> bool:
    """The learning ILC's convergence condition at DC, exact on the raw values.

    At w = 0 the condition ``|Q| |(1 - f) - e^(jwl) L P| < 1`` needs no model:
    the zero-phase Q has DC gain 1, the lead is 1, L(1) = Lp, and the plant
    integrates (the rod moves while the valve is open), so ``P(1) = G / (1 +
    G C) -> 1 / C(1)`` whatever the plant's other parameters, C(1) being the
    stabilising feedback's DC gain.  The condition is ``-f <= x < 2 - f``
    with ``x = Lp / C(1)``; outside it the learned feedforward grows from trial
    to trial.  In integers ``x = num / (2^16 den)``: eq. 58, C(1) = (m0 + m1) /
    alpha, so ``num = lp * alpha`` and ``den = m0 + m1`` (all Q16); the PID
    without Ki, C(1) = Kp, so ``num = lp * 2^16`` and ``den = kp``; with an
    integrator in the feedback (alpha = 0, or the PID with Ki > 0) x = 0.  With
    no DC feedback at all (``den == 0``) P(1) is infinite and only Lp = 0 is
    safe.  The test is then ``-f den <= num < (2^17 - f) den`` for ``den > 0``.

    Scaling and overflow: ``|num| <= 1.32e8 * 2**16 < 2**43``, ``|den| <=
    2.7e9 < 2**32``, so ``(2**17 - f) * den < 2**49``: int64 throughout.
    """
    lp = params.lilc_lp_q16
    f = params.lilc_forget_q16
    if params.lilc_fb_select == 1:
        if params.pid_ki_q16 > 0:
            return True
        num, den = lp * Q16_ONE, params.pid_kp_q16
    else:
        if params.ilc_alpha_q16 == 0:
            return True
        num, den = lp * params.ilc_alpha_q16, params.ilc_m0_q16 + params.ilc_m1_q16
    if den == 0:
        return lp == 0
    if den < 0:
        num, den = -num, -den
    return -f * den <= num < (2 * Q16_ONE - f) * den


class LearningIlc:
    """Trial-domain learning ILC (eqs. 44 and 50) beside a stabilising feedback law.

    During trial k, at sample i (0 <= i < N, N = lilc_trial_len):

    ``u[i] = sat(uff_k[i] + fb(e_k[i]))``, and ``e_k[i]`` is recorded in place.

    At the end of a valid trial (its N-th sample) the stored trial is updated
    for the next one (Bristow, Tharayil and Alleyne, "A survey of iterative
    learning control", IEEE Control Systems Magazine 26(3), 2006):

    ``w[i] = sat_ff((1 - f) uff_k[i] + Lp e_k[i+l] + Ld (e_k[i+l] - e_k[i+l-1]))``
    ``uff_{k+1} = Q w``

    * L, the learning filter: a gain Lp (P-type; Ld adds a D-type term) with
      a lead of l = lilc_lead samples, which matches the phase lag of the
      closed loop (valve, chambers, rod, feedback) seen from the feedforward;
      indices past N - 1 read ``e_k[N-1]``;
    * Q, a zero-phase low-pass: the first-order filter ``v[i] = q v[i-1] +
      (1 - q) w[i]`` run forward over the trial and then backward (the whole
      trial is known, so no causality is needed), magnitude
      ``(1 - q)^2 / (1 - 2 q cos(w) + q^2)``, phase zero, DC gain 1; each pass
      starts from its first input (``v[0] = w[0]``, backward from ``v[N-1]``);
    * f = lilc_forget (eq. 50's alpha), sat_ff = +-lilc_ff_limit;
    * fb = eq. 58 ILC (lilc_fb_select = 0) or PID (1), an instance of its own.

    The error converges monotonically (trial to trial, in the 2-norm) when
    ``||Q ((1 - f) - z^l L P)||_inf < 1``, P the closed loop from the
    feedforward to the position; docs/firmware.md gives the design.  At DC
    the condition needs no model (:func:`learning_dc_ok`): with a parameter
    set that fails it every trial is invalid, so the law never learns (it
    replays the stored trial and flags each trial frozen).

    Memory: one stored trial, ``uff`` (int32 uV) and ``e`` (int32 um),
    LILC_N_MAX samples each = LILC_BUFFER_BYTES bytes, nothing else per
    sample.  Work: O(1) per period during a trial (read uff[i], write e[i]);
    the update runs once, at the trial's end, in place: two passes of N
    samples (:meth:`learn`, started by :meth:`run_due_update` after the last
    sample's command is out), which an MCU does in the 10 ms before the next
    trial's first sample (at N = 1000, 2000 multiply-accumulates).  It cannot
    be spread over the periods of the next trial: the backward pass starts at
    the trial's last sample and ends at its first, which is needed first.

    Trials: a trial starts at a sample with TrialStart = 1 and is complete
    after N samples; after that the last feedforward value is held until the
    next TrialStart.  A trial is *valid* when the parameters pass
    :func:`learning_dc_ok`, it ran all N samples, every sample had fresh valid
    data (:meth:`note_missing`, :meth:`invalidate_trial`) and the valve command
    saturated on at most lilc_sat_pct % of them.  An
    invalid trial does not update the stored trial (learning is frozen): the
    next trial replays it unchanged, and learning resumes after the next valid
    trial.  :meth:`reset` (entering RUN) keeps the stored trial;
    :meth:`forget` (power-on, a new trial length) clears it, and the first
    trial after it replays zero feedforward.
    """

    __slots__ = (
        "fb",
        "fb_select",
        "lp_q16",
        "ld_q16",
        "q_q16",
        "keep_q16",
        "lead",
        "n",
        "sat_max",
        "ff_max_uv",
        "u_max_uv",
        "uff",
        "ebuf",
        "idx",
        "cur_valid",
        "sat_count",
        "ff_uv",
        "trials",
        "updates",
        "frozen",
        "update_due",
        "dc_ok",
    )

    def __init__(self, params: Params) -> None:
        self.uff = array("i", bytes(4 * LILC_N_MAX))
        self.ebuf = array("i", bytes(4 * LILC_N_MAX))
        self.fb_select = -1
        self.n = 0  # no trial length yet: init() forgets, which sets up the state
        self.init(params)

    def init(self, params: Params) -> None:
        """Derive coefficients; keeps the stored trial unless the trial length changes."""
        if params.lilc_fb_select != self.fb_select:
            self.fb_select = params.lilc_fb_select
            self.fb: Ilc58 | Pid = Pid(params) if self.fb_select == 1 else Ilc58(params)
        else:
            self.fb.init(params)
        self.lp_q16 = params.lilc_lp_q16
        self.ld_q16 = params.lilc_ld_q16
        self.q_q16 = params.lilc_q_q16
        self.keep_q16 = Q16_ONE - params.lilc_forget_q16
        self.lead = params.lilc_lead
        self.ff_max_uv = params.lilc_ff_limit_mv * 1000
        self.u_max_uv = params.u_max_mv * 1000
        self.dc_ok = learning_dc_ok(params)
        if not self.dc_ok:
            self.cur_valid = False  # the trial in progress is not learned from either
        n = min(params.lilc_trial_len, LILC_N_MAX)
        self.sat_max = c_div(n * params.lilc_sat_pct, 100)
        if n != self.n:
            self.n = n
            self.forget()

    def forget(self) -> None:
        """:meth:`reset`, then clear the stored trial and the counters."""
        self.idx = -1
        self.update_due = False
        self.reset()
        for i in range(LILC_N_MAX):
            self.uff[i] = 0
            self.ebuf[i] = 0
        self.trials = 0
        self.updates = 0
        self.frozen = 0

    def reset(self) -> None:
        """Abandon the trial in progress (not learned from), reset the feedback law; the
        stored trial is kept."""
        if 0 <= self.idx < self.n:
            self.frozen += 1
        self.idx = -1  # no trial in progress
        self.cur_valid = False
        self.sat_count = 0
        self.ff_uv = 0
        self.fb.reset()

    def track(self, u_uv: int, e_prev_um: int) -> None:
        """Bumpless take-over: the feedback law continues from ``u_uv - uff``."""
        self.fb.track(u_uv - self.ff_uv, e_prev_um)

    @property
    def trial_frozen(self) -> bool:
        """True while the trial in progress is invalid: it will not update the stored trial."""
        return self.idx >= 0 and not self.cur_valid

    def note_missing(self) -> None:
        """A period without fresh valid data: the trial is invalid; its clock advances."""
        self.cur_valid = False
        if 0 <= self.idx < self.n:
            self._advance()

    def invalidate_trial(self) -> None:
        """The trial in progress saw bad data or a period without control: do not learn from it."""
        self.cur_valid = False

    def _start_trial(self) -> None:
        if 0 <= self.idx < self.n:
            self.frozen += 1  # cut short by an early TrialStart: not learned from
        self.trials += 1
        self.idx = 0
        self.cur_valid = self.dc_ok  # a set that diverges at DC never learns
        self.sat_count = 0

    def _advance(self) -> None:
        """Sample idx is done; after the trial's last one, an update is due if it was valid."""
        self.idx += 1
        if self.idx == self.n:
            if self.cur_valid:
                self.update_due = True
            else:
                self.frozen += 1

    def run_due_update(self) -> None:
        """Run the trial-end update if one is due (:meth:`learn`).

        The node calls it once per period after it has sent the period's
        command, as an MCU runs the update after the control task's output (in
        the 10 ms before the next trial's first sample); :meth:`step` runs a
        due update itself before it reads the stored trial, so the law is
        complete without the node.
        """
        if self.update_due:
            self.update_due = False
            self.learn()
            self.updates += 1

    def step(self, e_um: int, trial_start: int) -> int:
        """One period: error in um (and the TrialStart bit) -> valve command in uV.

        Scaling and overflow: the feedforward (|uff| <= lilc_ff_limit <= 12 V)
        plus the feedback output (<= u_max) is < 2**25 uV; saturated to
        +-u_max.  A sample at the limit counts against lilc_sat_pct.
        """
        self.run_due_update()
        if trial_start:
            self._start_trial()
        i = self.idx
        in_trial = 0 <= i < self.n
        if in_trial:
            self.ff_uv = self.uff[i]
            self.ebuf[i] = e_um
        u = self.ff_uv + self.fb.step(e_um)
        lim = self.u_max_uv
        if u > lim:
            u = lim
        elif u < -lim:
            u = -lim
        if in_trial:
            if u == lim or u == -lim:  # at the valve's limit (the feedback law clamps too)
                self.sat_count += 1
                if self.sat_count > self.sat_max:
                    self.cur_valid = False
            self._advance()
        return u

    def learn(self) -> None:
        """Update the stored trial from the one just recorded, in place (see the class docstring).

        Forward pass, i = 0 .. N-1: ``w[i]`` from ``uff[i]``, ``e[i+l]``,
        ``e[i+l-1]``; ``s = q s + (1 - q) w[i]`` (``s = w[0]`` first); ``s``
        is kept in ``uff[i]`` in Q7 uV.  Backward pass, i = N-1 .. 0:
        ``s = q s + (1 - q) v[i]`` (``s = v[N-1]`` first), rounded into
        ``uff[i]`` in uV.  ``e`` is only read.

        Scaling and overflow: ``w`` in Q16 uV, int64: ``keep * uff <= 2**16 *
        1.2e7 < 2**40``, ``Lp * e <= 1.32e8 * 2.02e5 < 2**45``, ``Ld * de <=
        1.32e8 * 4.04e5 < 2**46``: the sum < 2**47; then clamped to
        ``+-ff_max << 16 < 2**40``.  The filter state ``s`` is Q16 uV,
        int64; ``q * s + (1 - q) * w < 2**16 * 2**40 = 2**56``, rounded by 16
        (<= 2**-17 uV per step, which the recursion carries at most
        ``1 / (1 - q)`` times: <= 8e-4 uV with the table's q <= 0.99).  Each
        pass is a convex combination of its inputs, so ``|s| <= ff_max``
        throughout.  Between the passes ``s`` is stored rounded to Q7 uV
        (``rshift_round(s, 9)``, <= 2**-8 uV): ``|s| <= 1.2e7 * 2**7 < 2**31``
        fits the int32 buffer.  The final rounding to uV is <= 0.5 uV, so every
        sample is within 1 uV of the exact filter
        (tests/firmware_model/test_controllers_vs_float.py).
        """
        n = self.n
        uff = self.uff
        ebuf = self.ebuf
        keep = self.keep_q16
        lp = self.lp_q16
        ld = self.ld_q16
        q = self.q_q16
        r = Q16_ONE - q
        lim = self.ff_max_uv << 16
        last = n - 1
        lead = self.lead
        s = 0
        for i in range(n):
            j = i + lead
            e1 = ebuf[j] if j < n else ebuf[last]
            e0 = ebuf[j - 1] if j - 1 < n else ebuf[last]
            w = keep * uff[i] + lp * e1 + ld * (e1 - e0)
            if w > lim:
                w = lim
            elif w < -lim:
                w = -lim
            s = w if i == 0 else rshift_round(q * s + r * w, 16)
            uff[i] = rshift_round(s, LILC_MID_SHIFT)
        s = uff[last] << LILC_MID_SHIFT
        for i in range(last, -1, -1):
            s = rshift_round(q * s + r * (uff[i] << LILC_MID_SHIFT), 16)
            uff[i] = rshift_round(s, 16)


class BumplessTransfer:
    """Take-over offset for a law without an integrator (the two fuzzy laws).

    A static law cannot set its state to reproduce an applied output, so on a
    switch (:meth:`arm`) the first output is made equal to the command applied
    before, and the offset then decays by TRANSFER_KEEP_Q16 (7/8) per period.

    Scaling and overflow: the offset is Q8 uV, |bump| <= (1.2e7 + 4.9e7) * 2^8
    < 2^34; its decay product bump * 57344 < 2^50, rounded (<= 1/512 uV).
    """

    __slots__ = ("bump_q8", "pending_uv", "armed")

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.bump_q8 = 0
        self.pending_uv = 0
        self.armed = False

    def arm(self, u_uv: int) -> None:
        """The next output continues from ``u_uv``, the command applied before."""
        self.pending_uv = u_uv
        self.armed = True

    def apply(self, u_q8: int) -> int:
        """The law's output (Q8 uV) plus the take-over offset of this period."""
        if self.armed:
            self.bump_q8 = self.pending_uv * 256 - u_q8
            self.armed = False
        elif self.bump_q8:
            self.bump_q8 = rshift_round(self.bump_q8 * TRANSFER_KEEP_Q16, 16)
        return u_q8 + self.bump_q8


def _two_rules_q8(eta1_q30: int, v1_q8: int, v2_q8: int) -> int:
    """``eta1 v1 + (1 - eta1) v2`` in Q8 uV: the defuzzified output of two rules.

    Scaling and overflow: a convex combination, so |sum| <= 2^30 * max|v| <= 2^30
    * 6.2e9 < 2^63 (the rule outputs' worst case); one rounding by 30 (<= 0.5 LSB).
    """
    return rshift_round(eta1_q30 * v1_q8 + (Q30_ONE - eta1_q30) * v2_q8, 30)


class It2Fuzzy:
    """IT2 T-S fuzzy memory state feedback of eq. 61 with two rules.

    ``u[n] = sat(eta_1(x) (K1 x[n] + G1 x[n-1]) + eta_2(x) (K2 x[n] + G2 x[n-1]))``
    with the error x in metres, ``eta_1(x) = cos^2(x[n])`` and ``eta_2 = 1 - eta_1``
    (the type-reduced weights the paper gives for its footprint of uncertainty,
    Fig. 11), ``[K1, K2] = [5.8123, -5.8122]``, ``[G1, G2] = [9.1279, -9.1278]`` V/m.
    Near zero error it is the linear law 5.81 x[n] + 9.13 x[n-1] (14.94 V/m
    at DC); with |x| <= 0.2 m, eta_2 <= 0.04.  ``x[n-1]`` is zero after
    :meth:`reset`; a switch onto this law is bumpless through
    :class:`BumplessTransfer`.
    """

    __slots__ = ("k1_q16", "k2_q16", "g1_q16", "g2_q16", "u_max_uv", "e_prev_um", "transfer")

    def __init__(self, params: Params) -> None:
        self.transfer = BumplessTransfer()
        self.init(params)
        self.reset()

    def init(self, params: Params) -> None:
        self.k1_q16 = params.it2_k1_q16
        self.k2_q16 = params.it2_k2_q16
        self.g1_q16 = params.it2_g1_q16
        self.g2_q16 = params.it2_g2_q16
        self.u_max_uv = params.u_max_mv * 1000

    def reset(self) -> None:
        self.e_prev_um = 0
        self.transfer.reset()

    def track(self, u_uv: int, e_prev_um: int) -> None:
        """Take over from an applied output ``u_uv`` and the previous error (bumpless)."""
        self.e_prev_um = e_prev_um
        self.transfer.arm(u_uv)

    def step(self, e_um: int) -> int:
        """One period: error in um -> valve command in uV.

        Scaling and overflow: each rule's ``K e + G e_prev`` is Q16 uV,
        <= 2 * 3.93e6 * 2.02e5 < 2^41 (|gains| <= 60 V/m), rounded by 8 to
        Q8 uV (<= 6.2e9); the weighted sum is :func:`_two_rules_q8`.
        Rounding: 1/512 uV per rule, 2e-9 of the weight, 0.5 uV at the end:
        within 0.7 uV of the float law.  Output clamped to +-u_max.
        """
        e0 = e_um
        e1 = self.e_prev_um
        eta1 = cos2_q30(e0 * Q16_ONE)
        v1 = rshift_round(self.k1_q16 * e0 + self.g1_q16 * e1, 8)
        v2 = rshift_round(self.k2_q16 * e0 + self.g2_q16 * e1, 8)
        u = rshift_round(self.transfer.apply(_two_rules_q8(eta1, v1, v2)), 8)
        lim = self.u_max_uv
        if u > lim:
            u = lim
        elif u < -lim:
            u = -lim
        self.e_prev_um = e0
        return u


class TsObserver:
    """T-S fuzzy observer-based controller with the paper's gain [5.37, -5.37].

    Observer (current estimator) of the error on eq. 54's one-step model
    ``e[n+1] = a e[n] - b u[n]`` (a = 0.99, b = P1 = 9.95e-5 m/V, the same
    for both rules, since the paper has one linear model):

    ``e_pred = a e_hat[n-1] - b u[n-1]``,  ``e_hat[n] = e_pred + l (e[n] - e_pred)``

    Control, two rules weighted as in :class:`It2Fuzzy` (Fig. 12 is not given
    in numbers; see docs/modelling.md): ``u[n] = sat(h_1 K1 e_hat + h_2 K2 e_hat)``
    with ``h_1 = cos^2(e_hat)``, ``h_2 = 1 - h_1``, ``[K1, K2] = [5.37, -5.37]`` V/m:
    5.37 V/m near zero error.  ``l`` = 1 makes the observer transparent
    (e_hat = e).  The first step after :meth:`reset` starts the estimate at the
    measured error; a switch onto this law starts it at the previous error and
    is bumpless through :class:`BumplessTransfer`.
    """

    __slots__ = (
        "k1_q16",
        "k2_q16",
        "a_q16",
        "b_q16",
        "l_q16",
        "u_max_uv",
        "ehat_q16",
        "u_prev_uv",
        "primed",
        "transfer",
    )

    def __init__(self, params: Params) -> None:
        self.transfer = BumplessTransfer()
        self.init(params)
        self.reset()

    def init(self, params: Params) -> None:
        self.k1_q16 = params.tso_k1_q16
        self.k2_q16 = params.tso_k2_q16
        self.a_q16 = params.tso_a_q16
        self.b_q16 = params.tso_b_q16
        self.l_q16 = params.tso_l_q16
        self.u_max_uv = params.u_max_mv * 1000

    def reset(self) -> None:
        self.ehat_q16 = 0
        self.u_prev_uv = 0
        self.primed = False
        self.transfer.reset()

    def track(self, u_uv: int, e_prev_um: int) -> None:
        """Take over from an applied output ``u_uv`` and the previous error (bumpless)."""
        self.ehat_q16 = e_prev_um * Q16_ONE
        self.u_prev_uv = u_uv
        self.primed = True
        self.transfer.arm(u_uv)

    def step(self, e_um: int) -> int:
        """One period: error in um -> valve command in uV.

        Scaling and overflow (|gains| <= 60 V/m, b <= 5000 um/V, a, l <= 1):
        the estimate is Q16 um, clamped to +-E_ABS_MAX_UM (<= 1.32e10);
        ``a * e_hat`` <= 2^16 * 1.32e10 < 2^50 and ``b * u`` <= 3.3e8 * 1.2e7
        < 2^52, each rounded once (the latter by 10^6 to Q16 um);
        ``l (e - e_pred)`` <= 2^16 * 3.1e10 < 2^51; a rule's ``K e_hat`` is Q32 uV,
        <= 3.93e6 * 1.32e10 < 2^56, rounded by 24 to Q8 uV; the weighted sum is
        :func:`_two_rules_q8`.  Output clamped to +-u_max.
        """
        e_q16 = e_um * Q16_ONE
        if self.primed:
            pred = rshift_round(self.a_q16 * self.ehat_q16, 16) - div_round(
                self.b_q16 * self.u_prev_uv, UM_PER_M
            )
        else:
            pred = e_q16
            self.primed = True
        ehat = pred + rshift_round(self.l_q16 * (e_q16 - pred), 16)
        lim_e = E_ABS_MAX_UM * Q16_ONE
        if ehat > lim_e:
            ehat = lim_e
        elif ehat < -lim_e:
            ehat = -lim_e
        h1 = cos2_q30(ehat)
        v1 = rshift_round(self.k1_q16 * ehat, 24)
        v2 = rshift_round(self.k2_q16 * ehat, 24)
        u = rshift_round(self.transfer.apply(_two_rules_q8(h1, v1, v2)), 8)
        lim = self.u_max_uv
        if u > lim:
            u = lim
        elif u < -lim:
            u = -lim
        self.ehat_q16 = ehat
        self.u_prev_uv = u
        return u
