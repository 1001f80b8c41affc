"""The learning ILC's design check: a model of the loop identified from a run, and its convergence.

The firmware's trial-end update (:class:`firmware_model.controllers.LearningIlc`)
is ``uff_{k+1} = Q((1 - f) uff_k + z^l L e_k)``.  With ``e_k = r - P uff_k - d``
(P the closed loop from the feedforward to the position, with the stabilising
feedback C in it) the error converges monotonically, trial to trial, when

    ``||Q(z) ((1 - f) - z^l L(z) P(z))||_inf < 1``

(Bristow, Tharayil and Alleyne, "A survey of iterative learning control",
IEEE Control Systems Magazine 26(3), 2006, the frequency-domain condition
for linear time-invariant filters over a long trial).  Here

- ``Q(w) = (1 - q)^2 / (1 - 2 q cos w + q^2)``: the first-order filter run
  forward and backward, real and non-negative (zero phase);
- ``z^l L(z) = z^l (Lp + Ld (1 - z^-1))``: the learning gain with its lead;
- ``P = G / (1 + G C)``, C the feedback law as a transfer function
  (:func:`feedback_tf`) and G the plant from the valve command to the position.

G is identified from the run itself (:func:`identify`): the cycle repeats, so
the difference between two consecutive trials removes the reference, gravity
and everything else that repeats, and what is left is the plant's response
to the change of the valve command between them.  G integrates (the rod
moves while the valve is open), so the model is an integrator times a finite
impulse response of the rod's velocity: ``(y_{k+1} - y_k)[i] - (y_{k+1} -
y_k)[i-1] = sum_j g_j (u_{k+1} - u_k)[i-j]``, ``j = 1..taps``, fitted by least
squares (numpy) over the first trials, where the feedforward changes most.
The plant is nonlinear (the valve's dead band, flow that depends on the
chamber pressures), so the fit is partial; :class:`PlantModel` reports it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from dbc import PERIOD_S
from firmware_model.params import Q16_ONE, Params
from host.base.errors import InputError

IDENT_TAPS = 30
"""Velocity impulse response length of the plant model: 0.3 s (a valve pulse's effect is over)."""
IDENT_PAIRS = 5
"""Consecutive trial pairs the model is fitted on, from trial 1 (trial 0 starts from rest)."""
N_FREQ = 2048
"""Frequencies from 0 to Nyquist (50 Hz) at which the condition is evaluated."""


def feedback_tf(params: Params) -> tuple[np.ndarray, np.ndarray]:
    """The learning ILC's stabilising feedback C(z) as (b, a) in powers of z^-1, in V/m.

    Eq. 58 (lilc_fb_select = 0): ``(m0 + m1 z^-1) / (1 - (1 - alpha) z^-1)``.
    PID (1), as :class:`firmware_model.controllers.Pid` discretises it:
    ``Kp + Ki T / (1 - z^-1) + Kd / (Tf + T) (1 - z^-1) / (1 - Tf / (Tf + T) z^-1)``.
    Unsaturated; tests/host/design/test_ilc_design.py holds these to the float laws.
    """
    if params.lilc_fb_select == 1:
        kp = params.pid_kp_q16 / Q16_ONE
        ki_t = params.pid_ki_q16 / Q16_ONE * PERIOD_S
        tf = params.pid_tf_q16 / Q16_ONE
        kd = params.pid_kd_q16 / Q16_ONE
        ad = tf / (tf + PERIOD_S)
        bd = kd / (tf + PERIOD_S)
        integ = np.array([1.0, -1.0])
        filt = np.array([1.0, -ad])
        a = np.convolve(integ, filt)
        b = kp * a + ki_t * np.r_[filt, 0.0] + bd * np.convolve(integ, integ)
        return b, a
    m0 = params.ilc_m0_q16 / Q16_ONE
    m1 = params.ilc_m1_q16 / Q16_ONE
    keep = 1.0 - params.ilc_alpha_q16 / Q16_ONE
    return np.array([m0, m1]), np.array([1.0, -keep])


@dataclass(frozen=True)
class PlantModel:
    """G(z) = (sum_j g_j z^-j) / (1 - z^-1), valve command (V) to position (m)."""

    g: tuple[float, ...]
    """Velocity impulse response, m per V per sample, lags 1..taps."""
    fit: float
    """1 - |residual| / |data| of the least-squares fit of the velocity differences (1 = exact)."""
    trials: tuple[int, ...]
    """The first trial of each pair it was fitted on."""

    def tf(self) -> tuple[np.ndarray, np.ndarray]:
        return np.r_[0.0, self.g], np.array([1.0, -1.0])


def identify(
    position_m: Sequence[float],
    valve_v: Sequence[float],
    trial_starts: Sequence[int],
    *,
    taps: int = IDENT_TAPS,
    pairs: int = IDENT_PAIRS,
) -> PlantModel:
    """Fit :class:`PlantModel` on consecutive trials 1-2, 2-3, ... (per-tick signals of a run).

    ``trial_starts``: the tick of each trial's first sample; trials must be of
    one length.  Ticks with a missing sample (NaN) are left out.  Raises
    ValueError with fewer than three trials or no usable tick.
    """
    y = np.asarray(position_m, dtype=float)
    u = np.asarray(valve_v, dtype=float)
    starts = list(trial_starts)
    if len(starts) < 3:
        raise InputError("identifying the loop needs at least 3 trials (pairs from trial 1 on)")
    n = starts[1] - starts[0]
    if any(b - a != n for a, b in zip(starts, starts[1:], strict=False)):
        raise InputError("identifying the loop needs trials of one length")
    used = [k for k in range(1, len(starts) - 1) if starts[k + 1] + n <= len(y)][:pairs]
    rows: list[np.ndarray] = []
    target: list[float] = []
    du = np.full(len(y), np.nan)
    du[: len(y) - n] = u[n:] - u[: len(y) - n]
    dy = np.full(len(y), np.nan)
    dy[: len(y) - n] = y[n:] - y[: len(y) - n]
    for k in used:
        for t in range(starts[k], starts[k] + n):
            reg = du[t - taps : t][::-1]
            dv = dy[t] - dy[t - 1]
            if len(reg) == taps and np.isfinite(reg).all() and np.isfinite(dv):
                rows.append(reg)
                target.append(dv)
    if len(rows) <= taps:
        raise InputError("too few complete samples to identify the loop")
    a_mat = np.array(rows)
    b_vec = np.array(target)
    g, *_ = np.linalg.lstsq(a_mat, b_vec, rcond=None)
    scale = float(np.linalg.norm(b_vec))
    fit = 1.0 - float(np.linalg.norm(a_mat @ g - b_vec)) / scale if scale > 0 else 0.0
    return PlantModel(tuple(float(x) for x in g), fit, tuple(used))


def closed_loop_tf(
    plant: tuple[np.ndarray, np.ndarray], params: Params
) -> tuple[np.ndarray, np.ndarray]:
    """P = G / (1 + G C) as (b, a): the feedforward (V) to the position (m)."""
    bg, ag = plant
    bc, ac = feedback_tf(params)
    num = np.convolve(bg, ac)
    d1, d2 = np.convolve(ag, ac), np.convolve(bg, bc)
    den = np.zeros(max(len(d1), len(d2)))
    den[: len(d1)] += d1
    den[: len(d2)] += d2
    return num, den


@dataclass(frozen=True)
class Convergence:
    """The monotonic-convergence condition of a parameter set on a model."""

    freq_hz: np.ndarray
    """Frequencies, 0 to 50 Hz."""
    gain: np.ndarray
    """|Q ((1 - f) - z^l L P)| at each frequency; < 1 everywhere means monotonic convergence."""
    loop_stable: bool
    """The model's closed loop (plant and feedback) has every pole inside the unit circle."""

    @property
    def norm(self) -> float:
        return float(self.gain.max())

    @property
    def at_hz(self) -> float:
        return float(self.freq_hz[int(self.gain.argmax())])

    @property
    def dc(self) -> float:
        return float(self.gain[0])

    @property
    def converges(self) -> bool:
        return self.loop_stable and self.norm < 1.0


def q_gain(q: float, w: np.ndarray) -> np.ndarray:
    """|Q(e^jw)| of the forward-backward first-order filter with pole q (phase zero)."""
    return (1.0 - q) ** 2 / (1.0 - 2.0 * q * np.cos(w) + q * q)


def convergence(
    params: Params, plant: tuple[np.ndarray, np.ndarray], *, n_freq: int = N_FREQ
) -> Convergence:
    """Evaluate ``|Q ((1 - f) - z^l L P)|`` on 0..Nyquist for ``params`` on ``plant`` (b, a)."""
    w = np.linspace(0.0, np.pi, n_freq)
    num, den = closed_loop_tf(plant, params)
    from scipy import signal  # deferred: scipy.signal costs 0.7 s, and only a design needs it

    _, p = signal.freqz(num, den, worN=w)
    z = np.exp(1j * w)
    lp = params.lilc_lp_q16 / Q16_ONE
    ld = params.lilc_ld_q16 / Q16_ONE
    keep = 1.0 - params.lilc_forget_q16 / Q16_ONE
    lead = z**params.lilc_lead * (lp + ld * (1.0 - 1.0 / z))
    gain = q_gain(params.lilc_q_q16 / Q16_ONE, w) * np.abs(keep - lead * p)
    poles = np.roots(den) if len(den) > 1 else np.array([])
    stable = bool(np.all(np.abs(poles) < 1.0))
    return Convergence(w / (2 * np.pi * PERIOD_S), gain, stable)
