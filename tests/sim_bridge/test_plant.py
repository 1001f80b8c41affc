"""Physics the plant must obey, and its step interface (sim_bridge.plant).

Every test runs twice: on the pure-Python plant (the reference) and on the
same functions compiled (sim_bridge.compiled).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from sim_bridge.params import PlantParams
from sim_bridge.plant import PERIOD_S, Plant, PlantInputError, PlantOutput
from sim_bridge.valve import Valve as _Model
from tests.helpers.hyp import heavy

UM = 1e-6
DEFAULT = PlantParams()


@pytest.fixture(autouse=True, params=["pure", "compiled"])
def implementation(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    """Make ``Plant(...)`` in the test build this implementation (and check that it runs it)."""
    defaults = dict(Plant.__init__.__kwdefaults__)
    defaults["implementation"] = request.param
    monkeypatch.setattr(Plant.__init__, "__kwdefaults__", defaults)
    assert Plant().implementation == request.param  # compiled means compiled: no fallback here
    return request.param


HORIZONTAL = DEFAULT.replace(orientation="horizontal")


def leak_balanced_pressure(p: PlantParams) -> float:
    """Chamber pressure at which the closed valve's leak in (from P) equals its leak out (to T)."""
    model = _Model(p)
    a_leak = model.areas(0.0)[0]
    t = p.wall_temperature_k
    lo, hi = p.atmosphere_pa, p.supply_abs_pa
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        net = model.flow(p.supply_abs_pa, p.supply_temperature_k, mid, t, a_leak) - model.flow(
            mid, t, p.atmosphere_pa, p.atmosphere_temperature_k, a_leak
        )
        lo, hi = (mid, hi) if net > 0.0 else (lo, mid)
    return 0.5 * (lo + hi)


def run(plant: Plant, voltages, payload=None) -> list[PlantOutput]:  # noqa: ANN001
    return [plant.step(v, payload) for v in voltages]


# ---------------------------------------------------------------- closed centre
def test_closed_valve_holds_position_within_1um_over_10s_when_leaks_balance():
    # asymmetric chamber volumes (rod at 1/4 stroke), both chambers at the
    # pressure where the closed valve's leakage in and out cancel
    p_eq = leak_balanced_pressure(HORIZONTAL)
    params = HORIZONTAL.replace(initial_position_m=0.05, initial_p_a_pa=p_eq, initial_p_b_pa=p_eq)
    plant = Plant(params)
    outs = run(plant, [0.0] * 1000)
    assert outs[-1].time_s == pytest.approx(10.0)
    assert max(abs(o.position_m - 0.05) for o in outs) < 1 * UM


def test_closed_valve_holds_a_symmetric_rod_within_1um_over_10s():
    params = HORIZONTAL.replace(initial_position_m=0.1, initial_p_a_pa=4e5, initial_p_b_pa=4e5)
    outs = run(Plant(params), [0.0] * 1000)
    assert max(abs(o.position_m - 0.1) for o in outs) < 1 * UM


def test_voltage_inside_the_dead_band_leaves_the_valve_closed():
    params = HORIZONTAL.replace(initial_position_m=0.1, initial_p_a_pa=4e5, initial_p_b_pa=4e5)
    a, b = Plant(params), Plant(params)
    for _ in range(100):
        oa = a.step(0.0)
        ob = b.step(0.99 * params.dead_band_v)
    assert oa == ob


# ---------------------------------------------------------------- directions
def test_positive_voltage_extends_and_negative_retracts():
    params = DEFAULT.replace(initial_position_m=0.1, initial_p_a_pa=3e5, initial_p_b_pa=3e5)
    up = run(Plant(params), [6.0] * 30)[-1].position_m
    down = run(Plant(params), [-6.0] * 30)[-1].position_m
    assert up > 0.1 + 1e-3
    assert down < 0.1 - 1e-3


def test_full_voltage_crosses_the_stroke_in_about_the_papers_2_s():
    plant = Plant(DEFAULT)
    run(plant, [12.0] * 400)
    assert plant.output().position_m > 0.199
    outs = run(plant, [-12.0] * 400)
    t90 = next(o.time_s for o in outs if o.position_m < 0.02) - 4.0
    assert 0.5 < t90 < 3.0


@pytest.mark.slow
def test_mirrored_voltages_give_mirrored_motion_when_horizontal():
    params = HORIZONTAL.replace(initial_position_m=0.1, initial_p_a_pa=3e5, initial_p_b_pa=3e5)
    rng = np.random.default_rng(7)
    volts = np.repeat(rng.choice([12.0, -12.0, 3.0, -5.0, 0.0, 0.3, 8.0], size=40), 20)
    a, b = Plant(params), Plant(params)
    for v in volts:
        oa = a.step(float(v))
        ob = b.step(float(-v))
        assert (oa.position_m - 0.1) == pytest.approx(-(ob.position_m - 0.1), abs=1 * UM)
        assert oa.p_a_pa == pytest.approx(ob.p_b_pa, rel=1e-5)


# ---------------------------------------------------------------- conservation
def _worst_mass_mismatch(plant: Plant) -> float:
    """Largest |chamber mass change - net valve inflow| / chamber mass over a contact-rich run."""
    m0 = plant.chamber_masses_kg()
    volts = [12.0] * 150 + [0.0] * 50 + [-12.0] * 250 + [4.0] * 100 + [-3.0] * 100
    worst = most_in = 0.0
    for v in volts:
        plant.step(v)
        for m, m_start, inflow in zip(
            plant.chamber_masses_kg(), m0, plant.valve_mass_in_kg(), strict=True
        ):
            worst = max(worst, abs(m - m_start - inflow) / m)
            most_in = max(most_in, abs(inflow))
    assert most_in > 1e-3  # air really did flow (a filled chamber holds ~4 g)
    return worst


def test_chamber_mass_changes_only_by_the_valve_flows():
    # default tolerances: pressure atol 1 Pa is 1e-5 of a vented chamber
    assert _worst_mass_mismatch(Plant(DEFAULT)) < 2e-5


@pytest.mark.slow
def test_chamber_mass_mismatch_shrinks_with_the_integration_tolerance():
    tight = Plant(DEFAULT, rtol=1e-9, atol=(1e-11, 1e-9, 1e-3, 1e-3, 1e-6, 1e-6))
    assert _worst_mass_mismatch(tight) < 2e-7


# ---------------------------------------------------------------- hard stops
def _stop_bound(plant: Plant, v_max: float) -> float:
    """Largest penetration the stop compliance allows: static + impact (m)."""
    p = plant.params
    k = p.hard_stop_stiffness_n_m
    m = p.piston_mass_kg + max(p.payload_kg, 20.0)
    f_static = p.supply_abs_pa * p.piston_area_m2 + m * p.gravity_m_s2
    return f_static / k + v_max * math.sqrt(m / k)


@pytest.mark.parametrize("orientation", ["vertical", "horizontal"])
def test_rod_stays_within_the_stroke_up_to_the_stop_compliance(orientation):
    plant = Plant(DEFAULT.replace(orientation=orientation))
    pattern = [12.0] * 120 + [-12.0] * 5 + [12.0] * 3 + [-12.0] * 200 + [12.0] * 2 + [0.0] * 20
    xs, vmax, contacts = [], 0.0, 0
    for i, v in enumerate(pattern * 2):
        out = plant.step(v, payload_kg=20.0 if i % 97 < 40 else 0.0)
        xs.append(out.position_m)
        vmax = max(vmax, abs(out.velocity_m_s))
        contacts += out.hard_stop_contact
    bound = _stop_bound(plant, vmax)
    assert min(xs) >= -bound
    assert max(xs) <= plant.params.stroke_m + bound
    assert min(xs) < 0.0 and max(xs) > plant.params.stroke_m  # both stops were pressed
    assert contacts > 100


@pytest.mark.slow
@heavy
@given(
    st.lists(
        st.tuples(
            st.floats(-50.0, 50.0, allow_nan=False),
            st.integers(1, 40),
            st.floats(0.0, 30.0, allow_nan=False),
        ),
        min_size=1,
        max_size=12,
    )
)
def test_no_nan_or_negative_pressure_whatever_the_input(segments):
    plant = Plant(DEFAULT)
    for volts, periods, payload in segments:
        for _ in range(periods):
            out = plant.step(volts, payload)
            assert all(math.isfinite(v) for v in out[:7])
            assert out.p_a_pa > 0.0 and out.p_b_pa > 0.0
            assert out.t_a_k > 0.0 and out.t_b_k > 0.0


# ---------------------------------------------------------------- accuracy
def test_matches_a_tight_scipy_reference_within_1um():
    seq = [(12.0, 10.0)] * 100 + [(0.0, 10.0)] * 20 + [(-12.0, 5.0)] * 130 + [(2.0, 5.0)] * 50
    plant = Plant(DEFAULT)
    ref = Plant(DEFAULT)
    y = np.array(ref.state)
    worst = 0.0
    for v, m in seq:
        x = plant.step(v, m).position_m
        f = ref.derivative_function(v, m)
        y[6] = ref._period_constants(v, m)[0]
        sol = solve_ivp(
            lambda t, yy, f=f: f(t, yy.tolist()), (0.0, PERIOD_S), y, method="DOP853",
            rtol=1e-10, atol=(1e-12, 1e-10, 1e-4, 1e-4, 1e-7, 1e-7, 1e-13, 1e-14, 1e-14),
        )  # fmt: skip
        y = sol.y[:, -1]
        worst = max(worst, abs(x - y[0]))
    assert worst <= 1 * UM


# ---------------------------------------------------------------- interface
def test_same_inputs_give_the_same_outputs_bit_for_bit():
    volts = [12.0] * 80 + [-7.5] * 60 + [0.0] * 10 + [1.3] * 30
    a = run(Plant(DEFAULT), volts)
    b = run(Plant(DEFAULT), volts)
    assert a == b


def test_reset_returns_to_the_initial_state():
    plant = Plant(DEFAULT)
    first = run(plant, [12.0] * 50)
    plant.reset()
    assert plant.time_s == 0.0
    assert plant.state == Plant(DEFAULT).state
    assert run(plant, [12.0] * 50) == first


def test_one_step_is_one_period():
    plant = Plant(DEFAULT)
    out = plant.step(0.0)
    assert out.time_s == PERIOD_S == plant.time_s == 0.01


def test_voltage_beyond_the_valve_range_is_clipped_to_it():
    a, b = Plant(DEFAULT), Plant(DEFAULT)
    assert run(a, [100.0] * 30 + [-1e9] * 30) == run(b, [12.0] * 30 + [-12.0] * 30)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_voltage_is_rejected_and_changes_nothing(bad):
    plant = Plant(DEFAULT)
    run(plant, [5.0] * 10)
    before = (plant.state, plant.time_s)
    with pytest.raises(PlantInputError, match="voltage_v"):
        plant.step(bad)
    assert (plant.state, plant.time_s) == before


@pytest.mark.parametrize("bad", ["5", None, True])
def test_non_numeric_voltage_is_rejected(bad):
    with pytest.raises(PlantInputError, match="voltage_v"):
        Plant(DEFAULT).step(bad)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -1.0, -1e-9])
def test_bad_payload_is_rejected_and_changes_nothing(bad):
    plant = Plant(DEFAULT)
    run(plant, [5.0] * 10)
    before = (plant.state, plant.time_s, plant.payload_kg)
    with pytest.raises(PlantInputError, match="payload_kg"):
        plant.step(1.0, payload_kg=bad)
    assert (plant.state, plant.time_s, plant.payload_kg) == before


def test_bad_hold_duration_is_rejected():
    with pytest.raises(PlantInputError, match="duration_s"):
        Plant(DEFAULT).hold(1.0, 0.0)


def test_payload_step_on_a_vertical_rod_is_a_disturbance():
    fg = DEFAULT.moving_mass_kg * DEFAULT.gravity_m_s2
    params = DEFAULT.replace(
        initial_position_m=0.1,
        initial_p_a_pa=4e5 + fg / DEFAULT.piston_area_m2 / 2,
        initial_p_b_pa=4e5 - fg / DEFAULT.piston_area_m2 / 2,
    )
    plant = Plant(params)
    run(plant, [0.0] * 10)
    x0 = plant.output().position_m
    outs = [plant.step(0.0, payload_kg=20.0) for _ in range(50)]
    assert outs[-1].position_m < x0 - 1e-3  # the heavier load compresses chamber A
    assert plant.payload_kg == 20.0


def test_payload_changes_nothing_at_rest_when_horizontal():
    params = HORIZONTAL.replace(initial_position_m=0.1, initial_p_a_pa=4e5, initial_p_b_pa=4e5)
    plant = Plant(params)
    outs = [plant.step(0.0, payload_kg=25.0) for _ in range(50)]
    assert max(abs(o.position_m - 0.1) for o in outs) < 1 * UM


@pytest.mark.parametrize("kwargs", [{"method": "rk4"}, {"rtol": 0.0}, {"atol": (1.0,) * 5}])
def test_bad_solver_settings_are_rejected(kwargs):
    with pytest.raises(ValueError):
        Plant(DEFAULT, **kwargs)


# ---------------------------------------------------------------- options
def _time_to_cross(params: PlantParams) -> float:
    plant = Plant(params)
    run(plant, [12.0] * 300)
    outs = run(plant, [-12.0] * 400)
    return next(o.time_s for o in outs if o.position_m < 0.02) - 3.0


def test_pipe_friction_slows_the_actuator_about_twofold():
    with_pipe = _time_to_cross(DEFAULT)
    without = _time_to_cross(DEFAULT.replace(pipe_lumping="volume_only"))
    assert 1.5 < with_pipe / without < 4.0


def test_spool_lag_delays_the_response():
    fast = run(Plant(DEFAULT), [12.0] * 5)[-1].position_m
    lagged_plant = Plant(DEFAULT.replace(spool_time_constant_s=0.02))
    lagged = run(lagged_plant, [12.0] * 5)[-1].position_m
    assert 0.0 < lagged < fast
    assert lagged_plant.state[6] == pytest.approx(DEFAULT.spool_max_m * (1 - math.exp(-2.5)))


def test_hard_stop_contact_is_reported_only_at_a_stop():
    plant = Plant(DEFAULT.replace(initial_position_m=0.1, initial_p_a_pa=3e5, initial_p_b_pa=3e5))
    assert not plant.step(0.0).hard_stop_contact
    outs = run(plant, [12.0] * 200)
    assert outs[-1].hard_stop_contact and outs[-1].position_m > DEFAULT.stroke_m
    assert not any(o.hard_stop_contact for o in outs if o.position_m < 0.19)


def test_hold_advances_time_by_its_duration():
    plant = Plant(DEFAULT)
    plant.step(1.0)
    out = plant.hold(1.0, 0.0025)
    assert out.time_s == pytest.approx(0.0125) == plant.time_s
