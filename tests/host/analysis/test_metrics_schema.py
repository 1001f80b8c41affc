"""metrics.json has one documented shape (host/analysis/metrics.schema.json) in every mode.

The lock-step, real-time and report outputs are checked here; ``run --processes``
in tests/host/bench/test_processes.py, with its own run.
"""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import pytest

from host.analysis.results import SCHEMA_PATH
from host.bench.clock import WallClock
from host.bench.lockstep import BenchOptions, run
from host.commands.cli import main
from host.scenarios.scenario import load
from tests.helpers.schema import validate

SCHEMA = json.loads(SCHEMA_PATH.read_text())
GAIN_CHANGE = Path(__file__).resolve().parents[2] / "golden" / "gain-change.toml"


def test_the_schema_is_a_valid_schema() -> None:
    jsonschema.Draft202012Validator.check_schema(SCHEMA)


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["paper-tracking", "repetitive-cycle", str(GAIN_CHANGE)])
def test_lockstep_runs_follow_the_schema(tmp_path: Path, scenario: str) -> None:
    res = run(BenchOptions(scenario=load(scenario, duration_s=8.0), out_dir=tmp_path, plots=False))
    validate(json.loads(res.metrics_path.read_text()))


def test_a_realtime_run_follows_the_schema(tmp_path: Path, monkeypatch) -> None:  # noqa: ANN001
    now = [0.0]

    def perf() -> float:
        now[0] += 0.0001
        return now[0]

    def sleep(dt: float) -> None:
        now[0] += dt

    monkeypatch.setattr(
        "host.bench.lockstep.WallClock", lambda: WallClock(perf_counter=perf, sleep=sleep)
    )
    res = run(
        BenchOptions(
            scenario=load("paper-tracking", duration_s=0.5),
            out_dir=tmp_path,
            clock="realtime",
            plots=False,
        )
    )
    m = json.loads(res.metrics_path.read_text())
    validate(m)
    assert m["timing"]["bench"]["period_error_ms"]["n"] == 50


def test_a_report_follows_the_schema(tmp_path: Path) -> None:
    res = run(
        BenchOptions(
            scenario=load("paper-tracking", duration_s=3.0), out_dir=tmp_path / "run", plots=False
        )
    )
    assert (
        main(
            ["report", str(res.trace_path), "--out", str(tmp_path / "rep"), "--quiet", "--no-plots"]
        )
        == 0
    )
    validate(json.loads((tmp_path / "rep" / "metrics.json").read_text()))


def test_a_bad_metrics_file_fails_the_schema() -> None:
    with pytest.raises(jsonschema.ValidationError):
        validate({"scenario": "x"})


def test_the_judgement_is_in_the_schema_and_the_old_verdict_words_are_not(tmp_path: Path) -> None:
    res = run(BenchOptions(scenario=load("paper-tracking", duration_s=3.0), out_dir=tmp_path,
                           plots=False))  # fmt: skip
    m = json.loads(res.metrics_path.read_text())
    validate(m)
    assert m["verdict"] == m["judgement"]["verdict"] == "PASS"
    names = [c["name"] for c in m["judgement"]["checks"]]
    assert names == ["clean run", "within +-2 mm after every step"]
    for bad in ({**m, "verdict": "pass"}, {**m, "judgement": {**m["judgement"], "verdict": "ok"}}):
        with pytest.raises(jsonschema.ValidationError):
            validate(bad)
