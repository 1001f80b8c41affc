"""Scenario files: the shipped ones load, bad ones fail with one line naming the field."""

from __future__ import annotations

from pathlib import Path

import pytest

from host.scenarios.scenario import (
    PERIOD_S,
    ScenarioError,
    initial_params,
    load,
    parse,
    shipped_names,
)

MINIMAL = {"name": "t", "reference": [{"hold": 0.1, "for_s": 1.0}]}


def test_shipped_scenarios_load() -> None:
    assert {"paper-tracking", "paper-disturbance", "repetitive-cycle"} <= set(shipped_names())
    for name in shipped_names():
        sc = load(name)
        assert sc.n_ticks == round(sc.duration_s / PERIOD_S)
        assert all(0.0 <= r <= 0.2 for r in sc.reference)
        assert sc.plant, f"{name} must state its plant assumptions"
        for key in (
            "orientation",
            "initial_p_a_pa",
            "initial_p_b_pa",
            "initial_t_a_k",
            "initial_t_b_k",
        ):
            assert key in sc.plant, f"{name} must state {key}"


def test_paper_tracking_first_step_is_rest_to_0p1() -> None:
    sc = load("paper-tracking")
    k = next(i for i, r in enumerate(sc.reference) if r != 0.0)
    assert sc.reference[k] == pytest.approx(0.1)
    assert sc.reference[k - 1] == 0.0


def test_repetitive_cycle_trials_are_one_cycle_each() -> None:
    sc = load("repetitive-cycle")
    assert sc.trial_starts == tuple(range(0, sc.n_ticks, 400))
    assert sc.reference[:400] == sc.reference[400:800]


def test_ramp_starts_from_previous_value() -> None:
    sc = parse({"name": "r", "start_m": 0.05, "reference": [{"ramp_to": 0.15, "for_s": 0.1}]})
    assert sc.reference[0] == pytest.approx(0.06)
    assert sc.reference[9] == pytest.approx(0.15)


def test_duration_override_holds_last_value() -> None:
    sc = parse(MINIMAL, duration_s=2.0)
    assert sc.n_ticks == 200 and sc.reference[-1] == 0.1


def test_payload_profile_is_piecewise_constant() -> None:
    sc = parse({**MINIMAL, "payload": [[0.0, 10.0], [0.5, 15.0]]})
    assert sc.payload_at(0.49) == 10.0
    assert sc.payload_at(0.5) == 15.0


def test_gains_are_physical_and_converted_to_raw() -> None:
    sc = parse({**MINIMAL, "gains": {"ilc_m0_q16": 30.0}})
    assert initial_params(sc).ilc_m0_q16 == 30 * 65536


@pytest.mark.parametrize(
    ("patch", "message"),
    [
        ({"reference": []}, "reference"),
        ({"reference": [{"hold": 0.3, "for_s": 1}]}, "reference[0].hold"),
        ({"reference": [{"hold": 0.1}]}, "reference[0].for_s"),
        ({"reference": [{"hold": 0.1, "ramp_to": 0.1, "for_s": 1}]}, "exactly one"),
        ({"reference": [{"hold": "x", "for_s": 1}]}, "reference[0].hold"),
        ({"reference": [{"hold": 0.1, "for_s": 1, "speed": 2}]}, "'speed'"),
        ({"controller": "lqr"}, "controller"),
        ({"duration_s": -1}, "duration_s"),
        ({"payload": [[0.0, -1.0]]}, "payload[0].kg"),
        ({"payload": [[1.0, 10.0]]}, "payload[0].t"),
        ({"payload": [[0.0, 10.0], [0.0, 5.0]]}, "payload[1].t"),
        ({"gains": {"no_such_gain": 1.0}}, "gains.no_such_gain"),
        ({"gains": {"ilc_alpha_q16": 2.0}}, "gains.ilc_alpha_q16"),
        ({"plant": {"payload_kg": -1.0}}, "payload_kg"),
        ({"plant": {"warp_drive": 1}}, "warp_drive"),
        ({"repeat": 0}, "repeat"),
        ({"colour": "red"}, "'colour'"),
        ({"gain_change": [{"t": 0.5}]}, "gain_change[0]"),
    ],
)
def test_bad_field_is_named(patch: dict, message: str) -> None:
    with pytest.raises(ScenarioError) as err:
        parse({**MINIMAL, **patch}, source="bad.toml")
    text = str(err.value)
    assert message in text and "\n" not in text and text.startswith("bad.toml")


def test_bad_toml_file_is_one_line(tmp_path: Path) -> None:
    f = tmp_path / "broken.toml"
    f.write_text("name = [unclosed\n")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load(str(f))


def test_unknown_name_lists_shipped() -> None:
    with pytest.raises(ScenarioError, match="paper-tracking"):
        load("no-such-scenario")
