"""The bench end to end, in lock-step, in process (the project's main job)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import dbc
from host.analysis.trace import read
from host.bench.clock import WallClock
from host.bench.lockstep import BenchOptions, run
from host.commands.cli import main
from host.scenarios.scenario import load


@pytest.fixture(scope="module")
def tracking_run(tmp_path_factory: pytest.TempPathFactory):
    out = tmp_path_factory.mktemp("tracking")
    return run(BenchOptions(scenario=load("paper-tracking"), out_dir=out, plots=True))


@pytest.mark.slow
def test_ilc_reaches_and_holds_2mm_after_every_step(tracking_run) -> None:
    m = tracking_run.metrics
    assert len(m["steps"]) == 4
    for step in m["steps"]:
        assert step["within_2mm"], step
    assert m["within_2mm"] is True
    assert m["max_abs_error_m"] < 0.002
    assert m["frames_lost"] == 0
    assert m["deadline_misses"] == 0


def test_every_cyclic_message_every_10ms_of_simulated_time(tracking_run) -> None:
    records = read(tracking_run.trace_path)
    n = load("paper-tracking").n_ticks
    for cid in (
        dbc.SETPOINT_ID,
        dbc.PLANT_FEEDBACK_ID,
        dbc.VALVE_COMMAND_ID,
        dbc.CONTROLLER_STATUS_ID,
    ):
        times = [r.t_s for r in records if r.can_id == cid]
        assert len(times) == n, hex(cid)
        gaps = {round(b - a, 6) for a, b in zip(times, times[1:], strict=False)}
        assert gaps == {0.01}, (hex(cid), sorted(gaps)[:5])


def test_outputs_written(tracking_run) -> None:
    out = tracking_run.metrics_path.parent
    m = json.loads((out / "metrics.json").read_text())
    for key in (
        "scenario",
        "controller",
        "sim_time_s",
        "wall_time_s",
        "realtime_factor",
        "rise_time_s",
        "overshoot_pct",
        "settling_time_s",
        "steps",
        "ise_m2s",
        "max_abs_error_m",
        "within_2mm",
        "frames_logged",
        "frames_lost",
        "deadline_misses",
    ):
        assert key in m, key
    assert (out / "tracking.png").stat().st_size > 10_000


def test_same_scenario_twice_is_identical(tmp_path: Path, tracking_run) -> None:
    again = run(BenchOptions(scenario=load("paper-tracking"), out_dir=tmp_path, plots=False))
    a = read(tracking_run.trace_path)
    b = read(again.trace_path)
    assert a == b
    strip = ("wall_time_s", "realtime_factor")
    assert {k: v for k, v in tracking_run.metrics.items() if k not in strip} == {
        k: v for k, v in again.metrics.items() if k not in strip
    }


def test_report_equals_run(tmp_path: Path, tracking_run) -> None:
    rc = main(
        [
            "report",
            str(tracking_run.trace_path),
            "--out",
            str(tmp_path),
            "--scenario",
            "paper-tracking",
            "--quiet",
            "--no-plots",
        ]
    )
    assert rc == 0
    rep = json.loads((tmp_path / "metrics.json").read_text())
    run_m = tracking_run.metrics
    for key in (
        "controller",
        "sim_time_s",
        "rise_time_s",
        "overshoot_pct",
        "settling_time_s",
        "ise_m2s",
        "max_abs_error_m",
        "within_2mm",
        "steps",
        "frames_logged",
        "frames_lost",
    ):
        assert rep[key] == run_m[key], key


@pytest.mark.parametrize("suffix", [".asc", ".log"])
def test_other_trace_formats_give_the_same_metrics(tmp_path: Path, suffix: str) -> None:
    sc = load("paper-tracking", duration_s=3.0)
    blf = run(BenchOptions(scenario=sc, out_dir=tmp_path / "blf", plots=False))
    other = run(
        BenchOptions(scenario=sc, out_dir=tmp_path / "x", trace_name=f"trace{suffix}", plots=False)
    )
    assert other.trace_path.suffix == suffix
    assert other.metrics["ise_m2s"] == blf.metrics["ise_m2s"]
    assert [(r.can_id, r.data) for r in read(other.trace_path)] == [
        (r.can_id, r.data) for r in read(blf.trace_path)
    ]


def test_realtime_clock_paces_on_injected_clock(tmp_path: Path, monkeypatch) -> None:
    """The real-time loop waits for absolute deadlines; a fake clock shows it, without sleeping."""
    now = [0.0]
    sleeps: list[float] = []

    def fake_sleep(dt: float) -> None:
        sleeps.append(dt)
        now[0] += dt

    def perf() -> float:
        now[0] += 0.0001  # each clock read costs 0.1 ms of "work"
        return now[0]

    monkeypatch.setattr(
        "host.bench.lockstep.WallClock", lambda: WallClock(perf_counter=perf, sleep=fake_sleep)
    )
    sc = load("paper-tracking", duration_s=0.5)
    res = run(BenchOptions(scenario=sc, out_dir=tmp_path, clock="realtime", plots=False))
    assert len(sleeps) >= sc.n_ticks - 1
    assert res.metrics["deadline_misses"] == 0
    assert res.metrics["clock"] == "realtime"
    assert res.metrics["timing"]["bench"]["period_error_ms"]["n"] == sc.n_ticks


def test_cli_run_quiet(tmp_path: Path) -> None:
    rc = main(
        [
            "run",
            "--scenario",
            "paper-disturbance",
            "--duration",
            "2",
            "--out",
            str(tmp_path),
            "--quiet",
            "--no-plots",
            "--trace",
            "t.log",
        ]
    )
    assert rc == 3  # its first band (the rest at 0.1 m, to 5 s) was cut short at 2 s
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["scenario"] == "paper-disturbance" and m["sim_time_s"] == 2.0
    assert (tmp_path / "t.log").is_file()


@pytest.mark.slow
@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["run", "--scenario", "nope", "--quiet"], "unknown scenario 'nope'"),
        (["run", "--duration", "-1", "--quiet"], "argument --duration"),
        (["run", "--trace", "trace.txt", "--quiet"], "unsupported trace format"),
        (["run", "--trace", "a/b.blf", "--quiet"], "--trace takes a file name"),
        (["report", "missing.blf", "--out", "x"], "no such trace file"),
    ],
)
def test_cli_errors_are_one_line(argv, message, tmp_path: Path, capsys, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and message in err and "\n" not in err
    assert not (tmp_path / "runs").exists()


def test_cli_bad_flag_exits_2(capsys) -> None:
    assert main(["run", "--clock", "sundial"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "argument --clock" in err, err


def test_bad_scenario_file_names_field(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "bad"\n[[reference]]\nhold = 0.5\nfor_s = 1.0\n')
    assert main(["run", "--scenario", str(bad), "--quiet", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "reference[0].hold" in err
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_scheduled_gain_change_is_pushed_over_xcp_and_applies_at_one_tick(tmp_path: Path) -> None:
    """Lower the saturation to 3 V (and the ILC gains under the bound) at t = 3 s."""
    from host.scenarios.scenario import parse

    sc = parse(
        {
            "name": "gain-change",
            "duration_s": 6.0,
            "reference": [
                {"hold": 0.0, "for_s": 0.5},
                {"hold": 0.1, "for_s": 2.5},
                {"hold": 0.15, "for_s": 3.0},
            ],
            "plant": dict(load("paper-tracking").plant),
            "gain_change": [
                {"t": 3.0, "gains": {"ilc_m0": 15, "ilc_m1": 15, "u_max": 3.0}},
                {"t": 4.0, "gains": {"ilc_m0": 500}},
            ],
        }
    )
    res = run(BenchOptions(scenario=sc, out_dir=tmp_path, plots=False))
    first, second = res.metrics["gain_changes"]
    assert first["applied"] is True and first["tick"] == 300
    assert second["applied"] is False and "ilc_m0" in second["rejected"]
    records = read(res.trace_path)
    assert any(r.can_id == dbc.XCP_MASTER_ID for r in records)
    assert any(r.can_id == dbc.XCP_SLAVE_ID for r in records)
    volts = {
        round(r.t_s / 0.01): int.from_bytes(r.data[2:4], "little", signed=True)
        for r in records
        if r.can_id == dbc.VALVE_COMMAND_ID
    }
    assert max(abs(v) for k, v in volts.items() if k < 300) == 12000
    assert max(abs(v) for k, v in volts.items() if k >= 300) <= 3000
    # The setpoint steps 50 mm at tick 300: the old gains answer with about 3 V
    # (60 V/m * 50 mm, less 0.75 of the previous output), the new ones (15 V/m) with
    # under 1 V, from that very tick.
    assert abs(volts[300]) < 1000
    base = run(
        BenchOptions(scenario=sc.replace(gain_changes=()), out_dir=tmp_path / "base", plots=False)
    )
    base_v = {
        round(r.t_s / 0.01): int.from_bytes(r.data[2:4], "little", signed=True)
        for r in read(base.trace_path)
        if r.can_id == dbc.VALVE_COMMAND_ID
    }
    assert base_v[300] > 2500
    assert all(volts[k] == base_v[k] for k in range(300))


def test_progress_is_reported_during_the_run(tmp_path: Path) -> None:
    from host.scenarios.scenario import parse

    sc = parse(
        {
            "name": "p",
            "duration_s": 2.5,
            "reference": [{"hold": 0.0, "for_s": 0.5}, {"hold": 0.05, "for_s": 2.0}],
            "gain_change": [{"t": 1.0, "gains": {"ilc_m0": 50}}],
        }
    )
    seen: list[tuple[int, int]] = []
    run(
        BenchOptions(
            scenario=sc,
            out_dir=tmp_path,
            plots=False,
            progress=lambda done, total: seen.append((done, total)),
        )
    )
    assert seen == [(100, 250), (200, 250), (250, 250)]


def test_no_trace_gives_the_metrics_of_the_trace(tmp_path: Path, tracking_run) -> None:
    rc = main(
        [
            "run",
            "--no-trace",
            "--out",
            str(tmp_path),
            "--quiet",
            "--no-plots",
            "--plant",
            "compiled",
        ]
    )
    assert rc == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metrics.json"]
    m = json.loads((tmp_path / "metrics.json").read_text())
    strip = ("wall_time_s", "realtime_factor")
    assert {k: v for k, v in m.items() if k not in strip} == {
        k: v for k, v in tracking_run.metrics.items() if k not in strip
    }


def test_the_run_names_the_plants_code(tracking_run) -> None:
    assert tracking_run.metrics["nodes"]["plant"]["implementation"] == "compiled"
    assert tracking_run.plant_note is None


def test_no_trace_with_a_trace_name_is_refused(tmp_path: Path, capsys) -> None:
    assert main(["run", "--no-trace", "--trace", "t.asc", "--out", str(tmp_path / "o")]) == 2
    assert "--no-trace writes no trace" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_an_evaluation_writes_no_trace_and_gives_the_traced_runs_figures(
    tracking_run, monkeypatch
) -> None:
    """Tuning and sweeps run the bench without a trace, and score it as the traced run."""
    import host.bench.lockstep
    from host.studies.evaluation import KEYS, Candidate, evaluate

    def no_trace(path: Path) -> None:
        raise AssertionError(f"an evaluation opened a trace: {path}")

    monkeypatch.setattr(host.bench.lockstep, "open_record_writer", no_trace)
    out = evaluate(Candidate(load("paper-tracking")))
    m = tracking_run.metrics
    assert {k: out[k] for k in KEYS} == {k: m.get(k) for k in KEYS}
    assert [s["settling_time_s"] for s in out["steps"]] == [
        s["settling_time_s"] for s in m["steps"]
    ]


def test_a_scenario_file_gets_its_own_default_output_folder(tmp_path: Path, monkeypatch) -> None:  # noqa: ANN001
    """A sweep's worst-case.json names paper-tracking inside; it must not write over
    runs/paper-tracking-ilc/, the nominal run."""
    from host.scenarios.scenario import freeze

    monkeypatch.chdir(tmp_path)
    frozen = freeze(load("paper-tracking", duration_s=0.2), tmp_path / "sweep" / "worst-case.json")
    main(["run", "--scenario", str(frozen), "--quiet", "--no-plots"])
    main(["run", "--duration", "0.2", "--quiet", "--no-plots"])
    assert (tmp_path / "runs" / "worst-case-ilc" / "metrics.json").is_file()
    assert (tmp_path / "runs" / "paper-tracking-ilc" / "metrics.json").is_file()
    m = json.loads((tmp_path / "runs" / "worst-case-ilc" / "metrics.json").read_text())
    assert m["scenario"] == "paper-tracking"  # its name inside, its own folder outside
