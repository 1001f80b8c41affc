"""The bench tells the truth: each finding of a run that went wrong but looked good, reproduced.

Each test sets up what once gave a good-looking result (a refused change, a
forced SAFE, a dead controller, a store that wrote nothing, a mislabelled
trace) and asserts that every output says what happened.
"""

from __future__ import annotations

import json
import math
import re
import subprocess
from pathlib import Path

import can
import pytest

import dbc
from dbc.codec import codec
from dbc.enums import NodeState
from host.analysis import events, results
from host.analysis.metrics import PERIOD_S, compute, decode
from host.analysis.trace import Record, read
from host.bench.lockstep import BenchOptions, run, simulate
from host.commands.cli import main
from host.scenarios.scenario import load, parse
from tests.helpers.firmware import TickingFirmware
from tests.helpers.frames import frames_of, protected
from tests.helpers.procutil import cli

HANG_S = 120.0

SHORT = """
name = "{name}"
controller = "ilc"
duration_s = {duration}
expect = "clean"
payload = [[0.0, 10.0], [1.0, 12.0]]
[[reference]]
hold = 0.0
for_s = 0.5
[[reference]]
hold = 0.1
for_s = {rest}
[plant]
orientation = "vertical"
"""


def _scenario_file(tmp_path: Path, name: str, duration: float = 3.0, extra: str = "") -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(SHORT.format(name=name, duration=duration, rest=duration - 0.5) + extra)
    return path


# -- 3. a refused gain change is visible everywhere ------------------------------------------


@pytest.mark.slow
def test_a_refused_gain_change_fails_a_clean_run_and_is_told(tmp_path: Path, capsys) -> None:
    path = _scenario_file(
        tmp_path, "refused", extra="[[gain_change]]\nt = 1.0\ngains = { ilc_m0 = 4000.0 }\n"
    )
    out = tmp_path / "run"
    rc = main(["run", "--scenario", str(path), "--out", str(out), "--epoch", "0"])
    captured = capsys.readouterr()
    assert rc == 1  # a scenario is judged clean unless it says otherwise: FAIL, status 1
    assert captured.out.splitlines()[1].startswith("FAIL: clean run: gain changes refused: 1")
    assert "saturation bound" in captured.out  # the firmware's reason, in the summary
    m = json.loads((out / "metrics.json").read_text())
    assert m["verdict"] == "FAIL" and m["clean"] is False
    refused = [e for e in m["events"] if e["kind"] == "gain_change_refused"]
    assert len(refused) == 1 and refused[0]["t_s"] == 1.0
    assert (out / "tracking.png").stat().st_size > 10_000


def test_an_applied_gain_change_is_an_event_too(tmp_path: Path) -> None:
    path = _scenario_file(
        tmp_path, "applied", extra="[[gain_change]]\nt = 1.0\ngains = { ilc_m0 = 50.0 }\n"
    )
    res = run(BenchOptions(scenario=load(str(path)), out_dir=tmp_path, plots=False))
    applied = [e for e in res.metrics["events"] if e["kind"] == "gain_change"]
    assert applied and applied[0]["detail"] == "applied: ilc_m0_q16"
    assert res.metrics["clean"] is True


# -- 4. a dead controller cannot hide behind "max |error| after settling" --------------------


def test_a_step_that_never_settles_shows_its_whole_error() -> None:
    # settled steps, then one the rod never follows (its controller died)
    ref = [0.1] * 200 + [0.15] * 300 + [0.05] * 300
    pos = [0.1] * 200 + [0.15] * 300 + [0.15] * 300
    m = compute(frames_of(ref, pos), decode(frames_of(ref, pos), t0=0.0))
    assert m["tracking_within_2mm"] is False
    assert m["max_abs_error_m"] == pytest.approx(0.1, abs=1e-5)
    assert [s["within_2mm"] for s in m["steps"]] == [True, False]


# -- 5. a forced SAFE is never a pass ----------------------------------------------------------


class SilentFor:
    """A bus that drops this node's frames for ``ticks`` sends from send number ``start``."""

    def __init__(self, bus: can.BusABC, start: int, ticks: int) -> None:
        self._bus = bus
        self._n = 0
        self.start, self.stop = start, start + ticks

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._n += 1
        if not self.start <= self._n < self.stop:
            self._bus.send(msg, timeout)

    def __getattr__(self, name: str):  # noqa: ANN204 - the rest of the bus, as it is
        return getattr(self._bus, name)


def test_a_safe_entry_fails_the_run_though_it_tracks_within_2mm(
    tmp_path: Path, monkeypatch
) -> None:  # noqa: ANN001
    from host.bench import lockstep as bench

    real = bench.BridgeNode

    def silent_plant(bus, plant, **kwargs):  # noqa: ANN001, ANN202 - the plant stalls 50 ms
        return real(SilentFor(bus, start=400, ticks=5), plant, **kwargs)

    monkeypatch.setattr(bench, "BridgeNode", silent_plant)
    sc = load("paper-disturbance", duration_s=6.0)
    res = run(BenchOptions(scenario=sc, out_dir=tmp_path, plots=False))
    m = res.metrics
    kinds = [e["kind"] for e in m["events"]]
    assert "safe_entry" in kinds and "silent" in kinds
    safe = next(e for e in m["events"] if e["kind"] == "safe_entry")
    assert safe["t_s"] == pytest.approx(4.02, abs=0.03) and "fb timeout" in safe["detail"]
    assert m["within_2mm"] is False and m["verdict"] == "FAIL" and m["clean"] is False
    assert any("SAFE entries: 1" in p for p in m["problems"])


def test_events_and_verdict_from_a_trace_alone() -> None:
    st = codec(dbc.CONTROLLER_STATUS_ID)
    records = []
    for k, state in enumerate(
        [NodeState.RUN] * 5 + [NodeState.SAFE] * 5 + [NodeState.READY] * 2 + [NodeState.RUN] * 5
    ):
        records.append(
            Record(
                k * PERIOD_S,
                dbc.CONTROLLER_STATUS_ID,
                st.encode(
                    {
                        "Crc": 0,
                        "AliveCounter": k & 15,
                        "NodeState": int(state),
                        "ActiveController": 0,
                        "FaultFlags": 1 if state == NodeState.SAFE else 0,
                        "TrackingError": 0,
                        "RejectedFrames": 0,
                        "TimeoutCount": 0,
                        "OverrunCount": 0,
                    },
                    strict=False,
                ),
            )
        )
    records = [Record(r.t_s, r.can_id, protected(r.can_id, r.data)) for r in records]
    s = decode(records, t0=0.0)
    found = events.from_trace(s)
    states = [e for e in found if e["kind"] != "silent"]
    assert [(e["t_s"], e["kind"]) for e in states] == [(0.05, "safe_entry"), (0.1, "safe_exit")]
    assert "fb timeout" in states[0]["detail"]
    # a trace of CONTROLLER_STATUS alone: the plant, the host and the firmware's commands
    # were never heard from
    silent = sorted(e["node"] for e in found if e["kind"] == "silent")
    assert silent == ["firmware", "host", "plant"]
    v = events.verdict(states, tracking_within_2mm=True)
    assert v == {
        "clean": False,
        "within_2mm": False,
        "verdict": "fail",
        "problems": ["SAFE entries: 1"],
    }


def test_a_frame_failing_its_e2e_check_is_not_taken_as_data() -> None:
    """A trace's frame whose CRC does not check (a sender's fault, a hostile file) is counted
    and reported, never decoded into the series: its tick has no sample."""
    records = frames_of([0.01] * 20, [0.01] * 20)
    k = 7
    i = next(j for j, r in enumerate(records) if r.can_id == dbc.PLANT_FEEDBACK_ID and
             round(r.t_s / PERIOD_S) == k)  # fmt: skip
    bad = bytearray(records[i].data)
    bad[3] ^= 0x40  # a position bit: the frame now says another position
    records[i] = Record(records[i].t_s, records[i].can_id, bytes(bad))
    s = decode(records, t0=0.0)
    assert math.isnan(s.position_m[k]) and s.position_m[k - 1] == pytest.approx(0.01)
    assert s.corrupt == {dbc.PLANT_FEEDBACK_ID: [k * PERIOD_S]}
    # (the synthetic trace has no CONTROLLER_STATUS: the firmware's status is never heard)
    found = [e for e in events.from_trace(s) if e["kind"] != "silent"]
    assert [(e["t_s"], e["node"], e["kind"]) for e in found] == [
        (k * PERIOD_S, "plant", "frames_corrupt"),
        ((k + 1) * PERIOD_S, "plant", "frames_lost"),  # the gap, seen at the next frame
    ]
    v = events.verdict(found, tracking_within_2mm=True)
    assert v["verdict"] == "fail"
    assert v["problems"] == ["frames failing their E2E check: 1", "frames lost: 1"]


def test_report_of_a_trace_with_a_corrupt_frame_fails_and_says_why(tmp_path: Path, capsys) -> None:  # noqa: ANN001
    from host.analysis.trace import open_record_writer

    res = run(
        BenchOptions(scenario=load("paper-tracking", duration_s=2.0), out_dir=tmp_path / "run",
                     plots=False)
    )  # fmt: skip
    records = read(res.trace_path)
    i = [j for j, r in enumerate(records) if r.can_id == dbc.PLANT_FEEDBACK_ID][100]
    bad = bytearray(records[i].data)
    bad[3] ^= 0x40
    records[i] = Record(records[i].t_s, records[i].can_id, bytes(bad))
    writer = open_record_writer(tmp_path / "bad.blf")
    for r in records:
        writer.write(r)
    writer.stop()
    out_dir = tmp_path / "rep"
    rc = main(["report", str(tmp_path / "bad.blf"), "--out", str(out_dir), "--no-plots"])
    assert rc == 1  # the exit status follows the verdict, as for run
    out = capsys.readouterr().out
    assert out.splitlines()[1].startswith("FAIL: clean run: frames failing their E2E check: 1")
    m = json.loads((out_dir / "metrics.json").read_text())
    assert m["verdict"] == "FAIL" and "frames failing their E2E check: 1" in m["problems"]
    assert [e["node"] for e in m["events"] if e["kind"] == "frames_corrupt"] == ["plant"]


# -- 2. --store without an NVM image is an error, after the verified change --------------------


def test_store_without_nvm_is_an_error_and_the_change_is_still_reported(capsys) -> None:
    with TickingFirmware("virtual", "truth-store") as firmware:
        bus = ["--interface", "virtual", "--channel", "truth-store", "--timeout", "1"]
        rc = main(["gains", "set", "ilc_m0=50", "ilc_m1=50", "--store", *bus])
        out, err = capsys.readouterr()
        assert rc == 2
        assert "ilc_m0: 60 -> 50 V/m (verified)" in out  # the change it made, told
        assert "stored to NVM" not in out
        assert err.startswith("error: the firmware has no NVM image to write")
        assert firmware.cal.active().ilc_m0_q16 == 50 << 16


def test_store_with_nvm_writes_the_image(tmp_path: Path, capsys) -> None:
    from firmware_model import nvm

    path = tmp_path / "fw.nvm"
    with TickingFirmware("virtual", "truth-store-ok") as firmware:
        firmware.adapter.nvm_path = path
        bus = ["--interface", "virtual", "--channel", "truth-store-ok", "--timeout", "1"]
        assert main(["gains", "set", "ilc_m0=50", "ilc_m1=50", "--store", *bus]) == 0
    assert "stored to NVM" in capsys.readouterr().out
    assert nvm.decode(path.read_bytes()).params.ilc_m0_q16 == 50 << 16


# -- 8. every bus-using command says the same line without a bus --------------------------------


@pytest.mark.parametrize(
    "command",
    [
        ["gains", "save", "g.json"],
        ["gains", "get"],
        ["log", "x.blf"],
        ["plant"],
        ["firmware"],
        ["host"],
    ],
)
def test_no_bus_is_the_same_one_line_everywhere(
    command: list[str], tmp_path: Path, monkeypatch, capsys
) -> None:  # noqa: ANN001
    for key in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_CONFIG", "CAN_BITRATE"):
        monkeypatch.delenv(key, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))  # no ~/.canrc
    monkeypatch.chdir(tmp_path)
    assert main(command) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: no CAN bus given: pass -i/-c"), err
    assert len(err.splitlines()) == 1


def test_an_unknown_parameter_is_named_without_stray_quotes(capsys) -> None:
    assert main(["gains", "set", "nosuch=1", "-i", "virtual", "-c", "x"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: unknown parameter 'nosuch' (known: ilc_m0, ")


def test_gains_set_help_lists_every_parameter_with_unit_and_range(capsys) -> None:
    with pytest.raises(SystemExit):
        main(["gains", "set", "--help"])
    out = capsys.readouterr().out
    # the range the firmware accepts (the saturation bound), not the table's 0 .. 20000
    assert re.search(r"^  ilc_m0 +V/m +> 0 \.\. 60 \* +60$", out, re.M) and "example:" in out


@pytest.mark.parametrize(
    "command", ["run", "report", "plant", "firmware", "host", "log", "bus-server", "gains", "a2l"]
)
def test_every_command_has_a_description_and_an_example(command: str, capsys) -> None:
    with pytest.raises(SystemExit):
        main([command, "--help"])
    out = capsys.readouterr().out
    assert "example" in out and f"pneubench {command}" in out.split("example")[-1]


# -- 6, 7. labels, dates, directories, warnings -------------------------------------------------


def test_report_of_a_trace_names_its_scenario_clock_and_paper_table(tmp_path: Path, capsys) -> None:  # noqa: ANN001
    res = run(
        BenchOptions(
            scenario=load("paper-disturbance", duration_s=6.0),
            out_dir=tmp_path / "run",
            plots=False,
        )
    )
    rc = main(["report", str(res.trace_path), "--out", str(tmp_path / "rep"), "--no-plots"])
    out = capsys.readouterr().out
    # judged on the shipped scenario's bands: the 6 s run ended before the later windows
    assert rc == 3 and "INCONCLUSIVE" in out.splitlines()[1], out
    assert out.startswith("paper-disturbance: ILC (lock-step)")
    assert "paper Table 3 (ILC)" in out and "Table 2" not in out
    m = json.loads((tmp_path / "rep" / "metrics.json").read_text())
    assert m["scenario"] == "paper-disturbance" and m["clock"] == "lockstep"
    assert m["experiment"]["name"] == "paper-disturbance"


def test_a_scenario_the_paper_does_not_have_gets_no_paper_column(capsys) -> None:
    from host.analysis.summary import print_summary

    res = run(
        BenchOptions(
            scenario=load("repetitive-cycle", duration_s=8.0),
            out_dir=Path("/tmp/unused"),
            plots=False,
        )
    )
    print_summary(res.metrics)
    out = capsys.readouterr().out
    assert "paper" not in out and "learning curve (2 trials)" in out


def test_the_trace_carries_the_payload_the_plant_was_given(tmp_path: Path) -> None:
    sc = load("paper-disturbance")
    res = run(BenchOptions(scenario=sc, out_dir=tmp_path, plots=False))
    s = decode(read(res.trace_path))
    assert s.payload_kg[0] == 10.0 and s.payload_kg[501] == 15.0 and s.payload_kg[901] == 5.0
    assert len(s.payload_kg) == sc.n_ticks and not any(math.isnan(p) for p in s.payload_kg)


@pytest.mark.slow
def test_cli_lockstep_traces_are_dated_today(tmp_path: Path) -> None:
    r = subprocess.run(
        cli(
            "run",
            "--duration",
            "0.3",
            "--trace",
            "trace.asc",
            "--out",
            str(tmp_path),
            "--quiet",
            "--no-plots",
        ),
        capture_output=True,
        text=True,
        timeout=HANG_S,
    )
    # 0.3 s of paper-tracking ends before its first step: nothing to settle, INCONCLUSIVE
    assert r.returncode == 3, r.stderr
    block = next(
        line
        for line in (tmp_path / "trace.asc").read_text().splitlines()
        if line.startswith("Begin Triggerblock")
    )
    assert "1970" not in block


def test_default_output_directories_differ_per_clock() -> None:
    from host.commands.run import default_run_name

    names = {
        default_run_name("paper-tracking", "ilc", mode)
        for mode in ("lockstep", "realtime", "processes")
    }
    assert names == {
        "paper-tracking-ilc",
        "paper-tracking-ilc-realtime",
        "paper-tracking-ilc-processes",
    }


def test_learning_ilc_without_trials_says_it_learns_nothing(tmp_path: Path, capsys) -> None:
    assert main(
        [
            "run",
            "--controller",
            "learning_ilc",
            "--duration",
            "1",
            "--quiet",
            "--no-plots",
            "--out",
            str(tmp_path),
        ]
    ) in (0, 1)
    assert "learns nothing" in capsys.readouterr().err
    assert "learns nothing" in json.loads((tmp_path / "metrics.json").read_text())["warnings"][0]


@pytest.mark.slow
def test_ctrl_c_of_an_in_process_run_writes_marked_outputs(tmp_path: Path) -> None:
    import signal
    import time

    proc = subprocess.Popen(
        cli(
            "run",
            "--clock",
            "realtime",
            "--duration",
            "30",
            "--out",
            str(tmp_path),
            "--quiet",
            "--no-plots",
        ),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    trace = tmp_path / "trace.blf"
    partial = tmp_path / "trace.partial.blf"  # the trace's name while the run writes it
    deadline = time.monotonic() + HANG_S
    while not partial.exists() and time.monotonic() < deadline:
        time.sleep(0.05)  # waiting for an event (the run has started), not timing anything
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=HANG_S)
    assert proc.returncode == 130, err
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["interrupted"] is True and m["verdict"] == "INCONCLUSIVE"  # it did not finish
    assert any(e["kind"] == "interrupted" for e in m["events"])
    assert read(trace)  # the trace was closed complete, under its own name
    assert not partial.exists()


def test_results_assemble_marks_an_interruption() -> None:
    sc = parse({"name": "x", "reference": [{"hold": 0.1, "for_s": 0.1}]})
    # every node's frames, as a run that was then stopped recorded them
    records = simulate(BenchOptions(scenario=sc, out_dir=Path("unused"), trace_name=None)).records
    m, _ = results.assemble(
        sc, records, clock="lockstep", processes=False, wall_s=1.0, nodes=None, interrupted=True
    )
    assert m["interrupted"] is True and m["clean"] is False and m["verdict"] == "INCONCLUSIVE"


# -- 1. the manual multi-process recipe, with the plant on another experiment -----------------


@pytest.mark.slow
@pytest.mark.processes
def test_a_plant_configured_for_another_scenario_says_so_and_the_run_is_marked(
    tmp_path: Path,
) -> None:
    """The host runs one scenario; the plant was started with another (docs/processes.md's recipe
    with a forgotten --scenario): the plant warns in one line, follows the host's payload,
    flags PLANT_FEEDBACK, and the report of the trace fails the run on it."""
    import signal

    from tests.helpers.procutil import Procs

    host_sc = _scenario_file(tmp_path, "host-side", duration=2.0)
    plant_sc = _scenario_file(tmp_path, "plant-side", duration=2.0)
    trace = tmp_path / "bench.blf"
    procs = Procs()
    try:
        server = procs.start("bus-server", cli("bus-server", "--port", "0"))
        bus = ["-i", "remote", "-c", server.wait_line(lambda ln: ln.startswith("ws://"))]
        log = procs.start("log", cli("log", str(trace), *bus))
        log.wait_ready()
        stats = tmp_path / "plant.json"
        plant = procs.start(
            "plant", cli("plant", *bus, "--scenario", str(plant_sc), "--stats", str(stats))
        )
        firmware = procs.start("firmware", cli("firmware", *bus, "--scenario", str(host_sc)))
        host = procs.start(
            "host",
            cli("host", *bus, "--scenario", str(host_sc), "--wait-start"),
            stdin=subprocess.PIPE,
        )
        plant.wait_ready()
        firmware.wait_ready()
        host.wait_ready()
        host.start_at(0.5)  # scenario time 0 once every node is up
        assert host.wait() == 0, host.describe()
        assert plant.stop(signal.SIGTERM) == 0, plant.describe()
        assert firmware.stop(signal.SIGTERM) == 0, firmware.describe()
        assert log.stop(signal.SIGTERM) == 0, log.describe()
    finally:
        procs.close()
    warnings = [ln for ln in plant.err_lines if ln.startswith("warning:")]
    assert len(warnings) == 1 and "the host runs host-side" in warnings[0]
    plant_stats = json.loads(stats.read_text())
    assert plant_stats["experiment"]["match"] is False
    assert plant_stats["experiment"]["payload_from"] == "EXPERIMENT"
    out = tmp_path / "report"
    r = subprocess.run(
        cli("report", str(trace), "--out", str(out), "--no-plots"),
        capture_output=True,
        text=True,
        timeout=HANG_S,
    )
    assert r.returncode == 1, r.stderr  # the exit status is the verdict's: FAIL
    assert "FAIL" in r.stdout and "nodes configured for another scenario: 1" in r.stdout
    m = json.loads((out / "metrics.json").read_text())
    assert m["scenario"] == "host-side" and m["clean"] is False
    s = decode(read(trace))
    assert s.payload_kg[50] == 10.0 and s.payload_kg[150] == 12.0  # the host's payload profile


def test_a_plant_on_its_own_epoch_follows_the_hosts_latest_payload() -> None:
    """A plant process counts periods from its own epoch, not the host's: when its period
    number is not among the announced ones (it started later, or earlier by more than the
    listener keeps), it takes the host's latest announced payload, not its own profile."""
    from dbc.experiment import ExperimentListener

    listener = ExperimentListener()
    listener.ticks.update({500: 12.0, 501: 12.5})
    assert listener.payload_for(500) == 12.0  # lock-step: the period's own announcement
    assert listener.payload_for(10) == 12.5  # a plant behind the host's numbering
    assert listener.payload_for(900) == 12.5  # ahead of it
    assert ExperimentListener().payload_for(3) is None  # nothing announced yet
