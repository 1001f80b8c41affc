"""The plant's parameter set: Table 1 of the paper plus every modelling choice.

One frozen dataclass, :class:`PlantParams`, holds every number the plant
uses.  Defaults are the paper's Table 1 (Rwafa & Ghayoor); where the paper is
silent the choice is a named field with a documented default, listed in
docs/plant.md ("Model assumptions"); ``docs/modelling.md`` gives each open question
of the paper, the choice made and its reason.  Values are validated on
construction (and therefore also on :meth:`PlantParams.replace` and
:func:`dataclasses.replace`); a bad value raises :class:`PlantParamError`
naming the field.

All quantities are SI; pressures are absolute unless the name says gauge.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

ORIENTATIONS = ("vertical", "horizontal")
"""``vertical``: gravity acts on piston + payload against extension; ``horizontal``: no gravity."""

SUPPLY_READINGS = ("gauge", "absolute")
"""How ``supply_pressure_pa`` is read: above atmosphere (SimScape pressure source) or absolute."""

PIPE_LUMPINGS = ("series_restriction", "volume_only", "none")
"""Pipe models: volume + friction as a series restriction, volume only, or no pipe at all."""

_CHOICES: dict[str, tuple[str, ...]] = {
    "orientation": ORIENTATIONS,
    "supply_pressure_reading": SUPPLY_READINGS,
    "pipe_lumping": PIPE_LUMPINGS,
}


SENSOR_MAX_M = 0.0065535
"""Largest sensor noise or quantum EXPERIMENT_INFO can announce (16 bits of 0.1 um)."""


class PlantParamError(ValueError):
    """A plant parameter is missing, unknown or non-physical; the message names it."""


@dataclass(frozen=True)
class PlantParams:
    """Physical parameters and modelling choices of the pneumatic actuator.

    Attributes (SI units; the suffix names the unit)
    ----------
    supply_pressure_pa : float > 0
        Table 1 "7e5 Pa", read according to ``supply_pressure_reading``.
    supply_pressure_reading : {"gauge", "absolute"}
        ``gauge`` (default): SimScape's pressure source keeps 7e5 Pa *above*
        the 1 bar reservoir, i.e. 8 bar absolute.  ``absolute``: 7 bar abs.
    supply_temperature_k : float > 0
        Temperature of the supplied air (Table 1: 293.15 K).
    gas_constant_j_kgk, compressibility, cp_j_kgk, gamma : float
        Air: R = 287, z = 0.999 (p = z rho R T), c_p = 1010, gamma = 1.4.
    atmosphere_pa, atmosphere_temperature_k : float > 0
        Exhaust (tank) reservoir: 1e5 Pa, 293.15 K (Table 1 reference state).
    discharge_coefficient : float in (0, 1]
        Valve orifice C_d = 0.82.
    orifice_area_max_m2, orifice_area_leak_m2 : float > 0
        Eq. 19: 4e-6 m^2 at full spool travel, 1e-10 m^2 leakage (closed).
    spool_leak_m, spool_max_m : float > 0
        Eq. 19: 2e-4 m (end of the overlap), 5e-3 m (full travel).
    voltage_max_v : float > 0
        Valve input range +-12 V, mapped linearly onto +-spool_max_m.
        Gives the dead band 12 * 2e-4 / 5e-3 = 0.48 V.
    spool_time_constant_s : float >= 0
        First-order lag from voltage to spool position.  0 (default): the
        spool follows the voltage at once (the paper gives no spool dynamics).
    laminar_pressure_ratio : float in (0.5283, 1)
        B_lam = 0.999: above this downstream/upstream pressure ratio the
        orifice flow is linearised in the pressure difference.
    pipe_lumping : {"series_restriction", "volume_only", "none"}
        ``series_restriction`` (default): each pipe's volume is added to its
        chamber and its friction acts as an orifice in series with the valve
        orifice.  ``volume_only``: volume, no friction.  ``none``: neither.
    pipe_length_m, pipe_area_m2, pipe_roughness_m : float > 0
        1 m, 5e-6 m^2 (Table 1 says "m"; m^2 is meant), 15e-6 m.
    pipe_equivalent_length_fraction : float >= 0
        Local resistances as extra length: 0.1 (10 % of the pipe length).
    pipe_reference_reynolds : float > 0
        Reynolds number at which the Darcy factor (eq. 10, Haaland) of the
        series restriction is evaluated; 1.5e5 is the fully open valve's
        choked flow at 8 bar (the regime where pipe friction matters).  The
        pipe friction uses this number directly: the plant computes no
        Reynolds number from the flow, so it needs no air viscosity.
    stroke_m, piston_area_m2, dead_volume_m3 : float > 0
        0.2 m, 0.002 m^2 on both faces (no rod area given), 4e-5 m^3 per chamber.
    wall_heat_transfer_w_m2k : float >= 0
        Gas-wall coefficient kappa_p = 100 W/(m^2 K); 0 makes the chambers adiabatic.
    wall_temperature_k : float > 0
        The wall is a constant-temperature body (3 kg x 870 J/(kg K) is ~2.6 kJ/K
        against ~1 J/K of gas): 293.15 K.
    piston_mass_kg : float > 0
        1 kg.
    payload_kg : float >= 0
        Payload on the rod: 10 kg (the paper's characterisation payload).
    viscous_damping_n_s_m, hard_stop_stiffness_n_m, hard_stop_damping_n_s_m : float
        200 N s/m; hard stops at 0 and stroke: 1e7 N/m, 1500 N s/m (never pulls).
    orientation : {"vertical", "horizontal"}
        ``vertical`` (default): gravity on piston + payload opposes extension.
    gravity_m_s2 : float >= 0
        9.80665 m/s^2 (used only when vertical).
    initial_position_m : float in [0, stroke_m]
        L_init = 0 (retracted stop).
    initial_velocity_m_s : float
        0.
    initial_p_a_pa, initial_p_b_pa : float > 0
        Chamber pressures at t = 0 (absolute): 1e5 Pa (vented).  Chamber A
        is the cap side (pressure in A extends the rod).
    initial_t_a_k, initial_t_b_k : float > 0
        Chamber gas temperatures at t = 0: 293.15 K.

    Realism options of the bridge's I/O (all off by default; applied by
    :mod:`sim_bridge.sensor` and :mod:`sim_bridge.node`, announced in
    EXPERIMENT_INFO):

    sensor_noise_std_m : float in [0, 6.5e-3]
        Gaussian noise on the reported rod position, standard deviation (m).
    sensor_quantum_m : float in [0, 6.5e-3]
        The position sensor's resolution: positions are reported rounded to
        this step (m); 0: no quantisation beyond the frame's 1 um.
    sensor_delay_periods : int in [0, 255]
        Transport delay of the position sensor, whole periods (10 ms each).
    valve_offset_v : float in [-voltage_max_v, voltage_max_v]
        Offset of the valve's input: the valve sees the command plus this (V).
    noise_seed : int in [0, 2**32 - 1]
        Seed of the sensor noise (the same seed gives the same noise).
    """

    supply_pressure_pa: float = 7e5
    supply_pressure_reading: str = "gauge"
    supply_temperature_k: float = 293.15
    gas_constant_j_kgk: float = 287.0
    compressibility: float = 0.999
    cp_j_kgk: float = 1010.0
    gamma: float = 1.4
    atmosphere_pa: float = 1e5
    atmosphere_temperature_k: float = 293.15
    discharge_coefficient: float = 0.82
    orifice_area_max_m2: float = 4e-6
    orifice_area_leak_m2: float = 1e-10
    spool_leak_m: float = 2e-4
    spool_max_m: float = 5e-3
    voltage_max_v: float = 12.0
    spool_time_constant_s: float = 0.0
    laminar_pressure_ratio: float = 0.999
    pipe_lumping: str = "series_restriction"
    pipe_length_m: float = 1.0
    pipe_area_m2: float = 5e-6
    pipe_roughness_m: float = 15e-6
    pipe_equivalent_length_fraction: float = 0.1
    pipe_reference_reynolds: float = 1.5e5
    stroke_m: float = 0.2
    piston_area_m2: float = 0.002
    dead_volume_m3: float = 4e-5
    wall_heat_transfer_w_m2k: float = 100.0
    wall_temperature_k: float = 293.15
    piston_mass_kg: float = 1.0
    payload_kg: float = 10.0
    viscous_damping_n_s_m: float = 200.0
    hard_stop_stiffness_n_m: float = 1e7
    hard_stop_damping_n_s_m: float = 1500.0
    orientation: str = "vertical"
    gravity_m_s2: float = 9.80665
    initial_position_m: float = 0.0
    initial_velocity_m_s: float = 0.0
    initial_p_a_pa: float = 1e5
    initial_p_b_pa: float = 1e5
    initial_t_a_k: float = 293.15
    initial_t_b_k: float = 293.15
    sensor_noise_std_m: float = 0.0
    sensor_quantum_m: float = 0.0
    sensor_delay_periods: float = 0
    valve_offset_v: float = 0.0
    noise_seed: float = 0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in _CHOICES:
                if value not in _CHOICES[f.name]:
                    raise PlantParamError(
                        f"{f.name} must be one of {', '.join(_CHOICES[f.name])}, got {value!r}"
                    )
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise PlantParamError(f"{f.name} must be a number, got {value!r}")
            if not math.isfinite(value):
                raise PlantParamError(f"{f.name} must be finite, got {value!r}")
            # store floats (an int from a TOML file is fine)
            object.__setattr__(self, f.name, float(value))
        self._check()

    def _check(self) -> None:
        positive = (
            "supply_pressure_pa", "supply_temperature_k", "gas_constant_j_kgk",
            "compressibility", "cp_j_kgk", "atmosphere_pa",
            "atmosphere_temperature_k", "orifice_area_max_m2", "orifice_area_leak_m2",
            "spool_leak_m", "spool_max_m", "voltage_max_v", "pipe_length_m", "pipe_area_m2",
            "pipe_roughness_m", "pipe_reference_reynolds", "stroke_m", "piston_area_m2",
            "dead_volume_m3", "wall_temperature_k", "piston_mass_kg",
            "hard_stop_stiffness_n_m", "initial_p_a_pa", "initial_p_b_pa",
            "initial_t_a_k", "initial_t_b_k",
        )  # fmt: skip
        for name in positive:
            if getattr(self, name) <= 0.0:
                raise PlantParamError(f"{name} must be > 0, got {getattr(self, name)!r}")
        non_negative = (
            "spool_time_constant_s", "pipe_equivalent_length_fraction",
            "wall_heat_transfer_w_m2k", "payload_kg", "viscous_damping_n_s_m",
            "hard_stop_damping_n_s_m", "gravity_m_s2",
        )  # fmt: skip
        for name, hi in (("sensor_noise_std_m", SENSOR_MAX_M), ("sensor_quantum_m", SENSOR_MAX_M)):
            if not 0.0 <= getattr(self, name) <= hi:
                raise PlantParamError(f"{name} must be in [0, {hi}] m, got {getattr(self, name)!r}")
        for name, hi in (("sensor_delay_periods", 255), ("noise_seed", 0xFFFF_FFFF)):
            value = getattr(self, name)
            if not (value.is_integer() and 0 <= value <= hi):
                raise PlantParamError(f"{name} must be a whole number in [0, {hi}], got {value!r}")
        if abs(self.valve_offset_v) > self.voltage_max_v:
            raise PlantParamError(
                f"valve_offset_v must be within +-voltage_max_v "
                f"({self.voltage_max_v} V), got {self.valve_offset_v!r}"
            )
        for name in non_negative:
            if getattr(self, name) < 0.0:
                raise PlantParamError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if self.supply_abs_pa <= self.atmosphere_pa:
            raise PlantParamError(
                f"supply_pressure_pa must give a supply above atmosphere "
                f"({self.atmosphere_pa} Pa abs), got {self.supply_abs_pa} Pa abs"
            )
        if self.gamma <= 1.0:
            raise PlantParamError(f"gamma must be > 1, got {self.gamma!r}")
        if not 0.0 < self.discharge_coefficient <= 1.0:
            raise PlantParamError(
                f"discharge_coefficient must be in (0, 1], got {self.discharge_coefficient!r}"
            )
        if self.orifice_area_leak_m2 >= self.orifice_area_max_m2:
            raise PlantParamError(
                "orifice_area_leak_m2 must be below orifice_area_max_m2, "
                f"got {self.orifice_area_leak_m2!r} >= {self.orifice_area_max_m2!r}"
            )
        if self.spool_leak_m >= self.spool_max_m:
            raise PlantParamError(
                f"spool_leak_m must be below spool_max_m, got {self.spool_leak_m!r} "
                f">= {self.spool_max_m!r}"
            )
        if not self.critical_pressure_ratio < self.laminar_pressure_ratio < 1.0:
            raise PlantParamError(
                f"laminar_pressure_ratio must be in ({self.critical_pressure_ratio:.4f}, 1), "
                f"got {self.laminar_pressure_ratio!r}"
            )
        if self.cp_j_kgk <= self.gas_constant_j_kgk * self.compressibility:
            raise PlantParamError(
                f"cp_j_kgk must exceed z R = {self.gas_constant_j_kgk * self.compressibility} "
                f"(c_v = c_p - z R > 0), got {self.cp_j_kgk!r}"
            )
        if not 0.0 <= self.initial_position_m <= self.stroke_m:
            raise PlantParamError(
                f"initial_position_m must be in [0, stroke_m={self.stroke_m}], "
                f"got {self.initial_position_m!r}"
            )

    # ------------------------------------------------------------------ derived
    @property
    def supply_abs_pa(self) -> float:
        """Supply pressure, absolute (Pa)."""
        if self.supply_pressure_reading == "gauge":
            return self.supply_pressure_pa + self.atmosphere_pa
        return self.supply_pressure_pa

    @property
    def critical_pressure_ratio(self) -> float:
        """Choking pressure ratio (2 / (gamma + 1))^(gamma / (gamma - 1)); 0.5283 for air."""
        g = self.gamma
        return (2.0 / (g + 1.0)) ** (g / (g - 1.0))

    @property
    def moving_mass_kg(self) -> float:
        """Piston plus payload (kg)."""
        return self.piston_mass_kg + self.payload_kg

    @property
    def dead_band_v(self) -> float:
        """Voltage below which every orifice stays at its leakage area (V)."""
        return self.voltage_max_v * self.spool_leak_m / self.spool_max_m

    # ------------------------------------------------------------------ building
    def replace(self, **changes: Any) -> PlantParams:
        """A copy with ``changes`` applied, validated like a new instance."""
        unknown = sorted(set(changes) - _FIELD_NAMES)
        if unknown:
            raise PlantParamError(f"unknown plant parameter {unknown[0]!r}")
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any]) -> PlantParams:
        """Build from a mapping (a scenario file's ``[plant]`` table); missing keys keep defaults.

        Raises
        ------
        PlantParamError
            On an unknown key (named) or a bad value.
        """
        if not isinstance(mapping, Mapping):
            raise PlantParamError(f"plant parameters must be a table, got {type(mapping).__name__}")
        return cls().replace(**dict(mapping))

    def to_dict(self) -> dict[str, float | str]:
        """Every field by name (JSON-ready)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


_FIELD_NAMES = frozenset(f.name for f in fields(PlantParams))
