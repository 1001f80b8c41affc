"""The two chambers (eqs. 20-22) and the rod they move: the actuator's state equations dy/dt.

State vector ``y`` (9 floats, indices :data:`X` ... :data:`M_IN_B`): rod
position (m), velocity (m/s), p_A, p_B (Pa abs), T_A, T_B (K), spool
displacement (m), and the cumulative net valve mass into A and into B (kg;
bookkeeping, not error-controlled).

Chambers (eqs. 20-22): each is one gas volume, ``V_A = V_A0 + A x`` and
``V_B = V_B0 - A x`` (``V_A0``: dead volume plus the pipe unless
``pipe_lumping`` is ``none``; ``V_B0`` also the full stroke), exchanging heat
with a wall at constant temperature through ``h A_wall(x)``.  With the
valve's mass flows ``mdot`` (:mod:`sim_bridge.valve`; inflow at the upstream
temperature, outflow at the chamber's):

- ``dp/dt = (zR/c_v) (c_p sum(T mdot) + Q) / V - (c_p/c_v) p (dV/dt) / V``
- ``dT/dt = T (dp/dt / p + (dV/dt) / V - sum(mdot) zR T / (p V))``

Rod: ``m dv/dt = (p_A - p_B) A - beta v - F_g`` (F_g: gravity when
vertical) plus, beyond a stop, a spring-damper that never pulls.  Once the
contact ringing has died out the rod *rests on the stop* (quasi-static
contact, :data:`ON_RETRACTED_STOP`, :data:`ON_EXTENDED_STOP`): it sits where
the contact spring balances the load, and its velocity follows from the
chambers' pressure equations.

The rod is here because, resting on a stop, its velocity is solved together
with the chambers' pressure equations.  The free rod and the rod resting on
a stop share one chamber balance, in one function, :func:`derivatives`: it
is the hot path of the pure-Python plant, and two rod functions around a
chamber-balance function measured about 8 % slower per call.  Everything
here is a module-level function of floats and tuples (no closures), so that
it can also be compiled.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

from sim_bridge.params import PlantParams
from sim_bridge.valve import (
    ValveGeometry,
    effective_areas,
    flow_constants,
    mass_flow,
    valve_geometry,
)

N_STATES = 9
"""Length of the state vector."""
X, V, P_A, P_B, T_A, T_B, SPOOL, M_IN_A, M_IN_B = range(N_STATES)
"""Indices into the state vector (see the module docstring)."""

FREE, ON_RETRACTED_STOP, ON_EXTENDED_STOP = 0, 1, 2
"""Rod modes: free (the contact spring acts beyond a stop), resting on the stop at 0 or at the
stroke (quasi-static contact)."""


class ModelConstants(NamedTuple):
    """Every constant of :func:`derivatives`, computed once per parameter set (SI units).

    :func:`derivatives` unpacks them in this order; pass it
    :func:`constants_tuple` of them.
    """

    supply_pa: float
    """Supply pressure, absolute."""
    supply_temperature_k: float
    atmosphere_pa: float
    """Exhaust pressure, absolute."""
    atmosphere_temperature_k: float
    critical_ratio: float
    """The :class:`~sim_bridge.valve.FlowConstants`, in their order (6 fields)."""
    laminar_ratio: float
    inv_gamma: float
    choked_coefficient: float
    subsonic_coefficient: float
    laminar_coefficient: float
    zr_j_kgk: float
    """Compressibility times gas constant, ``p = rho zR T``."""
    cp_j_kgk: float
    r_over_cv: float
    """``zR / c_v`` with ``c_v = c_p - zR``."""
    cp_over_cv: float
    """``r_over_cv + 1`` (= c_p / c_v)."""
    volume_a0_m3: float
    """Chamber A's gas volume with the rod at 0 (dead volume + pipe)."""
    volume_b0_m3: float
    """Chamber B's gas volume with the rod at 0 (dead volume + pipe + full stroke)."""
    wall_conductance0_w_k: float
    """Gas-wall heat conductance of a chamber at zero length: h times (two end faces plus the
    bore over the dead volume's length)."""
    wall_conductance_per_m_w_km: float
    """Conductance added per metre of chamber length: h times the bore perimeter."""
    wall_temperature_k: float
    piston_area_m2: float
    stroke_m: float
    viscous_damping_n_s_m: float
    stop_stiffness_n_m: float
    stop_damping_n_s_m: float
    inv_spool_time_constant_1_s: float
    """1 / spool time constant; 0 if the spool follows the voltage at once."""
    valve: ValveGeometry
    """For the effective areas of a lagging spool."""


def model_constants(p: PlantParams) -> ModelConstants:
    """The constants of :func:`derivatives` for a parameter set."""
    zr = p.gas_constant_j_kgk * p.compressibility
    cv = p.cp_j_kgk - zr
    r_over_cv = zr / cv
    v_pipe = 0.0 if p.pipe_lumping == "none" else p.pipe_area_m2 * p.pipe_length_m
    perimeter = 2.0 * math.sqrt(math.pi * p.piston_area_m2)
    # wall area of a chamber: two end faces + bore over the gas length
    wall0 = 2.0 * p.piston_area_m2 + perimeter * p.dead_volume_m3 / p.piston_area_m2
    hw = p.wall_heat_transfer_w_m2k
    tau = p.spool_time_constant_s
    return ModelConstants(
        p.supply_abs_pa, p.supply_temperature_k, p.atmosphere_pa, p.atmosphere_temperature_k,
        *flow_constants(p),
        zr, p.cp_j_kgk, r_over_cv, r_over_cv + 1.0,
        p.dead_volume_m3 + v_pipe, p.dead_volume_m3 + v_pipe + p.piston_area_m2 * p.stroke_m,
        hw * wall0, hw * perimeter, p.wall_temperature_k,
        p.piston_area_m2, p.stroke_m, p.viscous_damping_n_s_m,
        p.hard_stop_stiffness_n_m, p.hard_stop_damping_n_s_m,
        1.0 / tau if tau > 0.0 else 0.0,
        valve_geometry(p),
    )  # fmt: skip


def constants_tuple(constants: ModelConstants) -> tuple:
    """The constants as :func:`derivatives` and the integrator take them.

    Plain tuples all the way down (the valve geometry too): they unpack faster
    than NamedTuples in pure Python, and a compiled kernel takes them without
    inspecting their class.
    """
    return tuple(constants[:-1]) + (tuple(constants.valve),)


_VALVE = ModelConstants._fields.index("valve")


def held_input(s_target: float, inv_m: float, f_gravity: float, c: tuple) -> tuple:
    """The held input ``u`` of :func:`derivatives` (7 floats), from the spool target (m), 1 /
    moving mass (1/kg) and gravity force (N) of a period, and the constants ``c``."""
    return effective_areas(s_target, c[_VALVE]) + (s_target, inv_m, f_gravity)


# Kept whole (over 80 lines): dy/dt, called at every Runge-Kutta stage (the hottest
# function of the plant) and compiled by numba.njit (sim_bridge.compiled.PHYSICS); one
# equation set, written out as the module docstring derives it.
def derivatives(y: Sequence[float], c: tuple, u: tuple, stop: int) -> list[float]:
    """dy/dt of the actuator (see the module docstring).

    Parameters
    ----------
    y : sequence of 9 floats
        The state.  With the rod resting on a stop its position and velocity
        entries are not read: both follow from the contact balance.
    c : tuple
        :class:`ModelConstants` (as a plain tuple).
    u : tuple
        What the held input fixes: the effective areas (P->A, A->T, P->B,
        B->T; m^2; used when the spool has no lag), the spool target (m),
        1 / moving mass (1/kg) and the gravity force on it (N).
    stop : int
        :data:`FREE`, :data:`ON_RETRACTED_STOP` or :data:`ON_EXTENDED_STOP`.
        Resting on a stop, ``dy/dt[V]`` is 0 and ``dy/dt[X]`` the rod's
        velocity, solved together with the chambers' pressure equations.
    """
    x, v, pa, pb, ta, tb, s, _, _ = y
    a_pa, a_at, a_pb, a_bt, s_target, inv_m, f_gravity = u
    (
        p_s, t_s, p_atm, t_atm,
        b_crit, b_lam, inv_g, c_ch, c_sub, c_lam,  # orifice flow (sim_bridge.valve.mass_flow)
        zr, cp, r_cv, cp_cv, vol_a0, vol_b0, g_wall0, g_wall_m, t_wall,  # chambers
        area, stroke, damping, k_stop, c_stop,  # rod and stops
        inv_tau, valve,  # spool lag
    ) = c  # fmt: skip
    if inv_tau:
        a_pa, a_at, a_pb, a_bt = effective_areas(s, valve)
        ds = (s_target - s) * inv_tau
    else:
        ds = 0.0
    if stop:
        # resting on a stop: the rod sits where the contact spring balances the load
        x = (0.0 if stop == ON_RETRACTED_STOP else stroke) + ((pa - pb) * area - f_gravity) / k_stop
    vol_a = vol_a0 + area * x
    vol_b = vol_b0 - area * x
    # valve mass flows (kg/s): supply -> A, A -> exhaust, supply -> B, B -> exhaust
    m_pa = mass_flow(p_s, t_s, pa, ta, a_pa, b_crit, b_lam, inv_g, c_ch, c_sub, c_lam)
    m_at = mass_flow(pa, ta, p_atm, t_atm, a_at, b_crit, b_lam, inv_g, c_ch, c_sub, c_lam)
    m_pb = mass_flow(p_s, t_s, pb, tb, a_pb, b_crit, b_lam, inv_g, c_ch, c_sub, c_lam)
    m_bt = mass_flow(pb, tb, p_atm, t_atm, a_bt, b_crit, b_lam, inv_g, c_ch, c_sub, c_lam)
    # sum(T mdot) into each chamber: inflow at the upstream temperature, outflow at the chamber's
    tm_a = (t_s * m_pa if m_pa > 0.0 else ta * m_pa) - (ta * m_at if m_at > 0.0 else t_atm * m_at)
    tm_b = (t_s * m_pb if m_pb > 0.0 else tb * m_pb) - (tb * m_bt if m_bt > 0.0 else t_atm * m_bt)
    # heat from the wall (W)
    q_a = (g_wall0 + g_wall_m * x) * (t_wall - ta)
    q_b = (g_wall0 + g_wall_m * (stroke - x)) * (t_wall - tb)
    # net mass flow into each chamber (kg/s)
    dm_a = m_pa - m_at
    dm_b = m_pb - m_bt
    # pressure: dp/dt = (e - c_p/c_v p dV/dt) / V with e = (zR/c_v) (c_p sum(T mdot) + Q)
    e_a = r_cv * (cp * tm_a + q_a)
    e_b = r_cv * (cp * tm_b + q_b)
    if stop:
        # dp/dt = e / V -+ d v with d = c_p/c_v p A / V, and v = dx/dt = A (dp_A - dp_B) / k
        dp0_a = e_a / vol_a
        dp0_b = e_b / vol_b
        d_a = cp_cv * pa * area / vol_a
        d_b = cp_cv * pb * area / vol_b
        v = area * (dp0_a - dp0_b) / (k_stop + area * (d_a + d_b))
        dvol = area * v
        dpa = dp0_a - d_a * v
        dpb = dp0_b + d_b * v
    else:
        dvol = area * v
        dpa = (e_a - cp_cv * pa * dvol) / vol_a
        dpb = (e_b + cp_cv * pb * dvol) / vol_b
    # temperature
    dta = ta * (dpa / pa + dvol / vol_a - dm_a * zr * ta / (pa * vol_a))
    dtb = tb * (dpb / pb - dvol / vol_b - dm_b * zr * tb / (pb * vol_b))
    if stop:
        return [v, 0.0, dpa, dpb, dta, dtb, ds, dm_a, dm_b]
    # rod: pressure force, viscous friction, gravity, and beyond a stop a contact that never pulls
    f = (pa - pb) * area - damping * v - f_gravity
    if x < 0.0:
        f_stop = -k_stop * x - c_stop * v
        if f_stop > 0.0:
            f += f_stop
    elif x > stroke:
        f_stop = k_stop * (stroke - x) - c_stop * v
        if f_stop < 0.0:
            f += f_stop
    return [v, f * inv_m, dpa, dpb, dta, dtb, ds, dm_a, dm_b]
