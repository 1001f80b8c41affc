"""Runge-Kutta integration of the actuator over a held input: step control, stop events, rod modes.

- :func:`bs32_step` (Bogacki-Shampine 3(2), the plant's default) and
  :func:`dp54_step` (Dormand-Prince 5(4)): one trial step with its error
  estimate, first-same-as-last (the derivative at the step's end is returned
  for the next step);
- step-size control: :func:`error_norm`, :func:`grown_step`,
  :func:`shrunk_step`;
- events, located by retrying a step so that it ends just past them:
  impact on a stop (:func:`impact_retry`) for the free rod, lift-off from a
  stop (:func:`pull_off_force`, :func:`lift_off_retry`) for a rod resting on
  one;
- rod modes: a rod resting on a stop follows the contact balance
  (:func:`follow_stop`); a free rod beyond a stop whose ringing has died out
  comes to rest on it (:func:`settled_stop`, :func:`keep_air_mass`);
- :func:`advance`: the loop over one held input; :class:`Integrator` binds
  it to one parameter set (the pure-Python plant; :mod:`sim_bridge.compiled`
  is the same loop compiled).

Everything but :class:`Integrator` is a module-level function of floats,
lists and tuples (no closures, dicts or exceptions), so that it can also be
compiled; the ``zip`` calls take no ``strict`` argument for that reason.
"""

# ruff: noqa: B905

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

from sim_bridge.chambers import (
    FREE,
    M_IN_A,
    ON_EXTENDED_STOP,
    ON_RETRACTED_STOP,
    P_A,
    P_B,
    T_A,
    T_B,
    ModelConstants,
    V,
    X,
    constants_tuple,
    derivatives,
    held_input,
)

BS32, DP54 = 0, 1
"""The embedded Runge-Kutta pairs: Bogacki-Shampine 3(2), Dormand-Prince 5(4)."""
PAIRS = {"bs32": BS32, "dp54": DP54}

N_CONTROLLED = M_IN_A
"""The states before the valve-mass bookkeeping are error-controlled: x, v, p_A, p_B, T_A, T_B,
spool."""

# Dormand-Prince 5(4) tableau (nodes unused: the right-hand side does not depend on t)
_DP_C = (0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0, 1.0)
_A21 = 1 / 5
_A31, _A32 = 3 / 40, 9 / 40
_A41, _A42, _A43 = 44 / 45, -56 / 15, 32 / 9
_A51, _A52, _A53, _A54 = 19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729
_A61, _A62, _A63, _A64, _A65 = 9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656
_B1, _B3, _B4, _B5, _B6 = 35 / 384, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84
# error coefficients: b - b_hat
_E1 = 71 / 57600
_E3 = -71 / 16695
_E4 = 71 / 1920
_E5 = -17253 / 339200
_E6 = 22 / 525
_E7 = -1 / 40

# step-size control
_SAFETY = 0.9
"""Factor on the step size the error estimate asks for."""
_MAX_GROWTH = 5.0
"""A step grows at most by this factor (and by it when the error norm is below _TINY_ERROR)."""
_TINY_ERROR = 1.0e-4
_MIN_SHRINK = 0.2
"""A rejected step shrinks at most by this factor."""
_DOMAIN_SHRINK = 0.25
"""Factor on a step whose stage left the physical domain."""
_H_MIN_S = 1e-12
"""Below this step size the integration has collapsed (s)."""
_END_S = 1e-15
"""A remainder of the held input this short is not integrated (s)."""
MAX_STEPS_PER_S = 1_000_000
"""The integrator's work budget: steps (accepted and rejected) per second of held input,
10,000 per 10 ms period, plus :data:`MAX_STEPS_MIN` for any hold.  The stiffest bench the
parameters' ranges allow measured 702 in a period; a run that needs more is refused as
collapsed rather than left to crawl (a probe's damping of 1e8 N s/m took 1.2 s a period)."""
MAX_STEPS_MIN = 1000

# events
_EVENT_MARGIN_S = 1e-5
"""An event closer than this to the end of an accepted step is not located: the step stands (s)."""
_IMPACT_OVERSHOOT_S = 2e-6
"""A retry for an impact ends this far past it (s)."""
_LIFT_OFF_OVERSHOOT_S = 5e-6
"""A retry for a lift-off ends this far past it (s)."""


# ---------------------------------------------------------------------- steps
def bs32_step(
    y: list[float], k1: list[float], h: float, c: tuple, u: tuple, stop: int
) -> tuple[bool, list[float], list[float], list[float]]:
    """One Bogacki-Shampine 3(2) step of size ``h`` from ``y``, ``k1 = derivatives(y, c, u, stop)``.

    Returns ``(ok, y_new, f(y_new), error)``, ``error`` the difference of the
    3rd- and 2nd-order solutions for the :data:`N_CONTROLLED` states.  ``ok``
    is False (and the rest meaningless) if a stage left the physical domain
    (a pressure or a temperature <= 0).
    """
    h2 = h * 0.5
    y2 = [a + h2 * b for a, b in zip(y, k1)]
    if y2[P_A] <= 0.0 or y2[P_B] <= 0.0 or y2[T_A] <= 0.0 or y2[T_B] <= 0.0:
        return False, y, k1, k1
    k2 = derivatives(y2, c, u, stop)
    h3 = h * 0.75
    y3 = [a + h3 * b for a, b in zip(y, k2)]
    if y3[P_A] <= 0.0 or y3[P_B] <= 0.0 or y3[T_A] <= 0.0 or y3[T_B] <= 0.0:
        return False, y, k1, k1
    k3 = derivatives(y3, c, u, stop)
    yn = [a + h * (2 / 9 * b + 1 / 3 * q + 4 / 9 * r) for a, b, q, r in zip(y, k1, k2, k3)]
    if yn[P_A] <= 0.0 or yn[P_B] <= 0.0 or yn[T_A] <= 0.0 or yn[T_B] <= 0.0:
        return False, y, k1, k1
    k4 = derivatives(yn, c, u, stop)
    err = [
        h * (-5 / 72 * a + 1 / 12 * b + 1 / 9 * q - 1 / 8 * r)
        for a, b, q, r in zip(k1[:N_CONTROLLED], k2, k3, k4)
    ]
    return True, yn, k4, err


def dp54_step(
    y: list[float], k1: list[float], h: float, c: tuple, u: tuple, stop: int
) -> tuple[bool, list[float], list[float], list[float]]:
    """One Dormand-Prince 5(4) step of size ``h`` from ``y``, ``k1 = derivatives(y, c, u, stop)``.

    Returns ``(ok, y_new, f(y_new), error)`` as :func:`bs32_step` (5th- minus
    4th-order solution).
    """
    h2 = h * _A21
    y2 = [a + h2 * b for a, b in zip(y, k1)]
    if y2[P_A] <= 0.0 or y2[P_B] <= 0.0 or y2[T_A] <= 0.0 or y2[T_B] <= 0.0:
        return False, y, k1, k1
    k2 = derivatives(y2, c, u, stop)
    y3 = [a + h * (_A31 * b + _A32 * q) for a, b, q in zip(y, k1, k2)]
    if y3[P_A] <= 0.0 or y3[P_B] <= 0.0 or y3[T_A] <= 0.0 or y3[T_B] <= 0.0:
        return False, y, k1, k1
    k3 = derivatives(y3, c, u, stop)
    y4 = [a + h * (_A41 * b + _A42 * q + _A43 * r) for a, b, q, r in zip(y, k1, k2, k3)]
    if y4[P_A] <= 0.0 or y4[P_B] <= 0.0 or y4[T_A] <= 0.0 or y4[T_B] <= 0.0:
        return False, y, k1, k1
    k4 = derivatives(y4, c, u, stop)
    y5 = [
        a + h * (_A51 * b + _A52 * q + _A53 * r + _A54 * s)
        for a, b, q, r, s in zip(y, k1, k2, k3, k4)
    ]
    if y5[P_A] <= 0.0 or y5[P_B] <= 0.0 or y5[T_A] <= 0.0 or y5[T_B] <= 0.0:
        return False, y, k1, k1
    k5 = derivatives(y5, c, u, stop)
    y6 = [
        a + h * (_A61 * b + _A62 * q + _A63 * r + _A64 * s + _A65 * w)
        for a, b, q, r, s, w in zip(y, k1, k2, k3, k4, k5)
    ]
    if y6[P_A] <= 0.0 or y6[P_B] <= 0.0 or y6[T_A] <= 0.0 or y6[T_B] <= 0.0:
        return False, y, k1, k1
    k6 = derivatives(y6, c, u, stop)
    yn = [
        a + h * (_B1 * b + _B3 * r + _B4 * s + _B5 * w + _B6 * z)
        for a, b, r, s, w, z in zip(y, k1, k3, k4, k5, k6)
    ]
    if yn[P_A] <= 0.0 or yn[P_B] <= 0.0 or yn[T_A] <= 0.0 or yn[T_B] <= 0.0:
        return False, y, k1, k1
    k7 = derivatives(yn, c, u, stop)
    err = [
        h * (_E1 * b + _E3 * r + _E4 * s + _E5 * w + _E6 * z + _E7 * q)
        for b, r, s, w, z, q in zip(k1[:N_CONTROLLED], k3, k4, k5, k6, k7)
    ]
    return True, yn, k7, err


# ---------------------------------------------------------------------- step-size control
def error_norm(
    err: list[float], y: list[float], yn: list[float], atol: Sequence[float], rtol: float
) -> float:
    """Largest ``|err_i| / (atol_i + rtol max(|y_i|, |yn_i|))`` over the controlled states.

    At most 1 accepts the step.  (``zip`` stops at ``err`` and ``atol``: the
    N_CONTROLLED states; one list, a loop: faster than comprehensions of
    slices, in pure Python and compiled.)
    """
    ratios = []
    for e, a, p, q in zip(err, atol, y, yn):
        p = abs(p)
        q = abs(q)
        ratios.append(abs(e) / (a + rtol * (p if p > q else q)))
    return max(ratios)


def grown_step(h: float, err: float, expo: float) -> float:
    """Size of the step after an accepted one of size ``h`` and error norm ``err`` <= 1.

    ``h * 0.9 err^expo`` (``expo = -1 / order``), at most 5 ``h`` (and 5 ``h`` when
    ``err < 1e-4``).
    """
    return h * (_MAX_GROWTH if err < _TINY_ERROR else min(_MAX_GROWTH, _SAFETY * err**expo))


def shrunk_step(h: float, err: float, expo: float) -> float:
    """Size of the retry of a rejected step of size ``h`` (error norm ``err`` > 1): >= h / 5.

    ``h * 0.9 err^expo``; a NaN error norm gives h / 5.
    """
    return h * max(_MIN_SHRINK, _SAFETY * err**expo)


# ---------------------------------------------------------------------- events
def impact_retry(h: float, x0: float, x1: float, stroke: float) -> float:
    """Size of a retry ending just past an impact inside a step from ``x0`` to ``x1`` (m), or 0.

    An impact is the free rod leaving [0, ``stroke``]: the contact force
    switches on there (with a jump in its damping part).  0 if there is no
    impact or it lies within 1e-5 s of the step's end (the step stands).
    """
    if 0.0 <= x0 <= stroke and not 0.0 <= x1 <= stroke:
        x_stop = 0.0 if x1 < 0.0 else stroke
        theta = (x_stop - x0) / (x1 - x0)
        if h * (1.0 - theta) > _EVENT_MARGIN_S:
            return h * theta + _IMPACT_OVERSHOOT_S
    return 0.0


def pull_off_force(
    y: list[float], dydt: list[float], stop: int, area: float, f_gravity: float, damping: float
) -> float:
    """Net force pulling a rod resting on ``stop`` off it (N; >= 0: it lifts off).

    Pressure force minus gravity minus viscous friction at the rod's velocity
    ``dydt[X]``, positive away from the stop.
    """
    f = (y[P_A] - y[P_B]) * area - f_gravity - damping * dydt[X]
    return -f if stop == ON_EXTENDED_STOP else f


def lift_off_retry(h: float, f_start: float, f_end: float) -> float:
    """Size of a retry ending just past a lift-off inside a step of size ``h``, or 0.

    ``f_start``, ``f_end``: :func:`pull_off_force` at the step's start and end
    (``f_end >= 0``); the crossing of 0 is interpolated linearly.  0 if it
    lies within 1e-5 s of the step's end (the step stands).
    """
    theta = f_start / (f_start - f_end) if f_start < 0.0 else 0.0
    if h * (1.0 - theta) > _EVENT_MARGIN_S:
        return h * theta + _LIFT_OFF_OVERSHOOT_S
    return 0.0


# ---------------------------------------------------------------------- rod modes
def follow_stop(
    y: list[float], dydt: list[float], stop: int, area: float, f_gravity: float, stroke: float,
    k_stop: float,
) -> None:  # fmt: skip
    """Put a rod resting on ``stop`` where the contact spring balances the load (in place).

    The quasi-static contact integrates the pressures only; the position
    follows from them and the velocity is ``dydt[X]``.
    """
    x_stop = 0.0 if stop == ON_RETRACTED_STOP else stroke
    y[X] = x_stop + ((y[P_A] - y[P_B]) * area - f_gravity) / k_stop
    y[V] = dydt[X]


def settled_stop(
    x: float, v: float, load: float, stroke: float, k_stop: float, omega: float, tol2: float
) -> tuple[int, float]:
    """Whether a free rod beyond a stop (``x`` < 0 or > ``stroke``) has come to rest on it.

    ``load``: pressure force minus gravity (N).  The rod rests on the stop if
    the load presses it onto the stop and its contact ringing about the rest
    position ``x_rest = x_stop + load / k_stop``, amplitude
    ``sqrt((x - x_rest)^2 + (v / omega)^2)`` with ``omega`` the contact's
    angular frequency, is below ``sqrt(tol2)``.  Returns
    ``(ON_RETRACTED_STOP or ON_EXTENDED_STOP, x_rest)``, or ``(FREE, x_rest)``.
    """
    side = ON_RETRACTED_STOP if x < 0.0 else ON_EXTENDED_STOP
    x_rest = (0.0 if side == ON_RETRACTED_STOP else stroke) + load / k_stop
    if (side == ON_RETRACTED_STOP and load < 0.0) or (side == ON_EXTENDED_STOP and load > 0.0):
        dx = x - x_rest
        dv = v / omega
        if dx * dx + dv * dv < tol2:
            return side, x_rest
    return FREE, x_rest


def keep_air_mass(
    y: list[float], x_new: float, area: float, volume_a0: float, volume_b0: float
) -> None:
    """Move the rod from ``y[X]`` to ``x_new`` keeping each chamber's air mass and temperature.

    Scales p_A and p_B by the volume ratios (in place; ``y[X]`` is left).
    """
    x = y[X]
    y[P_A] *= (volume_a0 + area * x) / (volume_a0 + area * x_new)
    y[P_B] *= (volume_b0 - area * x) / (volume_b0 - area * x_new)


# ---------------------------------------------------------------------- the loop
_STROKE = ModelConstants._fields.index("stroke_m")
_AREA = ModelConstants._fields.index("piston_area_m2")
_DAMPING = ModelConstants._fields.index("viscous_damping_n_s_m")
_K_STOP = ModelConstants._fields.index("stop_stiffness_n_m")
_VOLUME_A0 = ModelConstants._fields.index("volume_a0_m3")
_VOLUME_B0 = ModelConstants._fields.index("volume_b0_m3")
"""Positions of the rod's constants in the constants tuple."""


class Advance(NamedTuple):
    """What :func:`advance` returns."""

    y: list[float]
    """State at the end."""
    dydt: list[float]
    """Its derivative (in the end mode): the first stage of the next step."""
    h: float
    """Step size for the next step (s)."""
    stop: int
    """Rod mode at the end."""
    contact: bool
    """True if the rod was resting on a stop or beyond one at any step."""
    accepted: int
    rejected: int
    """Steps accepted and rejected (retries for events included)."""
    collapsed: bool
    """The step size collapsed (the fields above are then meaningless)."""
    t_s: float
    """Time into the held input reached: its duration, or where the step size collapsed (s)."""


# Kept whole (over 80 lines): the plant's innermost loop, compiled by numba.njit
# (sim_bridge.compiled.PHYSICS) and, in the pure plant, run for every period; its steps,
# step control and events are the module's functions already.
def advance(
    pair: int, y: list[float], dydt: list[float], h: float, duration_s: float, stop: int,
    u: tuple, c: tuple, atol: tuple, rtol: float, clamp_tolerance_m: float,
) -> Advance:  # fmt: skip
    """Integrate ``y`` over ``duration_s`` with the input ``u`` held.

    Parameters
    ----------
    pair : :data:`BS32` or :data:`DP54`
        The Runge-Kutta pair (:func:`bs32_step`, :func:`dp54_step`).
    y, dydt : lists of N_STATES floats
        The state and ``f(y)`` in mode ``stop``; ``y`` is not modified.
    h : float > 0
        The first step size to try (s).
    u, c : tuples
        The held input and the constants, as for
        :func:`~sim_bridge.chambers.derivatives`.
    atol : tuple of N_CONTROLLED floats > 0; rtol : float > 0
        Tolerances of the step-size control.
    clamp_tolerance_m : float > 0
        A free rod beyond a stop comes to rest on it once its ringing is below this (m).

    A step is clipped to the end of the held input, and a clipped step does
    not shrink the next one.  The integration has collapsed (``collapsed``) when the
    step size falls below :data:`_H_MIN_S` or the steps exceed the work budget
    (:data:`MAX_STEPS_PER_S`).
    """
    expo = -1.0 / (5 if pair == DP54 else 3)
    stroke = c[_STROKE]
    area = c[_AREA]
    damping = c[_DAMPING]
    k_stop = c[_K_STOP]
    f_gravity = u[6]
    omega = math.sqrt(k_stop * u[5])
    tol2 = clamp_tolerance_m * clamp_tolerance_m
    k1 = dydt
    contact = stop != FREE or y[X] < 0.0 or y[X] > stroke
    t = 0.0
    accepted = rejected = 0
    budget = MAX_STEPS_MIN + int(duration_s * MAX_STEPS_PER_S)
    pull = 0.0
    while True:
        remaining = duration_s - t
        if remaining <= _END_S:
            break
        clipped = h >= remaining
        hh = remaining if clipped else h
        if pair == DP54:
            ok, yn, kn, e = dp54_step(y, k1, hh, c, u, stop)
        else:
            ok, yn, kn, e = bs32_step(y, k1, hh, c, u, stop)
        if not ok:
            h = hh * _DOMAIN_SHRINK
            rejected += 1
        else:
            err = error_norm(e, y, yn, atol, rtol)
            if err <= 1.0:
                if stop == FREE:
                    retry = impact_retry(hh, y[X], yn[X], stroke)
                else:
                    pull = pull_off_force(yn, kn, stop, area, f_gravity, damping)
                    retry = 0.0
                    if pull >= 0.0:
                        pull0 = pull_off_force(y, k1, stop, area, f_gravity, damping)
                        retry = lift_off_retry(hh, pull0, pull)
                if retry:
                    h = retry
                    rejected += 1
                    continue
                h_next = grown_step(hh, err, expo)
                h = max(h, h_next) if clipped else h_next
                t += hh
                accepted += 1
                y = yn
                k1 = kn
                if stop != FREE:
                    follow_stop(y, kn, stop, area, f_gravity, stroke, k_stop)
                    if pull >= 0.0:  # the load pulls the rod off the stop
                        stop = FREE
                        k1 = derivatives(y, c, u, stop)
                elif y[X] < 0.0 or y[X] > stroke:
                    contact = True
                    stop, k1 = come_to_rest(y, k1, u, c, omega, tol2)
            else:
                h = shrunk_step(hh, err, expo)
                rejected += 1
        if h < _H_MIN_S or accepted + rejected >= budget:
            return Advance(y, k1, h, stop, contact, accepted, rejected, True, t)
    return Advance(y, k1, h, stop, contact, accepted, rejected, False, t)


def come_to_rest(
    y: list[float], dydt: list[float], u: tuple, c: tuple, omega: float, tol2: float
) -> tuple[int, list[float]]:
    """A free rod beyond a stop: switch to resting on it if it has settled (in place).

    The rod jumps by less than the clamp tolerance onto its rest position,
    each chamber keeping its air mass.  Returns the mode and ``f(y)`` in it.
    """
    area = c[_AREA]
    load = (y[P_A] - y[P_B]) * area - u[6]
    stop, x_rest = settled_stop(y[X], y[V], load, c[_STROKE], c[_K_STOP], omega, tol2)
    if stop == FREE:
        return FREE, dydt
    keep_air_mass(y, x_rest, area, c[_VOLUME_A0], c[_VOLUME_B0])
    dydt = derivatives(y, c, u, stop)
    y[X] = x_rest
    y[V] = dydt[X]
    return stop, dydt


class Integrator:
    """The pure-Python integrator: :func:`advance` with one parameter set's constants bound.

    Parameters
    ----------
    constants : ModelConstants
        The model (:func:`sim_bridge.chambers.model_constants`).
    method : {"bs32", "dp54"}
        Bogacki-Shampine 3(2) or Dormand-Prince 5(4).
    atol : sequence of N_CONTROLLED floats > 0
        Absolute tolerances of the error-controlled states.
    """

    compiled = False

    def __init__(self, constants: ModelConstants, method: str, atol: Sequence[float]) -> None:
        self._c = constants_tuple(constants)
        self._pair = PAIRS[method]
        self._atol = tuple(atol)

    def advance(
        self, y: list[float], dydt: list[float] | None, h: float, duration_s: float, stop: int,
        s_target: float, inv_m: float, f_gravity: float, rtol: float, clamp_tolerance_m: float,
    ) -> Advance:  # fmt: skip
        """:func:`advance` from ``y`` with the input of :func:`~sim_bridge.chambers.held_input`.

        ``dydt`` is ``f(y)`` in mode ``stop`` if known, else None.
        """
        c = self._c
        u = held_input(s_target, inv_m, f_gravity, c)
        k1 = derivatives(y, c, u, stop) if dydt is None else dydt
        return advance(
            self._pair, y, k1, h, duration_s, stop, u, c, self._atol, rtol, clamp_tolerance_m
        )  # fmt: skip
