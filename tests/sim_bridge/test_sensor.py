"""The plant's realism options: sensor delay, noise, quantisation, valve offset; announced."""

from __future__ import annotations

import pytest

import dbc
from dbc.experiment import ExperimentListener, RealismOptions, encode_info, info_frames
from host.analysis.trace import read
from host.bench.lockstep import BenchOptions, run
from host.scenarios.scenario import load
from sim_bridge.params import PlantParams
from sim_bridge.sensor import PositionSensor


def test_defaults_report_the_true_position_bit_for_bit() -> None:
    s = PositionSensor(PlantParams())
    assert not s.active
    for x in (0.0, 0.1234567891, -0.0004):
        assert s.read(x) == x


def test_delay_repeats_the_first_reading_then_lags_by_whole_periods() -> None:
    s = PositionSensor(PlantParams(sensor_delay_periods=2))
    assert [s.read(x) for x in (1.0, 2.0, 3.0, 4.0, 5.0)] == [1.0, 1.0, 1.0, 2.0, 3.0]


def test_quantisation_rounds_to_the_step() -> None:
    s = PositionSensor(PlantParams(sensor_quantum_m=1e-4))
    assert s.read(0.01234) == pytest.approx(0.0123)
    assert s.read(0.01236) == pytest.approx(0.0124)


def test_noise_is_seeded_and_has_the_standard_deviation() -> None:
    def readings(seed: int) -> list[float]:
        s = PositionSensor(PlantParams(sensor_noise_std_m=1e-4, noise_seed=seed))
        return [s.read(0.1) - 0.1 for _ in range(4000)]

    a, b, c = readings(7), readings(7), readings(8)
    assert a == b and a != c
    std = (sum(x * x for x in a) / len(a)) ** 0.5
    assert std == pytest.approx(1e-4, rel=0.05)


def test_the_options_travel_in_experiment_info() -> None:
    opts = RealismOptions(2e-5, 1e-5, 3, -0.25, 12345)
    listener = ExperimentListener()
    for values in info_frames(0xDEADBEEF, "noisy", opts, ticks=100):
        listener.take(dbc.EXPERIMENT_INFO_ID, encode_info(values, 0))
    assert listener.hash == 0xDEADBEEF and listener.name == "noisy"
    got = listener.options
    assert got is not None
    assert (got.sensor_delay_periods, got.noise_seed) == (3, 12345)
    assert got.sensor_noise_std_m == pytest.approx(2e-5) and got.valve_offset_v == -0.25


@pytest.mark.slow
def test_a_noisy_run_is_deterministic_and_differs_from_a_clean_one(tmp_path) -> None:
    base = load("paper-tracking", duration_s=2.0)
    noisy = base.replace(
        plant={**base.plant, "sensor_noise_std_m": 5e-5, "noise_seed": 3, "valve_offset_v": 0.1}
    )
    a = read(run(BenchOptions(scenario=noisy, out_dir=tmp_path / "a", plots=False)).trace_path)
    b = read(run(BenchOptions(scenario=noisy, out_dir=tmp_path / "b", plots=False)).trace_path)
    c = read(run(BenchOptions(scenario=base, out_dir=tmp_path / "c", plots=False)).trace_path)
    fb = [r for r in a if r.can_id == dbc.PLANT_FEEDBACK_ID]
    assert a == b
    assert fb != [r for r in c if r.can_id == dbc.PLANT_FEEDBACK_ID]
