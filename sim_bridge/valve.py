"""The 4/3 closed-centre valve: spool, orifice areas (eq. 19), pipes in series, mass flow.

The valve has four orifices, P->A, A->T, P->B and B->T.  A positive spool
displacement opens P->A and B->T, a negative one P->B and A->T; inside the
overlap (``|s| <= spool_leak_m``) all four leak.  Each orifice is in series
with its pipe's friction, lumped as an equivalent orifice.

Everything the plant calls while integrating is a module-level function of
floats (:func:`orifice_area`, :func:`series_area`, :func:`effective_areas`,
:func:`mass_flow`), its constants computed once per parameter set
(:func:`valve_geometry`, :func:`flow_constants`).  :class:`Valve` bundles them
for one parameter set, for characterisation and tests.
"""

from __future__ import annotations

import math
from math import sqrt
from typing import NamedTuple

from sim_bridge.params import PlantParams


class ValveGeometry(NamedTuple):
    """Constants of eq. 19 and of the pipes, for :func:`effective_areas`."""

    spool_leak_m: float
    """End of the overlap: below this opening an orifice only leaks (m)."""
    spool_max_m: float
    """Full spool travel (m)."""
    area_leak_m2: float
    """Orifice area inside the overlap (m^2)."""
    area_slope_m2_m: float
    """Area gained per metre of opening beyond the overlap (m^2/m)."""
    discharge_coefficient: float
    """C_d of every valve orifice."""
    pipe_area_m2: float
    """Area of the orifice equivalent to one pipe's friction (m^2); inf if no friction."""


class FlowConstants(NamedTuple):
    """Constants of the compressible orifice flow, for :func:`mass_flow` (in its argument order)."""

    critical_ratio: float
    """Pressure ratio (downstream / upstream) at and below which the flow is choked."""
    laminar_ratio: float
    """Pressure ratio above which the flow is linear in the pressure difference."""
    inv_gamma: float
    """1 / gamma."""
    choked_coefficient: float
    """``sqrt(gamma / zR) (2 / (gamma + 1))^((gamma + 1) / (2 (gamma - 1)))`` (s sqrt(K) / m)."""
    subsonic_coefficient: float
    """``sqrt(2 gamma / ((gamma - 1) zR))`` (s sqrt(K) / m)."""
    laminar_coefficient: float
    """``subsonic_coefficient sqrt(a (a - B_lam)) / (1 - B_lam)`` with ``a = B_lam^(1/gamma)``:
    the linearised flow equals the subsonic one at the ratio ``B_lam = laminar_ratio``."""


def spool_target_m(p: PlantParams, voltage_v: float) -> float:
    """Spool displacement commanded by a voltage: linear, clipped at +-voltage_max_v (m)."""
    return spool_target(voltage_v, p.voltage_max_v, p.spool_max_m)


def spool_target(voltage_v: float, voltage_max_v: float, spool_max_m: float) -> float:
    """:func:`spool_target_m` from plain floats (the compiled bench loop calls it too)."""
    v = min(max(voltage_v, -voltage_max_v), voltage_max_v)
    return v / voltage_max_v * spool_max_m


def darcy_factor(reynolds: float, roughness_m: float, diameter_m: float) -> float:
    """Darcy friction factor, Haaland's formula (the paper's eq. 10)."""
    x = 6.9 / reynolds + (roughness_m / (3.7 * diameter_m)) ** 1.11
    return (-1.8 * math.log10(x)) ** -2


def pipe_effective_area_m2(p: PlantParams) -> float:
    """Area of the orifice equivalent to one pipe's friction (m^2); inf if no friction.

    Turbulent pipe loss ``dp = K mdot^2 / (2 rho A_t^2)`` with
    ``K = f_Darcy (L + L_eqv) / D`` equals an orifice ``mdot = A_e sqrt(2 rho dp)``
    with ``A_e = A_t / sqrt(K)``.  ``f_Darcy`` is evaluated at
    ``pipe_reference_reynolds``.
    """
    if p.pipe_lumping != "series_restriction":
        return math.inf
    d = math.sqrt(4.0 * p.pipe_area_m2 / math.pi)
    f = darcy_factor(p.pipe_reference_reynolds, p.pipe_roughness_m, d)
    k = f * p.pipe_length_m * (1.0 + p.pipe_equivalent_length_fraction) / d
    if not k > 0.0:  # a pipe too short to lose anything (a length of 5e-324 m): no friction
        return math.inf
    return p.pipe_area_m2 / math.sqrt(k)


def valve_geometry(p: PlantParams) -> ValveGeometry:
    """The constants of eq. 19 and of the pipes for a parameter set."""
    slope = (p.orifice_area_max_m2 - p.orifice_area_leak_m2) / (p.spool_max_m - p.spool_leak_m)
    return ValveGeometry(
        p.spool_leak_m, p.spool_max_m, p.orifice_area_leak_m2, slope,
        p.discharge_coefficient, pipe_effective_area_m2(p),
    )  # fmt: skip


def flow_constants(p: PlantParams) -> FlowConstants:
    """The orifice flow's constants for a parameter set (zR = gas constant x compressibility)."""
    g = p.gamma
    rz = p.gas_constant_j_kgk * p.compressibility
    b_lam = p.laminar_pressure_ratio
    inv_gamma = 1.0 / g
    choked = math.sqrt(g / rz) * (2.0 / (g + 1.0)) ** ((g + 1.0) / (2.0 * (g - 1.0)))
    subsonic = math.sqrt(2.0 * g / ((g - 1.0) * rz))
    a = b_lam**inv_gamma
    laminar = subsonic * math.sqrt(a * (a - b_lam)) / (1.0 - b_lam)
    return FlowConstants(p.critical_pressure_ratio, b_lam, inv_gamma, choked, subsonic, laminar)


def orifice_area(
    opening_m: float, spool_leak_m: float, spool_max_m: float, area_leak_m2: float,
    area_slope_m2_m: float,
) -> float:  # fmt: skip
    """Eq. 19: area of one orifice for a spool opening (m, signed towards this orifice) (m^2).

    ``A = A_leak`` up to the end of the overlap ``x_leak``, then
    ``A = A_leak + slope (min(x, x_max) - x_leak)``: linear up to full travel.
    """
    if opening_m <= spool_leak_m:
        return area_leak_m2
    return area_leak_m2 + area_slope_m2_m * (min(opening_m, spool_max_m) - spool_leak_m)


def orifice_area_m2(p: PlantParams, opening_m: float) -> float:
    """Eq. 19 (:func:`orifice_area`) for a parameter set (m^2)."""
    g = valve_geometry(p)
    return orifice_area(opening_m, g.spool_leak_m, g.spool_max_m, g.area_leak_m2, g.area_slope_m2_m)


def series_area(a1_m2: float, a2_m2: float) -> float:
    """The one orifice equivalent to two in series: ``A1 A2 / sqrt(A1^2 + A2^2)`` (m^2)."""
    return a1_m2 * a2_m2 / sqrt(a1_m2 * a1_m2 + a2_m2 * a2_m2)


def effective_areas(spool_m: float, g: ValveGeometry) -> tuple[float, float, float, float]:
    """Effective areas (P->A, A->T, P->B, B->T) for spool displacement ``spool_m`` (m^2).

    Each is the valve orifice's ``C_d A`` (eq. 19) in series with its pipe's
    equivalent orifice (none if ``g.pipe_area_m2`` is inf).  P->A and B->T
    open with a positive spool, A->T and P->B with a negative one.
    """
    leak_m, max_m, area_leak, slope, cd, a_pipe = g
    opens_pa = orifice_area(spool_m, leak_m, max_m, area_leak, slope) * cd
    opens_pb = orifice_area(-spool_m, leak_m, max_m, area_leak, slope) * cd
    if a_pipe != math.inf:
        opens_pa = series_area(opens_pa, a_pipe)
        opens_pb = series_area(opens_pb, a_pipe)
    return (opens_pa, opens_pb, opens_pb, opens_pa)


def mass_flow(
    p1: float, t1: float, p2: float, t2: float, area_m2: float,
    critical_ratio: float, laminar_ratio: float, inv_gamma: float,
    choked_coefficient: float, subsonic_coefficient: float, laminar_coefficient: float,
) -> float:  # fmt: skip
    """Mass flow from node 1 to node 2 through an orifice of effective area ``area_m2`` (kg/s).

    With ``p_u, T_u`` the upstream node (the higher pressure), ``p_d`` the
    downstream pressure and ``b = p_d / p_u``:

    - choked, ``b <= critical_ratio``:
      ``mdot = A p_u choked_coefficient / sqrt(T_u)``;
    - subsonic, ``b < laminar_ratio``:
      ``mdot = A p_u subsonic_coefficient sqrt(a (a - b) / T_u)`` with
      ``a = b^(1/gamma)``;
    - near ``b = 1``, linearised (no infinite slope at ``dp = 0``):
      ``mdot = A laminar_coefficient (p_1 - p_2) / sqrt(T_u)``.

    Negative when the air flows from node 2 to node 1.  The constants are
    :class:`FlowConstants`' fields, in that order (passed one by one: faster
    than a tuple in pure Python).
    """
    if p1 >= p2:
        pr = p2 / p1
        if pr <= critical_ratio:
            return area_m2 * p1 * choked_coefficient / sqrt(t1)
        if pr < laminar_ratio:
            a = pr**inv_gamma
            return area_m2 * p1 * subsonic_coefficient * sqrt(a * (a - pr) / t1)
        return area_m2 * laminar_coefficient * (p1 - p2) / sqrt(t1)
    pr = p1 / p2
    if pr <= critical_ratio:
        return -area_m2 * p2 * choked_coefficient / sqrt(t2)
    if pr < laminar_ratio:
        a = pr**inv_gamma
        return -area_m2 * p2 * subsonic_coefficient * sqrt(a * (a - pr) / t2)
    return area_m2 * laminar_coefficient * (p1 - p2) / sqrt(t2)


class Valve:
    """One parameter set's valve: :func:`effective_areas` and :func:`mass_flow`, constants bound."""

    def __init__(self, p: PlantParams) -> None:
        self.geometry = valve_geometry(p)
        self.flow_constants = flow_constants(p)

    def areas(self, spool_m: float) -> tuple[float, float, float, float]:
        """Effective areas (P->A, A->T, P->B, B->T) for spool displacement ``spool_m`` (m^2)."""
        return effective_areas(spool_m, self.geometry)

    def flow(self, p1: float, t1: float, p2: float, t2: float, area_m2: float) -> float:
        """Mass flow from node 1 (Pa, K) to node 2 through effective area ``area_m2`` (kg/s)."""
        return mass_flow(p1, t1, p2, t2, area_m2, *self.flow_constants)
