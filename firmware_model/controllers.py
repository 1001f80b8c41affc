"""The three position control laws, in fixed point, as the MCU runs them.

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
====================  ===========================================

Every input error is bounded by validation in the node: ``|e_um| <= E_ABS_MAX_UM``
(both position and setpoint are in [-1000, 201000] um).  With that bound and the
parameter table's raw limits, no int64 accumulator below can overflow: each
step's "Scaling and overflow" note gives the worst case.

Pure: standard library only, integers only.
"""

from __future__ import annotations

from array import array

from firmware_model.fixedpoint import clamp, div_round, rshift_round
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

CTRL_ILC = 0
CTRL_PID = 1
CTRL_LEARNING_ILC = 2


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


class LearningIlc:
    """Trial-domain learning ILC (eqs. 44 and 50) beside a stabilising feedback law.

    For trial k + 1 and sample i (0 <= i < N, N = lilc_trial_len):

    ``w[i] = (1 - f) uff_k[i] + Lp e_k[i+l] + Ld (e_k[i+l] - e_k[i+l-1])``
    ``uff_{k+1}[i] = sat(q uff_{k+1}[i-1]' + (1 - q) w[i])``  (first-order Q-filter
    along the trial; its state starts at w[0])
    ``u[i] = sat(uff_{k+1}[i] + fb(e_{k+1}[i]))``

    f = lilc_forget (eq. 50's alpha), Lp/Ld = P-/D-type learning gains (PD if both),
    l = lilc_lead >= 1 samples of lead (indices past N - 1 use e_k[N-1]),
    fb = eq. 58 ILC (lilc_fb_select = 0) or PID (1), own instance.

    Memory: one stored trial, ``uff`` (int32 uV) and ``e`` (int32 um),
    LILC_N_MAX samples each = LILC_BUFFER_BYTES bytes.  The update runs in place,
    one sample per period (no burst at the trial end): sample i reads
    uff_k[i], e_k[i+l-1], e_k[i+l] before overwriting uff[i] and e[i].

    Trials: a trial starts at a sample with TrialStart = 1 and is complete after
    N samples; after that the last feedforward value is held until the next
    TrialStart.  A trial is *valid* when it ran all N samples and every sample had
    fresh valid data (:meth:`note_missing` marks it invalid).  Learning from an
    invalid trial is frozen: the next trial replays the stored feedforward
    unchanged (``uff_{k+1} = uff_k``) and only records its errors.  The first
    trial after :meth:`reset` replays zero feedforward.
    """

    __slots__ = (
        "fb",
        "fb_select",
        "params",
        "lp_q16",
        "ld_q16",
        "q_q16",
        "keep_q16",
        "lead",
        "n",
        "ff_max_uv",
        "u_max_uv",
        "uff",
        "ebuf",
        "idx",
        "cur_valid",
        "learn",
        "qf_uv",
        "ff_uv",
        "trials",
    )

    def __init__(self, params: Params) -> None:
        self.uff = array("i", bytes(4 * LILC_N_MAX))
        self.ebuf = array("i", bytes(4 * LILC_N_MAX))
        self.fb_select = -1
        self.init(params)
        self.reset()

    def init(self, params: Params) -> None:
        """Derive coefficients; a new trial length discards the stored trial."""
        self.params = params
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
        n = min(params.lilc_trial_len, LILC_N_MAX)
        if getattr(self, "n", n) != n:
            self.n = n
            self.reset()
        self.n = n

    def reset(self) -> None:
        """Forget the stored trial and any trial in progress; reset the feedback law."""
        for i in range(LILC_N_MAX):
            self.uff[i] = 0
            self.ebuf[i] = 0
        self.idx = -1  # no trial in progress
        self.cur_valid = False
        self.learn = False
        self.qf_uv = 0
        self.ff_uv = 0
        self.trials = 0
        self.fb.reset()

    def track(self, u_uv: int, e_prev_um: int) -> None:
        """Bumpless take-over: the feedback law continues from ``u_uv - uff``."""
        self.fb.track(u_uv - self.ff_uv, e_prev_um)

    @property
    def trial_frozen(self) -> bool:
        """True while the trial in progress has seen missing or invalid data."""
        return self.idx >= 0 and not self.cur_valid

    def note_missing(self) -> None:
        """A period without fresh valid data: the trial is invalid; its clock advances."""
        self.cur_valid = False
        if 0 <= self.idx < self.n:
            self.idx += 1

    def invalidate_trial(self) -> None:
        """The trial in progress saw bad data or a period without control: do not learn from it."""
        self.cur_valid = False

    def _start_trial(self) -> None:
        completed = self.idx >= self.n
        self.learn = completed and self.cur_valid
        if self.idx >= 0:
            self.trials += 1
        self.idx = 0
        self.cur_valid = True

    def step(self, e_um: int, trial_start: int) -> int:
        """One period: error in um (and the TrialStart bit) -> valve command in uV.

        Scaling and overflow: the learning accumulator is int64 in Q16 uV,
        ``keep * uff + Lp * e1 + Ld * (e1 - e0)`` <= 2**16 * 1.2e7 + 1.3e8 * 2.02e5
        + 1.3e8 * 4.04e5 < 2**47 (|Lp|, |Ld| <= 2000 V/m), rounded once to uV.
        The Q-filter ``q * qf + (1 - q) * w`` in Q16 uV is < 2**16 * 2**32: int64.
        Feedforward clamped to +-lilc_ff_limit, output to +-u_max.
        """
        if trial_start:
            self._start_trial()
        i = self.idx
        n = self.n
        if 0 <= i < n:
            uff = self.uff
            ebuf = self.ebuf
            if self.learn:
                j = i + self.lead
                e1 = ebuf[j] if j < n else ebuf[n - 1]
                e0 = ebuf[j - 1] if j - 1 < n else ebuf[n - 1]
                w = rshift_round(
                    self.keep_q16 * uff[i] + self.lp_q16 * e1 + self.ld_q16 * (e1 - e0), 16
                )
                if i == 0:
                    self.qf_uv = w
                q = self.q_q16
                v = rshift_round(q * self.qf_uv + (Q16_ONE - q) * w, 16)
                ffm = self.ff_max_uv
                if v > ffm:
                    v = ffm
                elif v < -ffm:
                    v = -ffm
                self.qf_uv = v
                uff[i] = v
            ff = uff[i]
            ebuf[i] = e_um
            self.idx = i + 1
            self.ff_uv = ff
        u = self.ff_uv + self.fb.step(e_um)
        lim = self.u_max_uv
        if u > lim:
            return lim
        if u < -lim:
            return -lim
        return u
