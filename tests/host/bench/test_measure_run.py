"""``pneubench run --measure``, ``report`` and the MF4 file: the measurement beside the trace."""

from __future__ import annotations

import builtins
import hashlib
import importlib.util
import json
from pathlib import Path

import asammdf
import jsonschema
import pytest

from firmware_model.measurements import MEAS_BY_NAME
from host.analysis.measurement import Channel, Group, Measurement, frame_bits
from host.analysis.results import SCHEMA_PATH
from host.base.errors import UnavailableError
from host.bench.lockstep import BenchOptions, run
from host.commands.cli import main
from host.gains.daq import parse_names
from host.scenarios.scenario import load
from tests.helpers.c_twin import need_c

SCHEMA = json.loads(SCHEMA_PATH.read_text())
GAIN_CHANGE = Path(__file__).resolve().parents[2] / "golden" / "gain-change.toml"
NAMES = "ilc_memory,pid_integrator,law_output"


def _run(tmp_path: Path, firmware: str = "python", **kwargs) -> object:
    sc = load("paper-tracking", duration_s=2.0)
    opts = BenchOptions(
        scenario=sc,
        out_dir=tmp_path,
        plots=False,
        firmware=firmware,
        measure=tuple(parse_names(NAMES)),
        epoch_s=1_800_000_000.0,
        **kwargs,
    )
    return run(opts)


# ------------------------------------------------------------------ MF4
def _measurement() -> Measurement:
    rows = [MEAS_BY_NAME[n] for n in ("law_output_uv", "node_state", "valve_command_mv")]
    chans = [
        Channel(m.name, m.ctype, m.unit, m.scale_num, m.scale_den, m.description, raw)
        for m, raw in zip(
            rows, ([-12_000_000, 5, 12_000_000], [0, 2, 4], [-32768, 0, 32767]), strict=True
        )  # fmt: skip
    ]
    group = Group("ctrl10ms", 0, 3, [0.0, 0.03, 0.06], [0.0, 0.03, 0.06], chans, [8, 4])
    return Measurement(1_800_000_000.25, [group], calibration={"pid_i_limit_mv": 9000})


def test_an_mf4_written_is_read_by_asammdf_with_the_values(tmp_path: Path) -> None:
    m = _measurement()
    path = m.write_mf4(tmp_path / "m.mf4")
    mdf = asammdf.MDF(str(path))
    try:
        assert mdf.header.start_time.timestamp() == pytest.approx(m.epoch_s, abs=1e-6)
        for ch in m.groups[0].channels:
            raw = mdf.get(ch.name, raw=True)
            assert [int(v) for v in raw.samples] == ch.raw
            assert list(raw.timestamps) == m.groups[0].t_s
            assert raw.unit == ch.unit
            phys = mdf.get(ch.name)
            assert list(phys.samples) == pytest.approx(ch.physical(), rel=1e-12, abs=1e-12)
    finally:
        mdf.close()


def test_an_mf4_reads_back_as_the_measurement(tmp_path: Path) -> None:
    m = _measurement()
    back = Measurement.read_mf4(m.write_mf4(tmp_path / "m.mf4"))
    assert back.epoch_s == pytest.approx(m.epoch_s, abs=1e-6)
    (g,), (h,) = back.groups, m.groups
    assert (g.name, g.event, g.prescaler, g.t_s, g.clock_s, g.dto_bytes) == (
        h.name, h.event, h.prescaler, h.t_s, h.clock_s, h.dto_bytes)  # fmt: skip
    assert [(c.name, c.raw) for c in g.channels] == [(c.name, c.raw) for c in h.channels]
    assert back.calibration == m.calibration


def test_writing_mf4_without_asammdf_names_the_extra(tmp_path: Path, monkeypatch) -> None:
    real = builtins.__import__

    def no_asammdf(name: str, *args, **kwargs):  # noqa: ANN202
        if name.startswith("asammdf"):
            raise ImportError(name)
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_asammdf)
    with pytest.raises(UnavailableError, match=r"pip install 'pneubench\[mf4\]'"):
        _measurement().write_mf4(tmp_path / "m.mf4")


def test_a_can_frames_bits_with_worst_case_stuffing() -> None:
    assert frame_bits(8) == 135 and frame_bits(8, stuffing=False) == 111
    assert frame_bits(0, stuffing=False) == 47


def test_missing_samples_are_the_gaps_in_the_firmwares_clock() -> None:
    g = _measurement().groups[0]
    g.clock_s = [0.0, 0.03, 0.12]  # prescaler 3: 0.06 and 0.09 missing
    assert g.missing() == 2


# ------------------------------------------------------------------ the bench
@pytest.mark.slow
def test_a_measured_run_writes_the_mf4_beside_the_trace_with_every_tick(tmp_path: Path) -> None:
    res = _run(tmp_path)
    assert res.files.measurement_path == tmp_path / "measurements.mf4" and res.trace_path.exists()
    m = res.metrics
    jsonschema.validate(m, SCHEMA, cls=jsonschema.Draft202012Validator)
    meas = m["measurement"]
    assert meas["lists"] == [
        {"name": "ctrl10ms", "event": 0, "prescaler": 1, "dtos_per_sample": 3, "samples": 200,
         "samples_missing": 0}
    ]  # fmt: skip
    assert meas["dtos_sent"] == meas["dtos_received"] == 600 and meas["problems"] == []
    assert meas["daq_frames_per_s"] == 300.0
    assert m["clean"]
    back = Measurement.read_mf4(res.files.measurement_path)
    t, ch = back.channel("law_output_uv")
    assert t == [round(k * 0.01, 6) for k in range(200)]
    assert back.calibration is not None and back.calibration["u_max_mv"] == 12000


@pytest.mark.slow
@pytest.mark.c
def test_the_c_firmwares_measured_run_is_the_models_byte_for_byte(tmp_path: Path) -> None:
    """DTOs included: the C slave sends the model's DTO frames, tick for tick."""
    need_c()
    py = _run(tmp_path / "py")
    c = _run(tmp_path / "c", firmware="c")
    digest = [hashlib.sha256(r.trace_path.read_bytes()).hexdigest() for r in (py, c)]
    assert digest[0] == digest[1]
    assert py.metrics["measurement"]["dtos_sent"] == c.metrics["measurement"]["dtos_sent"] == 600


@pytest.mark.slow
def test_a_measured_run_is_reproducible_and_a_run_without_is_unchanged(tmp_path: Path) -> None:
    a, b = _run(tmp_path / "a"), _run(tmp_path / "b")
    assert a.trace_path.read_bytes() == b.trace_path.read_bytes()
    sc = load("paper-tracking", duration_s=2.0)
    plain = run(BenchOptions(sc, tmp_path / "plain", plots=False, epoch_s=1_800_000_000.0))
    assert plain.run.measurement is None and "measurement" not in plain.metrics
    assert plain.files.measurement_path is None
    assert plain.trace_path.read_bytes() != a.trace_path.read_bytes()  # the DTOs are frames


# ------------------------------------------------------------------ the command line
@pytest.mark.slow
def test_run_then_report_show_the_measurement(tmp_path: Path, capsys) -> None:
    out = tmp_path / "run"
    status = main(["run", "--measure", NAMES, "--duration", "2", "--out", str(out),
                   "--epoch", "0"])  # fmt: skip
    judged = json.loads((out / "metrics.json").read_text())
    # 2 s of paper-tracking may miss its settling expectation: the exit status is the verdict's
    assert status == {"PASS": 0, "FAIL": 1}[judged["verdict"]]
    assert not [e for e in judged["events"] if e["kind"] == "measurement_lost"]
    printed = capsys.readouterr()
    assert "XCP DAQ of 3 variables" in printed.out and "300 frames/s" in printed.out
    assert {"measurements.mf4", "measurements.png", "trace.blf"} <= {p.name for p in out.iterdir()}
    rep = tmp_path / "rep"
    assert main(["report", str(out / "trace.blf"), "--out", str(rep), "--quiet"]) == status
    assert (rep / "measurements.png").exists()
    m = json.loads((rep / "metrics.json").read_text())
    jsonschema.validate(m, SCHEMA, cls=jsonschema.Draft202012Validator)
    ran = json.loads((out / "metrics.json").read_text())["measurement"]
    for key in ("variables", "lists", "daq_frames_per_s", "daq_bus_load_pct", "ranges"):
        assert m["measurement"][key] == ran[key], key


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--measure", "no_such_thing"], "unknown variable 'no_such_thing'"),
        (["--measure", "law_output", "--no-trace"], "drop --no-trace"),
        (["--prescaler", "3"], "--prescaler applies to --measure"),
        (["--measure", "law_output", "--prescaler", "0"], "argument --prescaler"),
        (["--measure", "timing_p99_period", "--duration", "1"], "1 s timing task"),
        (["--measure", "law_output", "--scenario", str(GAIN_CHANGE)], "one master at a time"),
    ],
)
def test_measure_options_that_cannot_work_are_one_line_errors(
    tmp_path: Path, capsys, argv: list[str], message: str
) -> None:
    assert main(["run", *argv, "--out", str(tmp_path / "x"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and message in err and "\n" not in err
    assert not (tmp_path / "x" / "measurements.mf4").exists()


def test_measure_without_asammdf_names_the_extra(tmp_path: Path, capsys, monkeypatch) -> None:
    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda n, *a: None if n == "asammdf" else real(n, *a)
    )
    assert main(["run", "--measure", "law_output", "--out", str(tmp_path / "x"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "pip install 'pneubench[mf4]'" in err and err.count("\n") == 1
