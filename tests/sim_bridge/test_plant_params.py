"""The plant's parameter set: Table 1 defaults, validation naming the parameter."""

from __future__ import annotations

import dataclasses
import math

import pytest

from sim_bridge.params import PlantParamError, PlantParams

DEFAULT = PlantParams()
NUMERIC = [f.name for f in dataclasses.fields(PlantParams) if isinstance(getattr(DEFAULT, f.name), float)]  # fmt: skip  # noqa: E501


def test_defaults_are_table_1():
    p = DEFAULT
    assert p.supply_pressure_pa == 7e5 and p.supply_pressure_reading == "gauge"
    assert p.supply_abs_pa == 8e5
    assert (p.discharge_coefficient, p.orifice_area_max_m2, p.orifice_area_leak_m2) == (
        0.82, 4e-6, 1e-10,
    )  # fmt: skip
    assert (p.spool_leak_m, p.spool_max_m, p.voltage_max_v) == (2e-4, 5e-3, 12.0)
    assert (p.stroke_m, p.piston_area_m2, p.dead_volume_m3) == (0.2, 0.002, 4e-5)
    assert (p.hard_stop_stiffness_n_m, p.hard_stop_damping_n_s_m) == (1e7, 1500.0)
    assert p.viscous_damping_n_s_m == 200.0 and p.piston_mass_kg == 1.0
    assert (p.pipe_length_m, p.pipe_area_m2, p.pipe_roughness_m) == (1.0, 5e-6, 15e-6)


def test_dead_band_follows_from_the_overlap():
    assert DEFAULT.dead_band_v == pytest.approx(0.48)


def test_absolute_supply_reading_is_7_bar():
    assert DEFAULT.replace(supply_pressure_reading="absolute").supply_abs_pa == 7e5


def test_from_mapping_sets_fields_and_keeps_the_other_defaults():
    p = PlantParams.from_mapping({"payload_kg": 5, "orientation": "horizontal"})
    assert p.payload_kg == 5.0 and isinstance(p.payload_kg, float)
    assert p.orientation == "horizontal"
    assert p.stroke_m == DEFAULT.stroke_m


def test_from_mapping_rejects_an_unknown_key_by_name():
    with pytest.raises(PlantParamError, match="payload_kgs"):
        PlantParams.from_mapping({"payload_kgs": 5})


def test_from_mapping_rejects_a_non_table():
    with pytest.raises(PlantParamError):
        PlantParams.from_mapping([("payload_kg", 5)])  # type: ignore[arg-type]


def test_replace_rejects_an_unknown_key_by_name():
    with pytest.raises(PlantParamError, match="strok"):
        DEFAULT.replace(strok=0.3)


def test_params_are_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        DEFAULT.payload_kg = 3.0  # type: ignore[misc]


def test_dataclasses_replace_is_validated_too():
    with pytest.raises(PlantParamError, match="stroke_m"):
        dataclasses.replace(DEFAULT, stroke_m=-0.1)


def test_param_error_is_a_value_error():
    assert issubclass(PlantParamError, ValueError)


@pytest.mark.parametrize("name", NUMERIC)
@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_non_finite_numbers_are_rejected_by_name(name, bad):
    with pytest.raises(PlantParamError, match=name):
        DEFAULT.replace(**{name: bad})


@pytest.mark.parametrize("name", NUMERIC)
def test_non_numbers_are_rejected_by_name(name):
    with pytest.raises(PlantParamError, match=name):
        DEFAULT.replace(**{name: "7e5"})


@pytest.mark.parametrize(
    "name, bad",
    [
        ("piston_mass_kg", -1.0), ("piston_mass_kg", 0.0), ("payload_kg", -0.5),
        ("piston_area_m2", 0.0), ("piston_area_m2", -0.002), ("orifice_area_max_m2", -1e-6),
        ("orifice_area_leak_m2", 0.0), ("pipe_area_m2", 0.0), ("dead_volume_m3", -1e-5),
        ("stroke_m", 0.0), ("stroke_m", -0.2), ("supply_temperature_k", 0.0),
        ("initial_p_a_pa", 0.0), ("initial_p_b_pa", -1e5), ("initial_t_a_k", -1.0),
        ("initial_t_b_k", 0.0), ("atmosphere_pa", 0.0), ("hard_stop_stiffness_n_m", 0.0),
        ("hard_stop_damping_n_s_m", -1.0), ("viscous_damping_n_s_m", -200.0),
        ("spool_time_constant_s", -0.005), ("wall_heat_transfer_w_m2k", -1.0),
        ("gravity_m_s2", -9.8), ("discharge_coefficient", 0.0), ("discharge_coefficient", 1.2),
        ("gamma", 1.0), ("laminar_pressure_ratio", 1.0), ("laminar_pressure_ratio", 0.4),
        ("initial_position_m", -0.001), ("initial_position_m", 0.25),
        ("orifice_area_leak_m2", 5e-6), ("spool_leak_m", 6e-3), ("cp_j_kgk", 200.0),
        ("compressibility", 0.0), ("voltage_max_v", 0.0), ("pipe_reference_reynolds", 0.0),
        ("pipe_equivalent_length_fraction", -0.1),
    ],
)  # fmt: skip
def test_non_physical_values_are_rejected_by_name(name, bad):
    with pytest.raises(PlantParamError, match=name):
        DEFAULT.replace(**{name: bad})


@pytest.mark.parametrize(
    "changes",
    [
        {"supply_pressure_reading": "absolute", "supply_pressure_pa": 0.9e5},
        {"supply_pressure_reading": "absolute", "supply_pressure_pa": 1e5},
        {"supply_pressure_pa": -0.5e5},
    ],
)
def test_supply_at_or_below_atmosphere_is_rejected(changes):
    with pytest.raises(PlantParamError, match="supply_pressure_pa"):
        DEFAULT.replace(**changes)


@pytest.mark.parametrize("name", ["orientation", "supply_pressure_reading", "pipe_lumping"])
def test_unknown_choices_are_rejected_by_name(name):
    with pytest.raises(PlantParamError, match=name):
        DEFAULT.replace(**{name: "sideways"})


def test_booleans_are_not_numbers():
    with pytest.raises(PlantParamError, match="payload_kg"):
        DEFAULT.replace(payload_kg=True)


def test_to_dict_round_trips_through_from_mapping():
    p = DEFAULT.replace(payload_kg=3.0, orientation="horizontal", pipe_lumping="volume_only")
    assert PlantParams.from_mapping(p.to_dict()) == p
