"""The tools users already have work on the bench: python-can's logger and player, cantools.

Every tool runs as its own process, exactly as a user types it
(``python -m can.logger``, ``python -m can.player``, ``python -m cantools``),
against node processes on a ``pneubench bus-server`` (python-can-remote on
127.0.0.1), or against a trace written by the in-process bench.  Nothing
here waits on time: each step waits for an event (a ``ready`` line, a
process's exit, a line on a terminal), bounded by a generous timeout that
only a hang reaches.

``cantools monitor`` is a curses program; it is driven on a pseudo-terminal
(``os.openpty``): it shows the decoded frames of the live bus, and quits on
``q``.  By hand, the same check is::

    pneubench bus-server --port 54701 &
    pneubench plant -i remote -c ws://127.0.0.1:54701/ &
    pneubench firmware -i remote -c ws://127.0.0.1:54701/ &
    python -m cantools monitor -i remote -c ws://127.0.0.1:54701/ dbc/pneubench.dbc

and should show PLANT_FEEDBACK, VALVE_COMMAND and CONTROLLER_STATUS decoded,
their values changing, until "q" quits (the test checks the first frames'
names and signal names and the exit on "q"; not the updating).

python-can 4.6's ``can.logger`` closes its file only on SIGINT (Ctrl-C,
KeyboardInterrupt); it has no SIGTERM handler, so SIGTERM kills it before
the writer is closed.  The tests stop it with SIGINT, and one test pins the
SIGTERM behaviour down so that docs/processes.md's advice stays true.  A background
job of a non-interactive shell inherits SIGINT ignored (``can.logger ... &`` in
a script then cannot be stopped cleanly at all); ``set -m`` in the script, or
``tests/helpers/procutil.py``'s reset of SIGINT in the child, avoids that.
"""

from __future__ import annotations

import json
import re
import signal
import subprocess
from pathlib import Path

import can
import pytest

import dbc
from firmware_model import e2e
from host.analysis.trace import Record, read
from tests.helpers.procutil import HANG_S, ROOT, Procs, cli, module
from tests.helpers.verdicts import status_of

pytestmark = [pytest.mark.processes]

DBC_FILE = str(dbc.DBC_PATH)
CYCLIC_IDS = dbc.PERIODIC_IDS
"""The frames of every 10 ms period (the control frames and EXPERIMENT)."""
INFO_FRAMES = 7
"""EXPERIMENT_INFO frames at tick 0 of a 1 s run: hash, name chunks, sensor, valve, length."""
HOLD_M = 0.05
SCENARIO = f"""\
name = "interop-hold"
description = "Hold {HOLD_M} m for one second: a short closed loop for the tool tests."
controller = "pid"
duration_s = 1.0
payload = [[0.0, 10.0]]

[[reference]]
hold = {HOLD_M}
for_s = 1.0

[plant]
orientation = "vertical"
"""
EPOCH_LEAD_S = 0.5
"""Scenario time 0 this far after every node is up (the firmware READY by then)."""


def _e2e_ids() -> dict[int, str]:
    """Frame id -> name of every message the DBC protects with E2E (attribute E2EDataId)."""
    out = {}
    for msg in dbc.load().messages:
        attr = msg.dbc.attributes.get("E2EDataId") if msg.dbc else None
        if attr is not None and attr.value:
            assert attr.value == msg.frame_id  # the CRC below is computed with the frame id
            out[msg.frame_id] = msg.name
    return out


def _frames(records: list[Record]) -> list[tuple[int, bytes]]:
    return [(r.can_id, r.data) for r in records]


@pytest.fixture
def procs():
    p = Procs()
    try:
        yield p
    finally:
        p.close()


def _bus_server(procs: Procs) -> str:
    server = procs.start("bus-server", cli("bus-server", "--port", "0"))
    return server.wait_line(lambda ln: ln.startswith("ws://"))


# -- python -m can.logger records the live bench ------------------------------------------


@pytest.fixture(scope="module")
def live_bench(tmp_path_factory):
    """Plant, firmware and host processes run the hold scenario on a bus server while
    ``python -m can.logger`` (BLF) and ``pneubench log`` (candump) record the bus.

    Both recorders are up before the first node starts and are stopped after the
    last node has exited, so each has every frame of the session.
    """
    tmp = tmp_path_factory.mktemp("live")
    scenario = tmp / "hold.toml"
    scenario.write_text(SCENARIO)
    can_logger_trace = tmp / "can_logger.blf"
    bench_log_trace = tmp / "bench_log.log"
    procs = Procs()
    try:
        url = _bus_server(procs)
        bus = ["-i", "remote", "-c", url]
        logger = procs.start("can.logger", module("can.logger", *bus, "-f", str(can_logger_trace)))
        logger.wait_line(lambda ln: ln.startswith("Connected to"))
        bench_log = procs.start("pneubench log", cli("log", str(bench_log_trace), *bus))
        bench_log.wait_ready()
        plant = procs.start("plant", cli("plant", *bus, "--scenario", str(scenario)))
        firmware = procs.start("firmware", cli("firmware", *bus, "--scenario", str(scenario)))
        host = procs.start(
            "host",
            cli("host", *bus, "--scenario", str(scenario), "--wait-start"),
            stdin=subprocess.PIPE,
        )
        plant.wait_ready()
        firmware.wait_ready()
        host.wait_ready()
        host.start_at(EPOCH_LEAD_S)  # scenario time 0 once every node is up
        assert host.wait() == 0, host.describe()  # the host stops at the scenario's end
        assert plant.stop(signal.SIGTERM) == 0, plant.describe()
        assert firmware.stop(signal.SIGTERM) == 0, firmware.describe()
        logger_rc = logger.stop(signal.SIGINT)
        assert bench_log.stop(signal.SIGTERM) == 0, bench_log.describe()
        yield {
            "can_logger_rc": logger_rc,
            "can_logger": logger,
            "can_logger_trace": can_logger_trace,
            "bench_log_trace": bench_log_trace,
            "host": json.loads(host.lines[-1]),
        }
    finally:
        procs.close()


@pytest.mark.slow
def test_can_logger_stops_on_sigint_with_status_0(live_bench):
    assert live_bench["can_logger_rc"] == 0, live_bench["can_logger"].describe()


def test_can_logger_trace_holds_all_four_cyclic_frames(live_bench):
    ids = {r.can_id for r in read(live_bench["can_logger_trace"])}
    missing = [f"0x{i:03X}" for i in CYCLIC_IDS if i not in ids]
    assert not missing, f"cyclic frames missing from can.logger's trace: {missing}"


def test_every_frame_can_logger_recorded_decodes_with_the_dbc_and_passes_e2e(live_bench):
    db = dbc.load()
    protected = _e2e_ids()
    records = read(live_bench["can_logger_trace"])
    assert records
    for r in records:
        msg = db.get_message_by_frame_id(r.can_id)  # KeyError: a frame the DBC does not know
        assert len(r.data) == msg.length, (msg.name, r.data.hex())
        signals = msg.decode(r.data, decode_choices=False)
        mux = {s.name for s in msg.signals if s.is_multiplexer}
        expected = {
            s.name
            for s in msg.signals
            if not s.multiplexer_ids or any(signals.get(m) in s.multiplexer_ids for m in mux)
        }
        assert set(signals) == expected
        if r.can_id in protected:
            assert e2e.check(r.can_id, r.data), f"{msg.name} {r.data.hex()}: E2E CRC wrong"


def test_alive_counters_in_can_logger_trace_step_by_one_so_no_frame_was_lost(live_bench):
    protected = _e2e_ids()
    last: dict[int, int] = {}
    for r in read(live_bench["can_logger_trace"]):
        if r.can_id not in protected:
            continue
        counter = r.data[1] & 0x0F
        if r.can_id in last:
            assert counter == (last[r.can_id] + 1) % 16, (
                f"{protected[r.can_id]}: alive counter {last[r.can_id]} then {counter}"
            )
        last[r.can_id] = counter


def test_can_logger_has_every_setpoint_the_host_sent_at_the_scenario_value(live_bench):
    sig = dbc.load().get_message_by_frame_id(dbc.SETPOINT_ID).get_signal_by_name("PositionSetpoint")
    setpoints = [
        dbc.load().decode_message(r.can_id, r.data)["PositionSetpoint"]
        for r in read(live_bench["can_logger_trace"])
        if r.can_id == dbc.SETPOINT_ID
    ]
    sent = live_bench["host"]["setpoints_sent"]
    assert sent > 0
    assert len(setpoints) == sent
    assert all(abs(v - HOLD_M) <= sig.scale for v in setpoints)  # one LSB: 1 um


def test_can_logger_trace_shows_the_firmware_running_the_loop(live_bench):
    states = {
        str(dbc.load().decode_message(r.can_id, r.data)["NodeState"])
        for r in read(live_bench["can_logger_trace"])
        if r.can_id == dbc.CONTROLLER_STATUS_ID
    }
    assert "RUN" in states, states


def test_can_logger_and_pneubench_log_record_the_same_frames_in_each_senders_order(live_bench):
    """Both recorders hold every frame, and each node's frames in the order it sent them.

    The order *between* nodes is not the bus server's to keep: python-can's
    ``virtual`` backend copies a frame into each client's queue in a loop without a
    lock, so two senders' frames sent within microseconds of each other can reach
    two clients interleaved differently (seen once in CI: one adjacent pair swapped).
    Each frame id has one sender here, so its sequence is the sender's order.
    """
    theirs = _frames(read(live_bench["can_logger_trace"]))
    ours = _frames(read(live_bench["bench_log_trace"]))
    assert len(theirs) == len(ours)
    assert sorted(theirs) == sorted(ours)
    for can_id in sorted({i for i, _ in theirs}):
        assert [d for i, d in theirs if i == can_id] == [d for i, d in ours if i == can_id], (
            f"0x{can_id:03X}: the two recorders hold its frames in different orders"
        )


@pytest.mark.slow
def test_can_logger_killed_by_sigterm_does_not_close_its_file(procs, tmp_path):
    """python-can 4.6 behaviour docs/processes.md's recipe depends on: stop can.logger with SIGINT.

    SIGTERM ends it by the signal's default action (exit status -15: no handler ran,
    no ``finally``), so its BLF writer never wrote even the file header.  (A
    candump ``.log`` loses its unflushed tail the same way.)
    """
    url = _bus_server(procs)
    trace = tmp_path / "killed.blf"
    logger = procs.start(
        "can.logger", module("can.logger", "-i", "remote", "-c", url, "-f", str(trace))
    )
    logger.wait_line(lambda ln: ln.startswith("Connected to"))
    with can.Bus(interface="remote", channel=url) as bus:
        for k in range(20):
            bus.send(can.Message(arbitration_id=0x123, data=[k], is_extended_id=False))
    assert logger.stop(signal.SIGTERM) == -signal.SIGTERM
    # not even the header (or, when the signal beat the logger's writer, no file at all)
    assert not trace.exists() or trace.stat().st_size < can.io.blf.FILE_HEADER_STRUCT.size


# -- cantools decode reads the bench's candump trace --------------------------------------


@pytest.fixture(scope="module")
def lockstep_trace(tmp_path_factory) -> Path:
    """A candump-format trace of the in-process lock-step bench (1 s: 100 periods' frames)."""
    out = tmp_path_factory.mktemp("lockstep")
    proc = subprocess.run(
        cli(
            "run",
            "--out",
            str(out),
            "--trace",
            "trace.log",
            "--duration",
            "1",
            "--no-plots",
            "--quiet",
        ),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=HANG_S,
    )
    assert proc.returncode == status_of(out / "metrics.json"), proc.stderr
    return out / "trace.log"


def _cantools_decode(trace: Path, *options: str) -> str:
    with open(trace, "rb") as stdin:
        proc = subprocess.run(
            module("cantools", "decode", *options, DBC_FILE),
            stdin=stdin,
            cwd=ROOT,
            capture_output=True,
            timeout=HANG_S,
        )
    assert proc.returncode == 0, proc.stderr.decode(errors="replace")
    return proc.stdout.decode()


DECODED_LINE = re.compile(
    r"^(?P<frame>\(\S+\) \S+ (?P<id>[0-9A-F]{3})#(?P<data>[0-9A-F]*)"
    r"(?: [RT])?) :: (?P<name>\w+)\((?P<signals>.*)\)$"
)


@pytest.mark.slow
def test_cantools_decode_names_every_frame_and_signal_as_the_bench_decodes_them(lockstep_trace):
    """Single-line output: one decoded line per frame, the same values as the bench's codec."""
    db = dbc.load()
    frame_lines = lockstep_trace.read_text().splitlines()
    out = _cantools_decode(lockstep_trace, "--single-line").splitlines()
    assert len(out) == len(frame_lines) == 100 * len(CYCLIC_IDS) + INFO_FRAMES
    seen = set()
    for frame_line, line in zip(frame_lines, out, strict=True):
        m = DECODED_LINE.match(line)
        assert m, f"not a decoded frame: {line!r}"
        assert frame_line.startswith(m["frame"])
        msg = db.get_message_by_frame_id(int(m["id"], 16))
        assert m["name"] == msg.name
        shown = dict(item.split(": ", 1) for item in m["signals"].split(", "))
        expected = msg.decode(bytes.fromhex(m["data"]))
        present = [s for s in msg.signals if s.name in expected]  # multiplexed: this item's
        assert list(shown) == [s.name for s in present]
        for s in present:
            text = shown[s.name]
            value = expected[s.name]
            if s.choices and not isinstance(value, (int, float)):
                assert text == str(value), (msg.name, s.name)
            else:
                number = text.removesuffix(f" {s.unit}") if s.unit else text
                assert float(number) == float(value), (msg.name, s.name, text)
        seen.add(msg.frame_id)
    assert seen == set(CYCLIC_IDS) | {dbc.EXPERIMENT_INFO_ID}


@pytest.mark.slow
def test_cantools_decode_default_output_shows_each_frame_as_a_signal_block(lockstep_trace):
    frames = read(lockstep_trace)
    text = _cantools_decode(lockstep_trace)
    db = dbc.load()
    for cid in CYCLIC_IDS:
        msg = db.get_message_by_frame_id(cid)
        n = sum(1 for r in frames if r.can_id == cid)
        assert text.count(f"\n{msg.name}(\n") == n
        for s in msg.signals:
            assert len(re.findall(rf"^    {s.name}: ", text, re.M)) >= n, (msg.name, s.name)
    assert "RodPosition:" in text


# -- python -m can.player replays a trace into the bus -------------------------------------


@pytest.mark.slow
def test_can_player_replays_a_bench_trace_frame_for_frame(procs, tmp_path, lockstep_trace):
    """Replayed with its own timing (the player's default) into a bus ``pneubench log``
    records: the same identifiers and data, in the same order."""
    url = _bus_server(procs)
    bus = ["-i", "remote", "-c", url]
    replayed = tmp_path / "replayed.blf"
    recorder = procs.start("pneubench log", cli("log", str(replayed), *bus))
    recorder.wait_ready()
    player = procs.start("can.player", module("can.player", *bus, str(lockstep_trace)))
    assert player.wait() == 0, player.describe()
    assert recorder.stop(signal.SIGTERM) == 0, recorder.describe()
    original = _frames(read(lockstep_trace))
    assert _frames(read(replayed)) == original


# -- cantools monitor shows the live bus ---------------------------------------------------


@pytest.mark.slow
def test_cantools_monitor_shows_the_live_bench_frames_decoded_and_quits_on_q(procs):
    url = _bus_server(procs)
    bus = ["-i", "remote", "-c", url]
    plant = procs.start("plant", cli("plant", *bus))
    firmware = procs.start("firmware", cli("firmware", *bus))
    plant.wait_ready()
    firmware.wait_ready()
    monitor = procs.start_pty("cantools monitor", module("cantools", "monitor", *bus, DBC_FILE))
    db = dbc.load()
    wanted = [dbc.PLANT_FEEDBACK_ID, dbc.VALVE_COMMAND_ID, dbc.CONTROLLER_STATUS_ID]
    words = [
        w.encode()
        for cid in wanted
        for w in (
            db.get_message_by_frame_id(cid).name + "(",
            *(s.name + ":" for s in db.get_message_by_frame_id(cid).signals),
        )
    ]
    monitor.wait_screen(lambda screen: all(w in screen for w in words))
    monitor.type(b"q")
    assert monitor.wait() == 0
