"""The live view in a process of its own: what it cannot take is dropped for the page only,
and a view that dies, or a bench that dies, leaves the other's work whole and no orphan.

- the data channel full (a view that does not read): the bench's sends never block, what
  did not go is counted, the run is whole, and the page says what it lost;
- the view's process killed mid-run (``run --live``): the run goes on to its end, its
  results whole, and the command exits with the run's status;
- the bench's process killed (``live``): the view's process ends too;
- a port already taken: one line naming it, before anything says it serves.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import signal
import socket
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest

import dbc
from host.analysis.trace import Record, read
from host.analysis.verdict import Verdict, exit_status
from host.live.forward import BenchLink
from host.live.page import state_html
from host.live.session import LiveBench, RunRequest
from host.live.view import ViewBench, ViewConfig
from host.live.wire import (
    BATCH,
    DataSender,
    channel_pair,
    pack_records,
    receive,
    unpack_records,
)
from tests.helpers.procutil import Procs, cli
from tests.helpers.schema import validate

HANG_S = 120.0
"""Bounds every wait (only a hung bench or view reaches it)."""
SMALL_BUFFER = 16_384
"""A data channel that a run fills within a second of frames (the default holds minutes)."""


def wait_for(what: Callable[[], object], timeout: float = HANG_S) -> object:
    deadline = time.monotonic() + timeout
    while not (got := what()):
        if time.monotonic() > deadline:
            raise AssertionError(f"not within {timeout:g} s")
        time.sleep(0.05)
    return got


def descendants(pid: int) -> set[int]:
    """Every process below ``pid`` now (from /proc's children lists)."""
    found: set[int] = set()
    todo = [pid]
    while todo:
        p = todo.pop()
        try:
            tasks = os.listdir(f"/proc/{p}/task")
        except OSError:
            continue
        for t in tasks:
            try:
                with open(f"/proc/{p}/task/{t}/children") as f:
                    kids = {int(x) for x in f.read().split()}
            except OSError:
                continue
            todo += list(kids - found)
            found |= kids
    return found


def gone(pid: int) -> bool:
    """No such process, or a zombie (it has exited; only its reaping is left)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] == "Z"
    except OSError:
        return True


def view_pid(cli_pid: int) -> int:
    """The live view's process among ``cli_pid``'s children (multiprocessing's spawn)."""

    def find() -> int | None:
        for pid in descendants(cli_pid):
            try:
                cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
            except OSError:
                continue
            if b"spawn_main" in cmdline:
                return pid
        return None

    return int(wait_for(find))  # type: ignore[arg-type]


def test_records_go_as_packed_bytes_and_come_back_equal() -> None:
    records = [Record(1.5 + i * 0.001, 0x100 + i % 3, bytes(range(i % 9))) for i in range(50)]
    packed = pack_records(records)
    assert all(isinstance(part, bytes) for part in packed)
    assert unpack_records(packed) == records
    assert unpack_records(pack_records([])) == []


def test_a_sender_whose_reader_never_reads_drops_and_counts_and_never_blocks() -> None:
    mine, theirs = channel_pair()
    sender = DataSender(mine, buffer=SMALL_BUFFER)
    results: list[bool] = []
    message = (BATCH, 1, pack_records([Record(0.0, 0x100, bytes(8))] * 400))

    def send_many() -> None:
        results.extend(sender.send(message, frames=400) for _ in range(200))

    sending = threading.Thread(target=send_many)
    sending.start()
    sending.join(HANG_S)  # a blocked send would hang here: the join only bounds it
    try:
        assert not sending.is_alive(), "a send blocked on a reader that does not read"
        assert results[0] and not all(results)  # the first fitted; then the channel was full
        assert sender.dropped_batches == results.count(False) > 0
        assert sender.dropped_frames == 400 * sender.dropped_batches
        assert sender.sent_frames + sender.dropped_frames == 400 * 200
    finally:
        mine.close()
        theirs.close()


def test_a_message_too_big_for_the_channel_is_dropped_and_the_channel_goes_on() -> None:
    """A batch is cut to fit the buffer; a state too big for it (a long run's metrics) is
    dropped, counted, and the next message goes (the view is not taken for gone)."""
    mine, theirs = channel_pair()
    sender = DataSender(mine, buffer=SMALL_BUFFER)
    try:
        assert sender.max_message * 4 <= mine.getsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF)
        assert not sender.send_bytes(bytes(8 * SMALL_BUFFER))
        assert sender.dropped_states == 1 and not sender.peer_gone
        assert sender.send((BATCH, 1, pack_records([Record(0.0, 0x100, bytes(8))])), frames=1)
        assert receive(theirs, HANG_S) == (BATCH, 1, pack_records([Record(0.0, 0x100, bytes(8))]))
    finally:
        mine.close()
        theirs.close()


@pytest.mark.slow
def test_a_full_channel_drops_for_the_page_only_and_the_page_says_so(tmp_path: Path) -> None:
    """A view that reads nothing while a run goes as fast as it can: the run ends (the bench
    was never held), its trace has every tick, every frame was either sent or counted as
    dropped, and the page, once the view reads again, says what it lost."""
    bench = LiveBench(tmp_path, remote=True)
    bench_end, view_end = channel_pair()
    ctx = multiprocessing.get_context("spawn")
    commands, view_commands = ctx.Pipe()
    link = BenchLink(bench, bench_end, commands, send_buffer=SMALL_BUFFER)
    view: ViewBench | None = None
    try:
        req = RunRequest(scenario="paper-tracking", speed="max", duration_s=10.0)
        run = bench.start(req)
        assert bench.wait(HANG_S), "the run (or its forwarding) was held by a view not reading"
        assert run.state == "finished" and run.result is not None
        sender = link.sender
        assert sender.dropped_frames > 0
        assert sender.sent_frames + sender.dropped_frames == len(run.bench.recorder.records)
        m = run.result.metrics
        assert m["interrupted"] is False
        frames = read(Path(run.out_dir) / "trace.blf")
        ticks = round(m["sim_time_s"] / dbc.PERIOD_S)
        assert ticks == 1000 == sum(1 for r in frames if r.can_id == dbc.SETPOINT_ID)

        view = ViewBench(view_end, view_commands, ViewConfig(0, None, req, (), 1, os.getpid()))
        frames, batches = sender.dropped_frames, sender.dropped_batches
        snap = wait_for(lambda: (s := view.snapshot()).dropped.get("frames") == frames and s)
        shown = state_html(snap)  # type: ignore[arg-type]
        assert f"{frames} frames ({batches} batches) dropped for the page" in shown
        assert "the run&#x27;s trace and results are whole" in shown
        assert snap.metrics is not None  # type: ignore[attr-defined]
        assert snap.metrics["verdict"] == m["verdict"]  # type: ignore[attr-defined]
    finally:
        if view is not None:
            view.close()
        bench.close()
        link.close()
        view_end.close()


@pytest.mark.slow
def test_the_view_killed_mid_run_leaves_the_run_whole_and_no_orphan(tmp_path: Path) -> None:
    out = tmp_path / "run"
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as udp:
        udp.bind(("127.0.0.1", 0))
        udp.settimeout(HANG_S)  # bounds a hang only
        procs = Procs()
        try:
            port = str(udp.getsockname()[1])
            argv = ["run", "--live", "--live-port", "0", "--out", str(out), "--quiet",
                    "--speed", "10x", "--duration", "40", "--udp", port]  # fmt: skip
            p = procs.start("run-live", cli(*argv))
            p.wait_line(lambda ln: ln.startswith("live: "), HANG_S)
            udp.recv(65536)  # a decoded tick from the view: the run is running, the view up
            child = view_pid(p.proc.pid)
            below = descendants(p.proc.pid)
            os.kill(child, signal.SIGKILL)
            rc = p.wait(HANG_S)
            err = "\n".join(p.err_lines)
        finally:
            procs.close()
    assert "the view's process ended" in err, err
    m = json.loads((out / "metrics.json").read_text())
    validate(m)
    assert m["interrupted"] is False and m["sim_time_s"] == pytest.approx(40.0)
    frames = read(out / "trace.blf")
    assert sum(1 for r in frames if r.can_id == dbc.SETPOINT_ID) == 4000
    assert rc == exit_status(Verdict.parse(m["verdict"]))
    wait_for(lambda: all(gone(pid) for pid in below))  # nothing it started outlives it


@pytest.mark.slow
def test_the_bench_killed_ends_the_view(tmp_path: Path) -> None:
    procs = Procs()
    try:
        p = procs.start("live", cli("live", "--port", "0", "--out", str(tmp_path / "live")))
        p.wait_line(lambda ln: ln.startswith("live: "), HANG_S)
        child = view_pid(p.proc.pid)
        below = descendants(p.proc.pid)
        p.proc.kill()  # no handler, no cleanup: only the kernel can tell the view
        p.wait(HANG_S)
        wait_for(lambda: gone(child))
        wait_for(lambda: all(gone(pid) for pid in below))
    finally:
        procs.close()


def test_a_port_taken_is_one_line_naming_it_and_nothing_serves(tmp_path: Path) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        procs = Procs()
        try:
            p = procs.start("live", cli("live", "--port", str(port), "--out", str(tmp_path / "l")))
            rc = p.wait(HANG_S)
        finally:
            procs.close()
    errors = [ln for ln in p.err_lines if ln.strip()]
    assert rc == 2 and errors == [
        f"error: port {port} on 127.0.0.1 is taken (another pneubench live?): choose another "
        "with --port, or --port 0 for a free one"
    ], errors
    assert not any(ln.startswith("live: ") for ln in p.lines)
