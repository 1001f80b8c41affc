"""The device under test in its own process or on a bus of its own: stepped exactly in
lock-step, waited for with deadlines, never a hang."""

from __future__ import annotations

import io
import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest

import dbc
from host.analysis.verdict import Verdict
from host.base.errors import BenchError
from host.bench.lockstep import Bench, BenchOptions
from host.bench.nodeproc import ProcessNode, firmware_argv
from host.benchtest.benchfile import loads
from host.benchtest.session import BenchSession
from host.interfaces.faultspec import parse
from host.nodes import NodeLoop
from host.nodes.realtime import GridClock
from host.nodes.stepped import CountingBus, SteppedLoop
from host.scenarios.scenario import load


class _Echo(NodeLoop):
    """Counts what it took; each tick sends one frame of the tick's number."""

    def __init__(self, bus: can.BusABC) -> None:
        super().__init__(bus, GridClock())
        self.seen: list[int] = []
        self.at_tick: list[int] = []

    def on_frame(self, msg: can.Message, t: float) -> None:
        self.seen.append(msg.arbitration_id)

    def on_tick(self, k: int, late_s: float) -> bool:
        self.at_tick.append(len(self.seen))
        self.bus.send(can.Message(arbitration_id=0x500 + k, data=b"", is_extended_id=False))
        return True


def _pair(name: str) -> tuple[can.BusABC, can.BusABC]:
    return (
        can.Bus(interface="virtual", channel=name),
        can.Bus(interface="virtual", channel=name),
    )


def test_a_stepped_node_ticks_on_exactly_the_frames_announced() -> None:
    near, far = _pair("stepped-exact")
    bus = CountingBus(far)
    program = _Echo(bus)
    for i in range(3):
        near.send(can.Message(arbitration_id=0x100 + i, data=b"", is_extended_id=False))
    out = io.StringIO()
    SteppedLoop(program, bus, io.StringIO("tick 0 2\ntick 1 3\nstop\n"), out).run()
    assert out.getvalue() == "done 0 1\ndone 1 2\n"
    assert program.at_tick[0] >= 2 and program.at_tick[1] == 3
    assert [near.recv(1).arbitration_id for _ in range(2)] == [0x500, 0x501]
    near.shutdown()
    far.shutdown()


def test_a_stepped_node_that_waits_for_frames_that_never_come_gives_up() -> None:
    near, far = _pair("stepped-missing")
    bus = CountingBus(far)
    t0 = time.monotonic()
    with pytest.raises(BenchError, match="1 of the 1 frames announced never arrived within 0.2 s"):
        SteppedLoop(_Echo(bus), bus, io.StringIO("tick 0 1\n"), io.StringIO(), deadline_s=0.2).run()
    assert time.monotonic() - t0 < 2.0
    near.shutdown()
    far.shutdown()


def test_a_stepped_node_refuses_a_command_it_does_not_know() -> None:
    near, far = _pair("stepped-bad")
    bus = CountingBus(far)
    with pytest.raises(BenchError, match="not a step command: 'tock 1'"):
        SteppedLoop(_Echo(bus), bus, io.StringIO("tock 1\n"), io.StringIO()).run()
    near.shutdown()
    far.shutdown()


@pytest.mark.slow
@pytest.mark.processes
def test_a_firmware_process_in_lockstep_gives_the_in_process_firmware_s_frames(
    tmp_path: Path,
) -> None:
    sc = load("paper-tracking", duration_s=3.0)
    nvm = tmp_path / "fw.nvm"  # missing: both boot the defaults with NVM_DEFAULTS set

    def frames(device: ProcessNode | None) -> list[tuple[float, int, bytes]]:
        opts = BenchOptions(
            sc, tmp_path, trace_name=None, nvm_path=nvm, device=device, plots=False,
            faults=(parse("bitflip:p=0.05,ids=0x100/0x120,from=1,to=2"),),
        )  # fmt: skip
        with Bench(opts) as bench:
            while not bench.done:
                bench.tick()
            bench.finish()
        return [tuple(r) for r in bench.recorder.records]

    model = frames(None)
    process = frames(ProcessNode("firmware", firmware_argv("python", nvm), tmp_path / "logs"))
    assert len(model) == len(process) > 1000
    assert model == process


def _process_bench(tmp_path: Path, command: list[str], ready_s: float = 1.0) -> BenchSession:
    text = (
        f'[device]\nfirmware = "process"\ncommand = {json.dumps(command)}\n'
        f"ready_timeout_s = {ready_s}\n"
    )
    return BenchSession(loads(text.encode()), tmp_path / "bench")


@pytest.mark.processes
def test_a_program_that_never_says_ready_is_an_error_within_its_deadline(tmp_path: Path) -> None:
    bench = _process_bench(tmp_path, [sys.executable, "-c", "import time; time.sleep(60)"])
    t0 = time.monotonic()
    with pytest.raises(BenchError, match="running but silent before it was ready"):
        bench.open()
    assert time.monotonic() - t0 < 10.0


@pytest.mark.processes
def test_a_program_that_dies_is_an_error_with_its_last_words(tmp_path: Path) -> None:
    code = "import sys; print('no CAN adapter found', file=sys.stderr); sys.exit(3)"
    bench = _process_bench(tmp_path, [sys.executable, "-c", code], ready_s=10.0)
    with pytest.raises(BenchError, match=r"exited \(3\) before it was ready: no CAN adapter"):
        bench.open()


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.slow
@pytest.mark.processes
@pytest.mark.realtime
def test_an_external_device_on_its_own_bus_is_tested_in_real_time(tmp_path: Path) -> None:
    port = _free_port()
    url = f"ws://127.0.0.1:{port}/"
    me = [sys.executable, "-P", "-m", "host"]
    server = subprocess.Popen([*me, "bus-server", "--port", str(port)], stdout=subprocess.PIPE)
    firmware = None
    try:
        assert server.stdout is not None and server.stdout.readline().strip() == url.encode()
        firmware = subprocess.Popen(
            [*me, "firmware", "-i", "remote", "-c", url, "--nvm", str(tmp_path / "fw.nvm")],
            stdout=subprocess.PIPE,
        )
        assert firmware.stdout is not None
        ready = threading.Event()
        threading.Thread(target=lambda: (firmware.stdout.readline(), ready.set())).start()
        assert ready.wait(60), "the firmware did not start"
        text = (
            '[device]\nfirmware = "external"\n[clock]\nmode = "realtime"\n'
            f'[bus]\ninterface = "remote"\nchannel = "{url}"\n'
        )
        faults = (parse("silent:node=plant,from=1.5,to=2.0"),)
        with BenchSession(loads(text.encode()), tmp_path / "bench", faults=faults) as bench:
            bench.drive(setpoint=0.1, enable=True)
            bench.run_until("NodeState", "==", "RUN", within=1.0)
            bench.run_to(1.5)
            check = bench.expect("NodeState", "==", "SAFE", within=0.05)
        # the device answered (or the bench said why it could not judge); never a FAIL
        assert check.verdict in (Verdict.PASS, Verdict.INCONCLUSIVE), check.detail
        assert any(r.can_id == dbc.CONTROLLER_STATUS_ID for r in bench.records)
    finally:
        for proc in (firmware, server):
            if proc is not None:
                proc.terminate()
                proc.wait(10)


@pytest.mark.slow
@pytest.mark.processes
def test_a_plant_process_in_lockstep_gives_the_in_process_plant_s_frames(tmp_path: Path) -> None:
    faults = (parse("silent:node=plant,from=0.5,to=0.6"),)

    def frames(plant: str) -> list[tuple[float, int, bytes]]:
        text = f'name = "plant"\n[device]\nfirmware = "model"\n[plant]\nrun = "{plant}"\n'
        with BenchSession(loads(text.encode()), tmp_path / plant, faults=faults) as bench:
            bench.start()
            bench.run(1.0)
            bench.drive(payload=15.0)
            bench.run(0.5)
        return [tuple(r) for r in bench.records]

    here, there = frames("bench"), frames("process")
    assert len(here) > 700
    assert here == there
