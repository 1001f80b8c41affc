"""The logger's receive queue: deep enough for a stall, and what it dropped counted and said.

Found in CI's socketcan tier (a VM on a loaded machine): candump, with a 1 MiB queue,
recorded 32 ticks of frames that ``run --processes``'s logger did not, and the run
reported them as "32 VALVE_COMMAND frame(s) missing (alive counter)" on the bus.  The
logger's socket had Linux's default queue (212992 bytes, 278 frames on vcan: 2.2 s of a
``--time-scale 4`` run); the kernel dropped what arrived while it was full, and nobody
counted.  The peers interface's UDP socket here has the same kernel queue and the same
drop counter as a SocketCAN socket (tests/host/interfaces/test_socketcan.py holds it on vcan0).
"""

from __future__ import annotations

import signal
import socket
import time
from pathlib import Path

import can
import pytest

from host.analysis.expect import bench_misses
from host.analysis.trace import read
from host.interfaces.canbus import RECORDER_QUEUE_BYTES, deepen_receive_queue, receive_queue
from host.interfaces.peers import PeersBus
from host.nodes.log import LogProgram
from tests.helpers.procutil import Procs, cli

SMALL_QUEUE = 64 << 10
"""A queue of a few dozen frames, so a test fills it quickly."""


def _rmem_max() -> int:
    return int(Path("/proc/sys/net/core/rmem_max").read_text())


def _frames(bus: can.BusABC, n: int) -> None:
    for i in range(n):
        bus.send(
            can.Message(arbitration_id=0x100, data=i.to_bytes(4, "little"), is_extended_id=False)
        )


@pytest.fixture
def pair(tmp_path: Path):
    channel = str(tmp_path / "bench")
    tx, rx = PeersBus(channel), PeersBus(channel)
    try:
        yield tx, rx
    finally:
        tx.shutdown()
        rx.shutdown()


def test_a_full_receive_queue_drops_are_counted_to_the_frame(pair) -> None:
    tx, rx = pair
    rx.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, SMALL_QUEUE)
    assert receive_queue(rx) == {"bytes": 2 * SMALL_QUEUE, "dropped": 0}
    _frames(tx, 2000)  # nobody reads meanwhile: a process not scheduled
    got = 0
    while rx.recv(timeout=0.2) is not None:
        got += 1
    dropped = receive_queue(rx)["dropped"]
    assert 0 < got < 2000 and got + dropped == 2000


def test_a_bus_without_a_kernel_socket_says_nothing() -> None:
    with can.Bus(interface="virtual", channel="queue-test") as bus:
        assert receive_queue(bus) is None
        assert deepen_receive_queue(bus, RECORDER_QUEUE_BYTES) is None


def test_a_stream_connection_says_nothing_its_drops_are_resent() -> None:
    """python-can-remote's bus holds its TCP socket as ``socket``: TCP counts in ``sk_drops``
    the segments it drops and has sent again (found: 1 'dropped' frame each for the logger,
    the plant and the host of a real-time run through the bus server that lost nothing)."""

    class _Remote:
        def __init__(self, sock: socket.socket) -> None:
            self.socket = sock

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as tcp:
        assert receive_queue(_Remote(tcp)) is None
        assert deepen_receive_queue(_Remote(tcp), RECORDER_QUEUE_BYTES) is None


def test_the_logger_asks_a_deep_queue_and_its_figures_count_what_the_kernel_dropped(
    pair, tmp_path: Path
) -> None:
    tx, rx = pair
    log = LogProgram(rx, tmp_path / "t.blf", end_t=time.time() + 1.0)
    # root (CAP_NET_ADMIN) gets the queue asked; anyone else the kernel's cap
    assert log.stats()["receive_queue"]["bytes"] >= 2 * min(RECORDER_QUEUE_BYTES, _rmem_max())
    rx.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, SMALL_QUEUE)  # a default's worth
    _frames(tx, 2000)  # before the logger runs: it was not scheduled
    final = log.run()
    queue = final["receive_queue"]
    assert queue["dropped"] > 0 and final["frames"] + queue["dropped"] == 2000
    assert log.dropped() == queue["dropped"]
    assert len(read(tmp_path / "t.blf")) == final["frames"]


def test_a_run_whose_logger_dropped_frames_is_the_benchs_miss_and_says_the_trace_is_incomplete():
    m = {
        "clock": "realtime",
        "processes": True,
        "timing": {},
        "nodes": {"log": {"receive_queue": {"bytes": 425984, "dropped": 147}}},
    }
    bench, firmware = bench_misses(m)
    assert firmware == []
    assert bench == [
        "147 frame(s) dropped by the log process's full receive queue (the trace is incomplete)"
    ]
    m["nodes"] = {"log": {"receive_queue": {"bytes": 425984, "dropped": 0}}, "plant": {}}
    assert bench_misses(m) == ([], [])


@pytest.mark.processes
def test_pneubench_log_exits_inconclusive_with_one_line_when_the_kernel_dropped_frames(
    tmp_path: Path,
) -> None:
    channel = str(tmp_path / "bench")
    procs = Procs()
    tx = PeersBus(channel)
    try:
        log = procs.start("log", cli("log", str(tmp_path / "t.log"), "-i", "peers", "-c", channel))
        log.wait_ready()
        queue = 2 * min(RECORDER_QUEUE_BYTES, _rmem_max())
        log.proc.send_signal(signal.SIGSTOP)  # not scheduled: its queue fills and overflows
        _frames(tx, 3 * queue // 256)  # a datagram takes more than 256 bytes of the queue
        log.proc.send_signal(signal.SIGCONT)
        assert log.stop(signal.SIGTERM) == 3, log.describe()
    finally:
        tx.shutdown()
        procs.close()
    (line,) = [ln for ln in log.err_lines if "incomplete" in ln]
    assert "the kernel dropped" in line and "frame(s)" in line


def test_the_in_process_benchs_recorder_has_a_deep_queue_and_its_drops_are_judged(
    tmp_path: Path,
) -> None:
    """``run --clock realtime`` on a bus with kernel sockets: the recorder of the trace asks
    for the deep queue too, and a run whose recorder dropped frames is the bench's miss."""
    from host.bench.lockstep import BenchOptions, simulate
    from host.scenarios.scenario import load

    bus = {"interface": "peers", "channel": str(tmp_path / "bench")}
    sc = load("paper-tracking", duration_s=0.3)
    r = simulate(BenchOptions(sc, tmp_path / "run", bus_kwargs=bus, plots=False))
    queue = r.metrics["nodes"]["host"]["receive_queue"]
    assert queue["bytes"] >= 2 * min(RECORDER_QUEUE_BYTES, _rmem_max()) and queue["dropped"] == 0
    m = {"clock": "realtime", "processes": False, "timing": {"bench": {"overruns": 0}},
         "nodes": {"host": {"receive_queue": {"bytes": 425984, "dropped": 9}}}}  # fmt: skip
    assert bench_misses(m) == (
        ["9 frame(s) dropped by the bench's full receive queue (the trace is incomplete)"],
        [],
    )
