"""``pneubench identify``: closed-loop identification over CAN, from the trace alone."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from dbc.enums import NodeState
from host.analysis.trace import read
from host.commands.cli import main
from host.studies.identify import Experiment, Setup, excitation, health, identify, kept, measured

K, TAU = 0.02, 0.05
"""The known linear test plant: 0.02 m/(V s), 50 ms lag (corner at 3.2 Hz, inside the band)."""
SHORT = Experiment(amplitude_v=1.0, period_s=10.0, periods=3)
"""A 10 s sweep over 0.5-10 Hz, one discarded and three kept periods (41.5 s simulated)."""


@pytest.fixture(scope="module")
def noise_free(tmp_path_factory: pytest.TempPathFactory) -> dict:
    out = tmp_path_factory.mktemp("id-linear")
    return identify([SHORT], Setup(linear_plant=(K, TAU)), out)


@pytest.mark.slow
def test_a_noise_free_linear_plant_is_recovered_exactly(noise_free: dict) -> None:
    run = noise_free["amplitudes"][0]
    assert run["valid"], run["problems"]
    assert abs(run["truth"]["gain_error_pct"]) < 0.5
    assert abs(run["truth"]["tau_error_pct"]) < 0.5
    assert all(run["estimate"]["good"])  # linear and noise-free: coherent everywhere


@pytest.mark.slow
def test_known_plant_with_10_percent_noise_is_recovered_within_5_percent(
    noise_free: dict, tmp_path: Path
) -> None:
    # 10 % noise: RMS of the noise = 10 % of the RMS of the noise-free position excursion
    y = kept(measured(read(Path(noise_free["amplitudes"][0]["trace"]))), SHORT, "y")
    noise = 0.1 * float(np.std(y))
    argv = ["identify", "--linear-plant", str(K), str(TAU), "--noise-rms-m", repr(noise),
            "--amplitudes", "1", "--period", "10", "--periods", "3", "--out", str(tmp_path),
            "--quiet"]  # fmt: skip
    assert main(argv) == 0
    doc = json.loads((tmp_path / "identify.json").read_text())
    run = doc["amplitudes"][0]
    assert doc["noise_rms_m"] == pytest.approx(noise)
    assert run["truth"]["within_5pct"], run["truth"]
    assert abs(run["truth"]["gain_error_pct"]) <= 5 and abs(run["truth"]["tau_error_pct"]) <= 5
    assert not all(run["estimate"]["good"])  # the noise shows in the coherence, bins are marked
    assert (tmp_path / "identify.png").read_bytes()[:4] == b"\x89PNG"


@pytest.mark.slow
def test_the_bench_plant_matches_its_own_sine_response_within_3_db(tmp_path: Path) -> None:
    exp = Experiment(amplitude_v=3.0, period_s=10.0, periods=2)
    run = identify([exp], Setup(), tmp_path)["amplitudes"][0]
    assert run["valid"], run["problems"]
    beside = run["plant_response"]
    assert beside["within_3db_with_coherence_0_9"], beside
    assert beside["max_abs_difference_db"] <= 3.0
    assert run["fits"]["integrator_resonance"]["fit_pct"] > run["fits"]["integrator_lag"]["fit_pct"]


def test_sweep_is_periodic_at_its_peak_and_the_first_period_is_discarded() -> None:
    x, keep, lines = excitation(SHORT)
    n = SHORT.n_period
    assert keep == [False, True, True, True] and lines is None
    assert np.abs(x).max() <= 1.0 and np.array_equal(x[:n], x[n : 2 * n])


def test_multisine_plays_each_realisation_twice_and_keeps_the_second() -> None:
    exp = Experiment(kind="multisine", amplitude_v=2.0, period_s=10.0, periods=2)
    x, keep, lines = excitation(exp)
    n = exp.n_period
    assert keep == [False, True, False, True]
    assert np.array_equal(x[:n], x[n : 2 * n]) and not np.array_equal(x[:n], x[2 * n : 3 * n])
    assert np.abs(x).max() == pytest.approx(2.0, abs=1e-3)
    assert lines is not None and lines.min() >= 5 and lines.max() <= 100  # 0.5-10 Hz at 0.1 Hz


def test_a_run_that_went_safe_or_touched_a_stop_is_not_clean() -> None:
    x, keep, _ = excitation(SHORT)
    n = SHORT.k_start + len(x) + 10
    data = {k: np.zeros(n) for k in ("r", "u", "y", "contact", "pa", "pb")}
    data["applied"] = np.ones(n)
    data["state"] = np.full(n, float(NodeState.RUN))
    assert health(data, SHORT) == []
    data["state"][SHORT.k_start + 100] = NodeState.SAFE
    data["contact"][SHORT.k_start + 5] = 1
    data["applied"][SHORT.k_start + 7] = 0
    problems = " / ".join(health(data, SHORT))
    assert "SAFE" in problems and "hard stop" in problems and "did not apply" in problems


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--amplitudes", "7"], "exc_limit_mv"),
        (["--band", "1,60"], "Nyquist"),
        (["--periods", "1"], "--periods"),
        (["--period", "2"], "--period"),
        (["--controller", "nope"], "--controller"),
    ],
)
def test_bad_input_is_one_line_and_runs_nothing(argv, message, tmp_path, capsys) -> None:  # noqa: ANN001
    assert main(["identify", *argv, "--out", str(tmp_path / "x"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and message in err and err.count("\n") == 1
    assert not (tmp_path / "x").exists()
