"""Loggers killed mid-traffic: what a SIGKILLed (or SIGTERMed) ``pneubench log`` trace keeps.

:func:`logger_kills` starts one ``pneubench log`` per trace file on a
python-can-remote bus, sends numbered frames at a steady rate (the bench's
own traffic is about 400 frames/s), signals each logger at its own time,
and reads every trace back: whether python-can's reader takes it whole,
and how many of the frames sent before the signal it lacks (the loss).
A reference receiver on its own connection counts what the bus server had
delivered by each signal: frames still on their way through the server
(its relay lags on a loaded machine) are told apart from frames the
logger had and lost (``lost_held``).
``tests/host/nodes/test_logger_kill.py`` holds docs/processes.md's bounds to it;
``benchmarks/logger_kill.py`` measures them per format, many times.
"""

from __future__ import annotations

import os
import signal
import struct
import subprocess
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import can

from host.base.errors import BenchError
from host.bench.processes import self_command

SEQ_ID = 0x2A0
"""Identifier of the numbered frames (not one of the DBC's)."""
SEQ = struct.Struct(">I")
READY_TIMEOUT_S = 30.0
TAIL_S = 0.2
"""Traffic keeps flowing this long after the last signal (as a live bus does)."""


@dataclass
class Kill:
    """One logger and when it gets which signal (seconds after the traffic starts)."""

    trace: Path
    at_s: float
    signum: int = signal.SIGKILL
    flush_s: float | None = None
    """``--flush-interval`` of the logger (None: its default)."""


def _start_logger(url: str, kill: Kill) -> subprocess.Popen[bytes]:
    argv = self_command("log", str(kill.trace), "-i", "remote", "-c", url)
    if kill.flush_s is not None:
        argv += ["--flush-interval", f"{kill.flush_s:g}"]
    env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    proc = subprocess.Popen(
        argv, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=env, start_new_session=True
    )
    assert proc.stdout is not None
    ready = threading.Event()

    def wait_ready() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            if line.strip() == b"ready":
                ready.set()
                break

    threading.Thread(target=wait_ready, daemon=True).start()
    if not ready.wait(READY_TIMEOUT_S):
        proc.kill()
        raise BenchError(f"pneubench log {kill.trace} did not start")
    return proc


class _Reference:
    """A bare receiver thread on its own connection: how many numbered frames have arrived,
    and the longest the relay delivered none of them (``gap_s``, once they flow)."""

    def __init__(self, url: str) -> None:
        self.bus = can.Bus(interface="remote", channel=url)
        self.seen = 0  # frames 0..seen-1 arrived (the relay keeps their order)
        self.gap_s = 0.0
        self._last: float | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name="reference")
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(timeout=0.05)
            if msg is not None and msg.arbitration_id == SEQ_ID and len(msg.data) == SEQ.size:
                self.seen = SEQ.unpack(bytes(msg.data))[0] + 1
                now = time.monotonic()
                if self._last is not None:
                    self.gap_s = max(self.gap_s, now - self._last)
                self._last = now

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()
        self.bus.shutdown()


def read_sequence(trace: Path) -> tuple[set[int], str | None]:
    """The sequence numbers in a trace, and python-can's error if its reader fails on it."""
    seqs: set[int] = set()
    try:
        with can.LogReader(trace) as reader:
            for msg in reader:
                if msg.arbitration_id == SEQ_ID and len(msg.data) == SEQ.size:
                    seqs.add(SEQ.unpack(bytes(msg.data))[0])
    except Exception as exc:  # python-can's readers raise many kinds on a cut file
        return seqs, f"{type(exc).__name__}: {exc}"
    return seqs, None


def logger_kills(
    url: str, kills: list[Kill], *, rate_fps: float = 400.0
) -> list[dict[str, float | str | None]]:
    """Run the loggers, signal each at its time, and report what each trace kept.

    Each result: the trace's suffix, the signal, the frames sent before it,
    how many of those the trace lacks (``lost``, and as time at the rate),
    whether the trace read whole (``readable``, ``error``), and the longest the
    relay delivered nothing to the reference receiver (``relay_gap_ms``: a
    stalled relay, on a busy machine, is a reason for a loss the logger is not).
    """
    procs = [_start_logger(url, k) for k in kills]
    bus = can.Bus(interface="remote", channel=url)
    reference = _Reference(url)
    seen_at_signal: list[int] = [0] * len(kills)
    sent_at_signal: list[int | None] = [None] * len(kills)
    order = sorted(range(len(kills)), key=lambda i: kills[i].at_s)
    try:
        period = 1.0 / rate_fps
        t0 = time.monotonic()
        end = max(k.at_s for k in kills) + TAIL_S
        seq = 0
        pending = list(order)
        while True:
            now = time.monotonic() - t0
            while pending and now >= kills[pending[0]].at_s:
                i = pending.pop(0)
                sent_at_signal[i] = seq  # frames 0..seq-1 were sent before the signal
                seen_at_signal[i] = reference.seen
                procs[i].send_signal(kills[i].signum)
            if now >= end:
                break
            due = seq * period
            if due > now:
                time.sleep(min(due - now, 0.005))
                continue
            bus.send(can.Message(arbitration_id=SEQ_ID, data=SEQ.pack(seq), is_extended_id=False))
            seq += 1
    finally:
        bus.shutdown()
        reference.stop()
        for proc in procs:
            try:
                proc.wait(timeout=60.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    results = []
    for kill, sent, seen in zip(kills, sent_at_signal, seen_at_signal, strict=True):
        assert sent is not None
        seqs, error = read_sequence(kill.trace)
        lost = sum(1 for s in range(sent) if s not in seqs)
        held = sum(1 for s in range(min(seen, sent)) if s not in seqs)
        results.append(
            {
                "format": kill.trace.suffix,
                "signal": signal.Signals(kill.signum).name,
                "flush_s": kill.flush_s,
                "at_s": round(kill.at_s, 3),
                "sent_before": sent,
                "lost": lost,
                "lost_ms": round(lost / rate_fps * 1e3, 1),
                "in_flight": sent - min(seen, sent),
                "lost_held": held,
                "lost_held_ms": round(held / rate_fps * 1e3, 1),
                "readable": error is None,
                "error": error,
                "relay_gap_ms": round(reference.gap_s * 1e3, 1),
            }
        )
    return results
