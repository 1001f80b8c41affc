"""The nonlinear pneumatic actuator: double-acting cylinder, 4/3 closed-centre valve, two pipes.

Model (see the README, "Model assumptions", for every assumption and its parameter):

- two chambers, each a lumped gas volume with pressure and temperature
  states (mass and energy balance, eqs. 20-22), heat exchange with a
  constant-temperature wall;
- a 4/3 closed-centre valve: four orifices whose area is linear in spool
  displacement with a leakage floor (eq. 19), compressible nozzle flow with
  choking and a linearised (laminar) region near pressure ratio 1;
- each pipe's volume lumped into its chamber and its friction (Darcy,
  eq. 10) as an orifice in series with the valve orifice;
- rod: piston + payload, viscous damping, hard stops at 0 and the stroke
  (spring-damper that never pulls), gravity when vertical.

State vector ``y`` (9 floats): position (m), velocity (m/s), p_A, p_B (Pa abs),
T_A, T_B (K), spool displacement (m), and the cumulative net valve mass into
A and into B (kg; bookkeeping, not error-controlled).

Integration: a hand-written embedded Runge-Kutta pair (Dormand-Prince 5(4) by
default, Bogacki-Shampine 3(2) selectable) with step-size control carried
across periods; the right-hand side is scalar Python float math.  The choice
is measured in ``benchmarks/plant.py``.

Sign conventions: positive voltage opens P->A and B->T and extends the rod
(position increases); 0 m is the retracted stop, ``stroke_m`` the extended
one; 0 V is the closed centre.  Finite voltages beyond +-``voltage_max_v``
are clipped to it (the valve's input range).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import NamedTuple

from sim_bridge.dynamics import (
    FREE,
    M_IN_A,
    M_IN_B,
    N_STATES,
    P_A,
    P_B,
    SPOOL,
    T_A,
    T_B,
    V,
    X,
    derivatives,
    model_constants,
)
from sim_bridge.params import PlantParams
from sim_bridge.valve import effective_areas, spool_target_m

__all__ = [
    "METHODS", "PERIOD_S", "N_STATES", "X", "V", "P_A", "P_B", "T_A", "T_B", "SPOOL", "M_IN_A",
    "M_IN_B", "Plant", "PlantInputError", "PlantIntegrationError", "PlantOutput",
]  # fmt: skip

PERIOD_S = 0.01
"""The bridge's period: one :meth:`Plant.step` holds one voltage for this long (s)."""

METHODS = ("dp54", "bs32")


class PlantInputError(ValueError):
    """A voltage or payload given to the plant is not usable (NaN, inf, negative payload)."""


class PlantIntegrationError(RuntimeError):
    """The integrator could not make progress (step size collapsed); state is left unchanged."""


class PlantOutput(NamedTuple):
    """What the plant's sensors report at the end of a period.

    Attributes
    ----------
    time_s : float
        Simulated time at the end of the period (s).
    position_m : float
        Rod position, 0 = retracted stop, ``stroke_m`` = extended stop (m).
    velocity_m_s : float
        Rod velocity, positive extending (m/s).
    p_a_pa, p_b_pa : float
        Chamber pressures, absolute (Pa); A is the cap side.
    t_a_k, t_b_k : float
        Chamber gas temperatures (K).
    hard_stop_contact : bool
        True if the rod was beyond a stop at any step of the period.
    """

    time_s: float
    position_m: float
    velocity_m_s: float
    p_a_pa: float
    p_b_pa: float
    t_a_k: float
    t_b_k: float
    hard_stop_contact: bool


# Dormand-Prince 5(4) tableau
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


class Plant:
    """The actuator, stepped one bridge period at a time.

    Parameters
    ----------
    params : PlantParams
        Physical parameters and modelling choices.
    method : {"dp54", "bs32"}
        Embedded Runge-Kutta pair.
    rtol : float > 0
        Relative tolerance of the step-size control.
    atol : sequence of 6 floats > 0, optional
        Absolute tolerances of position (m), velocity (m/s), p_A, p_B (Pa),
        T_A, T_B (K).  The spool state uses 1e-9 m.
    clamp_tolerance_m : float > 0
        A rod pressed against a stop switches to the quasi-static contact
        model once its contact ringing (amplitude about the static
        penetration) is below this (m).
    """

    def __init__(
        self,
        params: PlantParams | None = None,
        *,
        method: str = "bs32",
        rtol: float = 1e-6,
        atol: Sequence[float] | None = None,
        clamp_tolerance_m: float = 1e-7,
    ) -> None:
        if method not in METHODS:
            raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
        if not (math.isfinite(rtol) and rtol > 0.0):
            raise ValueError(f"rtol must be a finite number > 0, got {rtol!r}")
        if atol is None:
            atol = (1e-8, 1e-6, 1.0, 1.0, 1e-3, 1e-3)
        atol = tuple(float(a) for a in atol)
        if len(atol) != 6 or not all(math.isfinite(a) and a > 0.0 for a in atol):
            raise ValueError(f"atol must be 6 finite numbers > 0, got {atol!r}")
        self.params = params if params is not None else PlantParams()
        self.method = method
        self.rtol = rtol
        self._atol = atol + (1e-9,)
        self._constants = model_constants(self.params)
        self._c = tuple(self._constants)
        self._order = 5 if method == "dp54" else 3
        self.clamp_tolerance_m = clamp_tolerance_m
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Back to the initial state given by the parameters (time 0)."""
        p = self.params
        self._y = [
            p.initial_position_m, p.initial_velocity_m_s, p.initial_p_a_pa, p.initial_p_b_pa,
            p.initial_t_a_k, p.initial_t_b_k, 0.0, 0.0, 0.0,
        ]  # fmt: skip
        self._periods = 0
        self._extra_s = 0.0
        self._h = 1e-4
        self._k1: list[float] | None = None
        self._k1_key: tuple[float, float] | None = None
        self._payload = p.payload_kg
        self._mode = 0  # 0 free, 1 resting on the retracted stop, 2 on the extended stop
        self.steps_accepted = 0
        self.steps_rejected = 0

    @property
    def time_s(self) -> float:
        """Simulated time (s)."""
        return self._periods * PERIOD_S + self._extra_s

    @property
    def state(self) -> tuple[float, ...]:
        """The 9-float state vector (see the module docstring)."""
        return tuple(self._y)

    @property
    def payload_kg(self) -> float:
        """Payload currently on the rod (kg)."""
        return self._payload

    def chamber_masses_kg(self) -> tuple[float, float]:
        """Air mass in chambers A and B, pipes included (kg), from p V = m z R T."""
        x, _, pa, pb, ta, tb = self._y[:6]
        k = self._constants
        ap = self.params.piston_area_m2
        return (
            pa * (k.volume_a0_m3 + ap * x) / (k.zr_j_kgk * ta),
            pb * (k.volume_b0_m3 - ap * x) / (k.zr_j_kgk * tb),
        )

    def valve_mass_in_kg(self) -> tuple[float, float]:
        """Net air mass that entered A and B through the valve since reset (kg)."""
        return (self._y[M_IN_A], self._y[M_IN_B])

    def output(self, contact: bool = False) -> PlantOutput:
        """The sensors' view of the current state."""
        y = self._y
        return PlantOutput(self.time_s, y[X], y[V], y[P_A], y[P_B], y[T_A], y[T_B], contact)

    # ------------------------------------------------------------------ inputs
    def _inputs(self, voltage_v: float, payload_kg: float | None) -> tuple[float, float]:
        if not isinstance(voltage_v, (int, float)) or isinstance(voltage_v, bool):
            raise PlantInputError(f"voltage_v must be a number, got {voltage_v!r}")
        if not math.isfinite(voltage_v):
            raise PlantInputError(f"voltage_v must be finite, got {voltage_v!r}")
        if payload_kg is None:
            payload_kg = self._payload
        elif not isinstance(payload_kg, (int, float)) or isinstance(payload_kg, bool):
            raise PlantInputError(f"payload_kg must be a number, got {payload_kg!r}")
        elif not (math.isfinite(payload_kg) and payload_kg >= 0.0):
            raise PlantInputError(f"payload_kg must be finite and >= 0, got {payload_kg!r}")
        return float(voltage_v), float(payload_kg)

    def derivative_function(
        self, voltage_v: float, payload_kg: float | None = None
    ) -> Callable[[float, Sequence[float]], list[float]]:
        """``f(t, y)`` with the voltage and payload held: for reference solvers (scipy)."""
        voltage_v, payload_kg = self._inputs(voltage_v, payload_kg)
        s_target, ar, inv_m, fg = self._period_constants(voltage_v, payload_kg)
        c = self._c
        u = ar + (s_target, inv_m, fg)

        def f(t: float, y: Sequence[float]) -> list[float]:
            return derivatives(y, c, u, FREE)

        return f

    def _period_constants(
        self, voltage_v: float, payload_kg: float
    ) -> tuple[float, tuple[float, float, float, float], float, float]:
        p = self.params
        s_target = spool_target_m(p, voltage_v)
        ar = effective_areas(s_target, self._constants.valve)
        mass = p.piston_mass_kg + payload_kg
        fg = mass * p.gravity_m_s2 if p.orientation == "vertical" else 0.0
        return s_target, ar, 1.0 / mass, fg

    # ------------------------------------------------------------------ stepping
    def step(self, voltage_v: float, payload_kg: float | None = None) -> PlantOutput:
        """Hold ``voltage_v`` for one period (:data:`PERIOD_S`, zero-order hold).

        Parameters
        ----------
        voltage_v : float
            Valve command (V); finite values beyond +-voltage_max_v are clipped.
        payload_kg : float >= 0, optional
            Payload for this period and after (kg); None keeps the current one.

        Raises
        ------
        PlantInputError
            On NaN/inf voltage or NaN/inf/negative payload; the state is unchanged.
        """
        contact = self._advance(voltage_v, payload_kg, PERIOD_S)
        self._periods += 1
        return self.output(contact)

    def hold(
        self, voltage_v: float, duration_s: float, payload_kg: float | None = None
    ) -> PlantOutput:
        """Hold ``voltage_v`` for ``duration_s`` (any length > 0; for characterisation)."""
        if not (math.isfinite(duration_s) and duration_s > 0.0):
            raise PlantInputError(f"duration_s must be finite and > 0, got {duration_s!r}")
        contact = self._advance(voltage_v, payload_kg, duration_s)
        self._extra_s += duration_s
        return self.output(contact)

    def _advance(self, voltage_v: float, payload_kg: float | None, duration: float) -> bool:
        voltage_v, payload_kg = self._inputs(voltage_v, payload_kg)
        s_target, ar, inv_m, fg = self._period_constants(voltage_v, payload_kg)
        c = self._c
        u = ar + (s_target, inv_m, fg)
        y = self._y
        if not self.params.spool_time_constant_s and y[SPOOL] != s_target:
            y = y[:]
            y[SPOOL] = s_target
        if payload_kg != self._payload and self._mode:
            # a payload step on a rod resting on a stop excites the contact
            # ringing: back to the full contact model
            self._mode = 0
        key = (voltage_v, payload_kg, self._mode)
        mode = self._mode
        k1 = self._k1 if self._k1_key == key else None
        if k1 is None:
            k1 = derivatives(y, c, u, mode)
        try_step = self._try_dp54 if self.method == "dp54" else self._try_bs32
        expo = -1.0 / self._order
        rtol = self.rtol
        atol = self._atol
        p = self.params
        stroke = p.stroke_m
        khs = p.hard_stop_stiffness_n_m
        ap = p.piston_area_m2
        beta = p.viscous_damping_n_s_m
        omega = math.sqrt(khs * inv_m)
        tol2 = self.clamp_tolerance_m**2
        va0 = self._constants.volume_a0_m3
        vb0 = self._constants.volume_b0_m3
        h = self._h
        t = 0.0
        contact = mode != 0 or y[0] < 0.0 or y[0] > stroke
        acc = rej = 0
        while True:
            rem = duration - t
            if rem <= 1e-15:
                break
            clipped = h >= rem
            hh = rem if clipped else h
            res = try_step(y, k1, hh, c, u, mode)
            if res is None:  # a stage left the physical domain (p or T <= 0)
                h = hh * 0.25
                rej += 1
            else:
                yn, kn, e = res
                err = max(
                    [
                        abs(a) / (b + rtol * (c if c > d else d))
                        for a, b, c, d in zip(
                            e, atol, [abs(u) for u in y[:7]], [abs(u) for u in yn[:7]], strict=False
                        )
                    ]
                )
                if err <= 1.0 and not mode:
                    # impact: the contact force switches on (with a jump in its
                    # damping part).  Locate it: retry ending just past it.
                    x0 = y[0]
                    x1 = yn[0]
                    if 0.0 <= x0 <= stroke and not 0.0 <= x1 <= stroke:
                        xs = 0.0 if x1 < 0.0 else stroke
                        theta = (xs - x0) / (x1 - x0)
                        if hh * (1.0 - theta) > 1e-5:
                            h = hh * theta + 2e-6
                            rej += 1
                            continue
                if err <= 1.0 and mode:
                    # lift-off: the load stops pressing the rod onto the stop
                    # (f_end crosses 0).  Locate it: retry ending just past it.
                    f_end = (yn[2] - yn[3]) * ap - fg - beta * kn[0]
                    if mode == 2:
                        f_end = -f_end
                    if f_end >= 0.0:
                        f_start = (y[2] - y[3]) * ap - fg - beta * k1[0]
                        if mode == 2:
                            f_start = -f_start
                        theta = f_start / (f_start - f_end) if f_start < 0.0 else 0.0
                        if hh * (1.0 - theta) > 1e-5:
                            h = hh * theta + 5e-6
                            rej += 1
                            continue
                if err <= 1.0:
                    fac = 5.0 if err < 1.0e-4 else min(5.0, 0.9 * err**expo)
                    hn = hh * fac
                    h = max(h, hn) if clipped else hn
                    t += hh
                    acc += 1
                    y = yn
                    k1 = kn
                    x = y[0]
                    if mode:
                        # clamped: position and velocity follow the contact balance
                        f = (y[2] - y[3]) * ap - fg
                        vq = kn[0]
                        y[0] = (0.0 if mode == 1 else stroke) + f / khs
                        y[1] = vq
                        f -= beta * vq
                        if (mode == 1 and f >= 0.0) or (mode == 2 and f <= 0.0):
                            mode = 0  # the load pulls the rod off the stop
                            k1 = derivatives(y, c, u, mode)
                    elif x < 0.0 or x > stroke:
                        contact = True
                        f = (y[2] - y[3]) * ap - fg
                        side = 1 if x < 0.0 else 2
                        xq = (0.0 if side == 1 else stroke) + f / khs
                        if (side == 1 and f < 0.0) or (side == 2 and f > 0.0):
                            dv = y[1] / omega
                            if (x - xq) ** 2 + dv * dv < tol2:
                                mode = side
                                # the rod jumps by < clamp_tolerance_m onto the
                                # static balance; keep each chamber's air mass
                                y[2] *= (va0 + ap * x) / (va0 + ap * xq)
                                y[3] *= (vb0 - ap * x) / (vb0 - ap * xq)
                                k1 = derivatives(y, c, u, mode)
                                y[0] = xq
                                y[1] = k1[0]
                else:
                    h = hh * max(0.2, 0.9 * err**expo)
                    rej += 1
            if h < 1e-12:
                raise PlantIntegrationError(f"step size collapsed at t = {self.time_s + t} s")
        self._h = h
        self.steps_accepted += acc
        self.steps_rejected += rej
        self._y = y
        self._k1 = k1
        self._mode = mode
        self._k1_key = (voltage_v, payload_kg, mode)
        self._payload = payload_kg
        return contact

    @staticmethod
    def _try_dp54(y, k1, h, c, u, stop):  # noqa: ANN001, ANN205
        """One Dormand-Prince 5(4) step: (y_new, f(y_new), error vector) or None."""
        y2 = [a + h * _A21 * b for a, b in zip(y, k1, strict=False)]
        if y2[2] <= 0.0 or y2[3] <= 0.0 or y2[4] <= 0.0 or y2[5] <= 0.0:
            return None
        k2 = derivatives(y2, c, u, stop)
        y3 = [a + h * (_A31 * b + _A32 * c) for a, b, c in zip(y, k1, k2, strict=False)]
        if y3[2] <= 0.0 or y3[3] <= 0.0 or y3[4] <= 0.0 or y3[5] <= 0.0:
            return None
        k3 = derivatives(y3, c, u, stop)
        y4 = [
            a + h * (_A41 * b + _A42 * c + _A43 * d)
            for a, b, c, d in zip(y, k1, k2, k3, strict=False)
        ]
        if y4[2] <= 0.0 or y4[3] <= 0.0 or y4[4] <= 0.0 or y4[5] <= 0.0:
            return None
        k4 = derivatives(y4, c, u, stop)
        y5 = [
            a + h * (_A51 * b + _A52 * c + _A53 * d + _A54 * e)
            for a, b, c, d, e in zip(y, k1, k2, k3, k4, strict=False)
        ]
        if y5[2] <= 0.0 or y5[3] <= 0.0 or y5[4] <= 0.0 or y5[5] <= 0.0:
            return None
        k5 = derivatives(y5, c, u, stop)
        y6 = [
            a + h * (_A61 * b + _A62 * c + _A63 * d + _A64 * e + _A65 * f)
            for a, b, c, d, e, f in zip(y, k1, k2, k3, k4, k5, strict=False)
        ]
        if y6[2] <= 0.0 or y6[3] <= 0.0 or y6[4] <= 0.0 or y6[5] <= 0.0:
            return None
        k6 = derivatives(y6, c, u, stop)
        yn = [
            a + h * (_B1 * b + _B3 * d + _B4 * e + _B5 * f + _B6 * g)
            for a, b, d, e, f, g in zip(y, k1, k3, k4, k5, k6, strict=False)
        ]
        if yn[2] <= 0.0 or yn[3] <= 0.0 or yn[4] <= 0.0 or yn[5] <= 0.0:
            return None
        k7 = derivatives(yn, c, u, stop)
        err = [
            h * (_E1 * b + _E3 * d + _E4 * e + _E5 * f + _E6 * g + _E7 * q)
            for b, d, e, f, g, q in zip(k1[:7], k3, k4, k5, k6, k7, strict=False)
        ]
        return yn, k7, err

    @staticmethod
    def _try_bs32(y, k1, h, c, u, stop):  # noqa: ANN001, ANN205
        """One Bogacki-Shampine 3(2) step: (y_new, f(y_new), error vector) or None."""
        y2 = [a + h * 0.5 * b for a, b in zip(y, k1, strict=False)]
        if y2[2] <= 0.0 or y2[3] <= 0.0 or y2[4] <= 0.0 or y2[5] <= 0.0:
            return None
        k2 = derivatives(y2, c, u, stop)
        y3 = [a + h * 0.75 * b for a, b in zip(y, k2, strict=False)]
        if y3[2] <= 0.0 or y3[3] <= 0.0 or y3[4] <= 0.0 or y3[5] <= 0.0:
            return None
        k3 = derivatives(y3, c, u, stop)
        yn = [
            a + h * (2 / 9 * b + 1 / 3 * c + 4 / 9 * d)
            for a, b, c, d in zip(y, k1, k2, k3, strict=False)
        ]
        if yn[2] <= 0.0 or yn[3] <= 0.0 or yn[4] <= 0.0 or yn[5] <= 0.0:
            return None
        k4 = derivatives(yn, c, u, stop)
        err = [
            h * (-5 / 72 * a + 1 / 12 * b + 1 / 9 * c - 1 / 8 * d)
            for a, b, c, d in zip(k1[:7], k2, k3, k4, strict=False)
        ]
        return yn, k4, err
