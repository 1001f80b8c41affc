"""The nonlinear pneumatic actuator, stepped one bridge period at a time: :class:`Plant`.

A double-acting cylinder, a 4/3 closed-centre valve and two pipes (see
docs/plant.md, "Model assumptions", for every assumption and its parameter):

- :mod:`sim_bridge.valve`: four orifices whose area is linear in spool
  displacement with a leakage floor (eq. 19), each in series with its pipe's
  friction (Darcy, eq. 10) lumped as an orifice; compressible orifice flow
  with choking and a linearised (laminar) region near pressure ratio 1;
- :mod:`sim_bridge.chambers`: the state equations; two chambers, each a
  lumped gas volume (pipe included) with pressure and temperature states
  (mass and energy balance, eqs. 20-22) and heat exchange with a
  constant-temperature wall; the rod (piston + payload, viscous damping,
  hard stops at 0 and the stroke as a spring-damper that never pulls,
  gravity when vertical), free or resting on a stop;
- :mod:`sim_bridge.integrator`: a hand-written embedded Runge-Kutta pair
  (Bogacki-Shampine 3(2) by default, Dormand-Prince 5(4) selectable) with
  step-size control carried across periods, impact and lift-off located,
  and the switch between the free rod and the rod resting on a stop.  The
  right-hand side is scalar Python float math; the choice of pair is
  measured in ``benchmarks/plant.py``.

State vector ``y`` (9 floats; indices :data:`X`, :data:`V`, :data:`P_A`,
:data:`P_B`, :data:`T_A`, :data:`T_B`, :data:`SPOOL`, :data:`M_IN_A`,
:data:`M_IN_B`): position (m), velocity (m/s), p_A, p_B (Pa abs), T_A, T_B
(K), spool displacement (m), and the cumulative net valve mass into A and
into B (kg; bookkeeping, not error-controlled).

Sign conventions: positive voltage opens P->A and B->T and extends the rod
(position increases); 0 m is the retracted stop, ``stroke_m`` the extended
one; 0 V is the closed centre.  Finite voltages beyond +-``voltage_max_v``
are clipped to it (the valve's input range).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import NamedTuple

from sim_bridge.chambers import (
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
    constants_tuple,
    derivatives,
    held_input,
    model_constants,
)
from sim_bridge.compiled import CompiledIntegrator, CompileUnavailable
from sim_bridge.integrator import MAX_STEPS_MIN, MAX_STEPS_PER_S, Integrator
from sim_bridge.params import PlantParams
from sim_bridge.valve import spool_target

__all__ = [
    "DEFAULT_METHOD", "IMPLEMENTATIONS", "METHODS", "PERIOD_S", "N_STATES", "X", "V", "P_A",
    "P_B", "T_A", "T_B", "SPOOL", "M_IN_A", "M_IN_B", "Plant", "PlantInputError",
    "PlantIntegrationError", "PlantOutput",
]  # fmt: skip

PERIOD_S = 0.01
"""The bridge's period: one :meth:`Plant.step` holds one voltage for this long (s).

A deliberate twin of the bus cycle (``dbc.PERIOD_S``, the DBC's
GenMsgCycleTime), so that the physics does not depend on the CAN database;
tests/firmware_model/test_protocol_twin.py holds the two equal."""

METHODS = ("dp54", "bs32")
DEFAULT_METHOD = "bs32"
IMPLEMENTATIONS = ("pure", "compiled", "auto")


FIRST_STEP_S = 1e-4
"""The step size the integration of the first period tries (s); then the last one's."""
NO_HOLD = (math.nan, math.nan, -1)
"""The held input of no period (before the first): :func:`same_hold` is False for it."""


# ---------------------------------------------------------------------- a period's bookkeeping
# module-level functions of floats, lists and tuples: the compiled bench loop
# (host/bench/kernel_loop.py) compiles these same functions
def period_constants(
    voltage_v: float, payload_kg: float, voltage_max_v: float, spool_max_m: float,
    piston_mass_kg: float, gravity_m_s2: float, vertical: bool,
) -> tuple[float, float, float]:  # fmt: skip
    """Spool target (m), 1 / moving mass (1/kg) and gravity force (N) of a held period."""
    s_target = spool_target(voltage_v, voltage_max_v, spool_max_m)
    mass = piston_mass_kg + payload_kg
    fg = mass * gravity_m_s2 if vertical else 0.0
    return s_target, 1.0 / mass, fg


def period_start(
    y: list[float], stop: int, s_target: float, spool_lags: bool, payload_changed: bool
) -> tuple[list[float], int]:
    """The state and rod mode a period starts from (``y`` is not modified).

    A spool without lag is at its target at once; a payload step on a rod
    resting on a stop excites the contact ringing: back to the full contact
    model (the free rod).
    """
    if not spool_lags and y[SPOOL] != s_target:
        y = y[:]
        y[SPOOL] = s_target
    if payload_changed and stop != FREE:
        stop = FREE
    return y, stop


def same_hold(
    key: tuple[float, float, int], voltage_v: float, payload_kg: float, stop: int
) -> bool:
    """Whether a period holds the input of ``key`` (voltage, payload, rod mode) again.

    Then the derivative the last period ended with is this one's first stage.
    """
    return key[0] == voltage_v and key[1] == payload_kg and key[2] == stop


class PlantInputError(ValueError):
    """A voltage or payload given to the plant is not usable (NaN, inf, negative payload)."""


class PlantIntegrationError(RuntimeError):
    """The integrator could not make progress (step size collapsed); state is left unchanged."""


class Integration(NamedTuple):
    """How a :class:`Plant` integrates: what a compiled loop that steps it itself needs."""

    method: str
    """The Runge-Kutta pair ("bs32" or "dp54")."""
    constants: tuple
    """:func:`~sim_bridge.chambers.constants_tuple` of the model."""
    atol: tuple[float, ...]
    """Absolute tolerances of the N_CONTROLLED states."""
    rtol: float
    clamp_tolerance_m: float
    first_step_s: float
    """The step size the first period tries (s)."""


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


class Plant:
    """The actuator, stepped one bridge period at a time.

    Parameters
    ----------
    params : PlantParams
        Physical parameters and modelling choices.
    method : {"bs32", "dp54"}
        Embedded Runge-Kutta pair: Bogacki-Shampine 3(2) (default) or
        Dormand-Prince 5(4); read at construction.
    rtol : float > 0
        Relative tolerance of the step-size control.
    atol : sequence of 6 floats > 0, optional
        Absolute tolerances of position (m), velocity (m/s), p_A, p_B (Pa),
        T_A, T_B (K).  The spool state uses 1e-9 m.
    clamp_tolerance_m : float > 0
        A rod pressed against a stop switches to the quasi-static contact
        model once its contact ringing (amplitude about the static
        penetration) is below this (m).
    implementation : {"pure", "compiled", "auto"}
        The integrator's code: pure Python (the reference), the same functions
        compiled with numba (:mod:`sim_bridge.compiled`; raises
        :class:`~sim_bridge.compiled.CompileUnavailable` where numba cannot
        run), or compiled where possible and pure Python otherwise.

    Attributes ``implementation`` ("pure" or "compiled": what runs) and
    ``implementation_note`` (why "auto" runs pure Python, else None).
    """

    def __init__(
        self,
        params: PlantParams | None = None,
        *,
        method: str = DEFAULT_METHOD,
        rtol: float = 1e-6,
        atol: Sequence[float] | None = None,
        clamp_tolerance_m: float = 1e-7,
        implementation: str = "pure",
    ) -> None:
        if implementation not in IMPLEMENTATIONS:
            choices = ", ".join(IMPLEMENTATIONS)
            raise ValueError(f"implementation must be one of {choices}, got {implementation!r}")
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
        self.rtol = float(rtol)
        self._atol = atol + (1e-9,)
        self._constants = model_constants(self.params)
        self._c = constants_tuple(self._constants)
        self._integrator = self._make_integrator(implementation)
        self.clamp_tolerance_m = float(clamp_tolerance_m)
        self.reset()

    def _make_integrator(self, implementation: str) -> Integrator | CompiledIntegrator:
        self.implementation = "pure"
        self.implementation_note: str | None = None
        if implementation == "pure":
            return Integrator(self._constants, self.method, self._atol)
        try:
            integrator = CompiledIntegrator(self._constants, self.method, self._atol)
        except CompileUnavailable as exc:
            if implementation == "compiled":
                raise
            self.implementation_note = str(exc)
            return Integrator(self._constants, self.method, self._atol)
        self.implementation = "compiled"
        return integrator

    def integration(self) -> Integration:
        """The integrator's method, constants and tolerances (:class:`Integration`)."""
        return Integration(
            self.method, self._c, self._atol, self.rtol, self.clamp_tolerance_m, FIRST_STEP_S
        )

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
        self._h = FIRST_STEP_S
        self._k1: list[float] | None = None
        self._k1_key: tuple[float, float, int] = NO_HOLD  # (voltage, payload, mode) of _k1
        self._payload = p.payload_kg
        self._stop = FREE  # or resting on a stop: ON_RETRACTED_STOP, ON_EXTENDED_STOP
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
        s_target, inv_m, fg = self._period_constants(voltage_v, payload_kg)
        c = self._c
        u = held_input(s_target, inv_m, fg, c)

        def f(t: float, y: Sequence[float]) -> list[float]:
            return derivatives(y, c, u, FREE)

        return f

    def _period_constants(self, voltage_v: float, payload_kg: float) -> tuple[float, float, float]:
        """Spool target (m), 1 / moving mass (1/kg), gravity force (N)."""
        p = self.params
        return period_constants(
            voltage_v, payload_kg, p.voltage_max_v, p.spool_max_m, p.piston_mass_kg,
            p.gravity_m_s2, p.orientation == "vertical",
        )  # fmt: skip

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
        """Integrate over ``duration`` (s) with the inputs held; True if the rod touched a stop."""
        voltage_v, payload_kg = self._inputs(voltage_v, payload_kg)
        s_target, inv_m, fg = self._period_constants(voltage_v, payload_kg)
        y, self._stop = period_start(
            self._y, self._stop, s_target, bool(self.params.spool_time_constant_s),
            payload_kg != self._payload,
        )  # fmt: skip
        k1 = self._k1 if same_hold(self._k1_key, voltage_v, payload_kg, self._stop) else None
        run = self._integrator.advance(
            y, k1, self._h, duration, self._stop, s_target, inv_m, fg, self.rtol,
            self.clamp_tolerance_m,
        )  # fmt: skip
        if run.collapsed:
            at = f"t = {self.time_s + run.t_s:.6g} s"
            if run.accepted + run.rejected >= MAX_STEPS_MIN + int(duration * MAX_STEPS_PER_S):
                raise PlantIntegrationError(
                    f"more than {MAX_STEPS_PER_S * PERIOD_S:,.0f} integration steps per 10 ms "
                    f"period at {at}: the model is too stiff to integrate"
                )
            raise PlantIntegrationError(f"step size collapsed at {at}")
        self._h = run.h
        self.steps_accepted += run.accepted
        self.steps_rejected += run.rejected
        self._y = run.y
        self._k1 = run.dydt
        self._stop = run.stop
        self._k1_key = (voltage_v, payload_kg, run.stop)
        self._payload = payload_kg
        return run.contact
