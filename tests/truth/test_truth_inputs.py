"""Issue 22's inputs that hung or traced back, its aliased XCP masters and its messages.

Each test is one finding: it failed before the fix (a hang, a traceback, a wrong word, a
count that was not the truth) and holds the one-line answer now.  The property-based
sweep over every number is tests/hostile/test_hostile_numbers.py.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import random
import re
import signal
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

import dbc
from firmware_model.calibration import STATUS_SIZE
from host.analysis import results
from host.analysis.trace import Record, read
from host.base.errors import StorageError
from host.base.jsonfile import write_json
from host.bench.lockstep import BenchOptions, simulate
from host.commands.cli import main
from host.gains.units import resolve, to_raw
from host.interfaces.faultspec import FaultSpecError, parse
from host.scenarios.scenario import load
from sim_bridge.params import PlantParamError, PlantParams
from tests.helpers.procutil import Procs, cli

ROOT = Path(__file__).resolve().parents[2]
HANG_S = 30.0
"""Bound on what used to hang: minutes before the fix, milliseconds after."""


@contextlib.contextmanager
def deadline(seconds: float = HANG_S) -> Iterator[None]:
    """Fail (not hang) if the block has not returned after ``seconds``."""

    def expired(signum: int, frame: Any) -> None:
        raise TimeoutError(f"still running after {seconds:g} s")

    old = signal.signal(signal.SIGALRM, expired)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, old)


def one_line(rc: int, capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and err.startswith("error: "), err
    return err


# -- numbers that cost nothing to refuse -------------------------------------------------------


@pytest.mark.parametrize("text", ["1e99999999", "1e9999999", "-1e99999999", "1e-99999999"])
def test_a_gain_of_any_exponent_is_parsed_at_once(text: str) -> None:
    """Probe: ``gains set ilc_m0=1e99999999`` computed for minutes (an exact fraction of a
    hundred million digits) before any bus opened."""
    p = resolve("ilc_m0")
    with deadline():
        if text == "1e-99999999":
            assert to_raw(p, text) == 0
        else:
            with pytest.raises(ValueError, match="does not fit int32"):
                to_raw(p, text)


def test_gains_set_of_a_huge_value_is_one_line_before_any_bus(
    capsys: pytest.CaptureFixture[str],
) -> None:
    with deadline():
        rc = main(["gains", "set", "ilc_m0=1e99999999", "-i", "virtual", "-c", "nobody"])
    assert "ilc_m0: 1e99999999 V/m does not fit int32" in one_line(rc, capsys)


@pytest.mark.parametrize(
    "argv",
    [
        ["firmware", "--duration", "nan"],
        ["firmware", "--until", "nan"],
        ["firmware", "--phase-ms", "1e300", "--duration", "1"],
        ["plant", "--until", "nan"],
        ["log", "x.blf", "--duration", "nan"],
        ["run", "--epoch", "inf"],
        ["run", "--processes", "--startup-s", "inf"],
        ["plant", "--epoch", "inf"],
        ["host", "--epoch", "inf"],
        ["run", "--duration", "nan"],
        ["gains", "set", "--apply-timeout", "-1", "ilc_m0=1"],
        ["gains", "set", "--apply-timeout", "nan", "ilc_m0=1"],
        ["tune", "--w-overshoot", "nan"],
    ],
)
def test_a_non_finite_option_is_refused_in_one_line_naming_it(
    argv: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    """Probe: these printed ``ready`` and ran forever, traced back with OverflowError, said
    ``cannot convert float NaN to integer`` without naming the option, or were accepted."""
    status = main(argv)
    err = capsys.readouterr().err.strip()
    option = next(a for a in argv if a.startswith("--") and a != "--processes")
    assert status == 2 and len(err.splitlines()) == 1, err
    assert err.startswith(f"error: pneubench {argv[0]}") and f"argument {option}" in err


def test_a_plant_parameter_beyond_physics_is_refused_by_name() -> None:
    """Probe: ``viscous_damping_n_s_m = 1e12`` was accepted; a 0.5 s run printed nothing
    for 90 s (a 10 ms step took 1.18 s at 1e8, ten times more per decade)."""
    with pytest.raises(PlantParamError, match="viscous_damping_n_s_m must be <= 100000"):
        PlantParams(viscous_damping_n_s_m=1e12)


def test_a_plant_too_stiff_to_integrate_fails_at_its_first_periods(tmp_path: Path) -> None:
    """Within every range and still too stiff: the integrator's step budget per period ends
    the run with a clear error instead of a crawl."""
    from sim_bridge.plant import Plant, PlantIntegrationError

    plant = Plant(
        PlantParams(viscous_damping_n_s_m=1e5, piston_mass_kg=1e-3, payload_kg=0.0),
        implementation="pure",
    )
    with deadline(), pytest.raises(PlantIntegrationError, match="too stiff to integrate"):
        for _ in range(100):
            plant.step(12.0)


def test_a_scenario_integer_of_5000_digits_is_one_line() -> None:
    from host.scenarios.scenario import ScenarioError, loads

    with pytest.raises(ScenarioError, match="not valid TOML"):
        loads(b"name = 'x'\nseed = " + b"9" * 5000 + b"\n")


# -- a tune that found nothing -------------------------------------------------------------------


def test_a_nan_cost_is_no_candidate() -> None:
    from host.studies.tune import REFUSED_COST, TuneLog, Weights, cost_of, costed

    metrics = {"ise_m2s": math.nan, "steps": [], "sim_time_s": 1.0, "clean": True}
    cost, parts = cost_of(metrics, Weights())
    assert cost == REFUSED_COST and parts == {"not_finite": REFUSED_COST}
    entry = {"cost": cost, "components": parts, "metrics": metrics}
    assert not costed(entry)
    assert TuneLog(dims=[], evaluations=[entry]).best is None


def test_a_tune_without_a_best_set_does_not_exit_0(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    """Probe: a tune whose every candidate was refused said "no candidate could be run" and
    exited 0."""
    from host.commands import tune as tune_cmd

    def nothing(*args: Any, **kwargs: Any) -> dict[str, Any]:
        return {"interrupted": False, "best": None, "refused": 8, "evaluations_run": 0}

    monkeypatch.setattr(tune_cmd, "tune_and_report", nothing)
    rc = main(["tune", "--out", str(tmp_path), "--quiet", "--workers", "1"])
    err = capsys.readouterr().err.strip()
    assert rc == 1 and err.splitlines() == [err]
    assert err.startswith("error: no candidate could be run and costed (8 refused")


def test_json_never_holds_nan(tmp_path: Path) -> None:
    """Probe: tune.json held ``NaN`` tokens, which no JSON reader takes."""
    with pytest.raises(StorageError, match="a NaN or an infinity"):
        write_json(tmp_path / "x.json", {"cost": math.nan})
    assert not (tmp_path / "x.json").exists()


# -- one master per bus, however it is named ---------------------------------------------------


@pytest.mark.processes
def test_one_bus_server_by_two_names_is_one_master_lock(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """Probe: ``ws://127.0.0.1:P/`` and ``ws://localhost:P/`` took different locks; two
    ``gains set`` at once failed with protocol errors instead of "firmware busy"."""
    import can

    from host.gains.lock import MasterLock, channel_key

    procs = Procs()
    try:
        server = procs.start("bus-server", cli("bus-server", "--port", "0"))
        url = server.wait_line(lambda ln: ln.startswith("ws://"))
        port = int(url.rstrip("/").rsplit(":", 1)[1])
        a = can.Bus(interface="remote", channel=f"ws://127.0.0.1:{port}/")
        b = can.Bus(interface="remote", channel=f"ws://localhost:{port}")
        try:
            assert channel_key(a) == channel_key(b)
            with MasterLock(a):
                rc = main(["gains", "get", "-i", "remote", "-c", f"ws://localhost:{port}/"])
                assert "firmware busy with another master" in one_line(rc, capsys)
        finally:
            a.shutdown()
            b.shutdown()
    finally:
        procs.close()


def test_a_faulty_bus_locks_the_bus_it_wraps() -> None:
    import can

    from host.gains.lock import channel_key

    inner = {"interface": "virtual", "channel": "lock-key", "preserve_timestamps": True}
    plain = can.Bus(**inner)
    wrapped = can.Bus(interface="faulty", inner=inner, faults="drop:p=0.1")
    try:
        assert channel_key(plain) == channel_key(wrapped)
    finally:
        plain.shutdown()
        wrapped.shutdown()


# -- messages ------------------------------------------------------------------------------------


def test_a_trace_whose_every_frame_fails_its_check_is_reported_not_traced_back(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Probe: a garbage ASC trace gave ``max() arg is an empty sequence``."""
    path = tmp_path / "garbage.asc"
    path.write_text(
        "date Mon Jan 1 00:00:00 2024\nbase hex timestamps absolute\n"
        "   1.0 1 120 Rx d 5 7A 26 52 59 C0\n"
        "   0.01 1 100 Rx d 8 6F DA 78 14 61 27 7E CB\n"
        "   abc 1 7F1 Rx d 1 18\n"
        "   1e9 1 110 Rx d 8 30 F5 17 7A 06 0A 9F EE\n"
    )
    rc = main(["report", str(path), "--out", str(tmp_path / "rep"), "--no-plots"])
    out = capsys.readouterr().out
    assert rc in (0, 1) and "frames failing their E2E check: 1" in out and "PASS" not in out


@pytest.mark.parametrize("kind", ["fifo", "device", "directory"])
def test_a_trace_that_is_no_regular_file_is_said_so(
    kind: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Probe: a FIFO or a device given as a trace was "no such trace file"."""
    path = {"fifo": tmp_path / "t.blf", "device": Path("/dev/null"), "directory": tmp_path}[kind]
    if kind == "fifo":
        os.mkfifo(path)
    with deadline():
        rc = main(["report", str(path), "--out", str(tmp_path / "rep")])
    assert "not a regular file" in one_line(rc, capsys)


def test_a_fault_parameter_given_twice_is_refused() -> None:
    """Probe: ``p=0.1,p=0.2`` silently took the last."""
    with pytest.raises(FaultSpecError, match="'p' given twice"):
        parse("drop:p=0.1,p=0.2")


def test_frames_of_a_wrong_length_are_not_counted_as_lost() -> None:
    """Probe: under injected malformed frames, "frames lost: 1023" where the plant missed
    eight commands: a wrong-length frame's byte 1 was read as an alive counter."""
    res = simulate(
        BenchOptions(scenario=load("paper-tracking", duration_s=2.0), out_dir=Path("unused"),
                     trace_name=None)
    )  # fmt: skip
    rng = random.Random(0)
    records: list[Record] = []
    for r in res.records:
        records.append(r)
        if r.can_id == dbc.VALVE_COMMAND_ID and rng.random() < 0.5:
            length = rng.choice([1, 2, 3, 5, 8])
            records.append(
                Record(r.t_s, r.can_id, bytes(rng.getrandbits(8) for _ in range(length)))
            )
    m, _ = results.assemble(None, records, clock=None, processes=False, wall_s=None, nodes=None)
    malformed = len(records) - len(res.records)
    assert m["frames_lost"] == 0
    assert f"frames of a wrong length: {malformed}" in m["problems"] and m["clean"] is False


def test_docs_give_the_status_block_its_size_and_the_slave_its_answers() -> None:
    """Probe: docs/xcp.md said the status block was 8 bytes (it is 10) and that the slave was
    silent before CONNECT (a 1-byte CONNECT gets ERR_CMD_SYNTAX)."""
    from firmware_model.calibration import Calibration
    from firmware_model.xcp_slave import Err, XcpSlave

    text = (ROOT / "docs" / "xcp.md").read_text()
    assert re.search(rf"0x20002000, {STATUS_SIZE} bytes \| commit status", text)
    assert len(Calibration().status_image()) == STATUS_SIZE
    assert "Before CONNECT the slave is silent" not in text
    assert XcpSlave(Calibration()).handle(bytes([0xFF])) == bytes([0xFE, Err.CMD_SYNTAX])
    assert "`ERR_CMD_SYNTAX`" in text.split("Before CONNECT", 1)[1][:200]


def test_a_report_of_a_trace_holds_no_nan(tmp_path: Path) -> None:
    res = simulate(BenchOptions(scenario=load("paper-tracking", duration_s=1.0), out_dir=tmp_path))
    assert main(["report", str(res.trace_path), "--out", str(tmp_path / "r"), "--quiet"]) in (0, 1)
    json.loads((tmp_path / "r" / "metrics.json").read_text(), parse_constant=_no_constant)
    assert read(res.trace_path)


def _no_constant(name: str) -> float:
    raise AssertionError(f"metrics.json holds {name}")
