"""Logger under a flood: does ``pneubench log`` record every frame at >= 20,000 frames/s?

One run, every part its own process, on one ``pneubench bus-server``
(python-can-remote, virtual backend, 127.0.0.1):

- ``pneubench log FLOOD.blf`` recording the bus;
- a reference receiver beside it: a bare python-can remote client that only
  counts frames, i.e. the bus's own relay rate to one client, measured in the
  same run, and how far behind the sender its frames arrive (arrival minus
  the server's stamp);
- a flood sender: ``--rate`` frames/s for ``--duration`` s, paced in bursts
  (``--burst`` frames per burst) on absolute ``time.monotonic`` deadlines,
  identifiers 0x200-0x2FF (none of them the DBC's), 8 data bytes: a 4-byte
  big-endian sequence number and its complement.

When the sender has finished, the logger and the receiver get SIGTERM (the
logger drains until the bus is quiet for 0.2 s, then closes its file).  The
trace is read back with ``can.LogReader`` and counted against what was sent:
frames in the file, lost (sequence numbers sent but not in the file),
duplicates, out-of-order sequence numbers, corrupt payloads.  Also: the
sender's achieved rate, the receiver's relay rate and lag, the logger's
rate, and how long after the sender's last frame each receiver caught up.

Goal: zero lost at >= 20,000 frames/s for 60 s.

Usage: python benchmarks/logger.py [--duration 60] [--rate 20000] [--burst 20]
       [--out DIR] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

# the checkout before this folder, whose firmware_c.py would shadow the firmware_c package
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import can  # noqa: E402

from host.base.jsonfile import read_json, write_json  # noqa: E402
from host.bench.processes import self_command  # noqa: E402
from host.nodes.log import DRAIN_MAX_S, DRAIN_QUIET_S  # noqa: E402
from host.nodes.realtime import Percentiles  # noqa: E402

FLOOD_ID_BASE = 0x200
FLOOD_IDS = 0x100
"""Identifiers 0x200..0x2FF, cycling with the sequence number."""
SEQ = struct.Struct(">II")
READY_TIMEOUT_S = 20.0
PROGRESS_EVERY_S = 10.0
RECEIVER_DRAIN_MAX_S = 120.0
"""The reference receiver drains as the logger does (0.2 s quiet) but waits this long at most."""
LAG_SAMPLE_EVERY = 64


def _stop_flag() -> list[int]:
    stop: list[int] = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, frame: stop.append(signum))
    return stop


# -- the reference receiver (its own process) --------------------------------


def receiver(url: str, out: Path) -> None:
    """Count every frame until SIGTERM, then until the bus is quiet 0.2 s; figures to ``out``."""
    stop = _stop_flag()
    bus = can.Bus(interface="remote", channel=url)
    print("ready", flush=True)
    n = 0
    first = last = None
    lag = Percentiles(bin_s=1e-3, range_s=120.0)  # lags of seconds, 1 ms bins
    progress = out.with_name(out.name + ".progress")
    last_progress = time.monotonic()
    t_stop = None
    try:
        while True:
            if stop and t_stop is None:
                t_stop = time.monotonic()
            if t_stop is not None and time.monotonic() - t_stop > RECEIVER_DRAIN_MAX_S:
                break
            msg = bus.recv(timeout=DRAIN_QUIET_S if stop else 0.1)
            if msg is None:
                if stop:
                    break
                continue
            now = time.time()
            n += 1
            if first is None:
                first = now
            last = now
            if n % LAG_SAMPLE_EVERY == 0:
                lag.add(now - msg.timestamp)
                mono = time.monotonic()
                if mono - last_progress >= 1.0:
                    last_progress = mono
                    write_json(progress, {"frames": n})
    finally:
        bus.shutdown()
    write_json(
        out, {"frames": n, "first_arrival": first, "last_arrival": last, "lag_ms": lag.summary()}
    )


# -- the flood sender (its own process) -------------------------------------


def sender(url: str, rate: float, duration_s: float, burst: int, out: Path) -> None:
    """Send ``rate`` frames/s for ``duration_s`` in bursts on absolute deadlines."""
    stop = _stop_flag()
    bus = can.Bus(interface="remote", channel=url)
    total = round(rate * duration_s)
    burst_s = burst / rate
    progress = out.with_name(out.name + ".progress")
    print("ready", flush=True)
    seq = 0
    behind_max = 0.0
    send_errors = 0
    t0_wall = time.time()
    t0 = time.monotonic()
    next_progress = t0 + 1.0
    j = 0
    try:
        while seq < total and not stop:
            deadline = t0 + j * burst_s
            now = time.monotonic()
            if deadline > now:
                time.sleep(deadline - now)
            else:
                behind_max = max(behind_max, now - deadline)
            for _ in range(min(burst, total - seq)):
                msg = can.Message(
                    arbitration_id=FLOOD_ID_BASE + seq % FLOOD_IDS,
                    data=SEQ.pack(seq, seq ^ 0xFFFFFFFF),
                    is_extended_id=False,
                )
                try:
                    bus.send(msg)
                except can.CanError:
                    send_errors += 1
                    continue
                seq += 1
            j += 1
            if now >= next_progress:
                next_progress += 1.0
                write_json(progress, {"sent": seq})
        t_end_wall = time.time()
        t_end = time.monotonic()
    finally:
        bus.shutdown()  # returns once the server has read everything sent before the close
    write_json(
        out,
        {
            "sent": seq,
            "planned": total,
            "send_errors": send_errors,
            "start": t0_wall,
            "end": t_end_wall,
            "closed": time.time(),
            "burst_s": burst_s,
            "rate_fps": round(seq / (t_end - t0), 1) if t_end > t0 else None,
            "behind_max_s": round(behind_max, 4),
            "interrupted": bool(stop),
        },
    )


# -- the trace, counted against what was sent --------------------------------


def count_trace(path: Path, sent: int, start: float, burst: int, burst_s: float) -> dict[str, Any]:
    """Frames in the file; lost, duplicated, out-of-order and corrupt flood frames.

    Also the ingest lag: the server's stamp of a frame minus the moment its
    burst was due (``start + (seq // burst) * burst_s``), i.e. how long sent
    frames queued before the server took them in.
    """
    seen = bytearray(sent)
    ingest = Percentiles(bin_s=1e-3, range_s=120.0)
    frames = flood = other = corrupt = dup = out_of_order = beyond = 0
    prev = -1
    with can.LogReader(path) as reader:
        for msg in reader:
            frames += 1
            cid = msg.arbitration_id
            if not FLOOD_ID_BASE <= cid < FLOOD_ID_BASE + FLOOD_IDS or len(msg.data) != 8:
                other += 1
                continue
            seq, check = SEQ.unpack(bytes(msg.data))
            if check != seq ^ 0xFFFFFFFF or cid != FLOOD_ID_BASE + seq % FLOOD_IDS:
                corrupt += 1
                continue
            flood += 1
            if seq >= sent:
                beyond += 1
                continue
            if seen[seq]:
                dup += 1
            seen[seq] = 1
            if seq < prev:
                out_of_order += 1
            if seq % LAG_SAMPLE_EVERY == 0:
                ingest.add(msg.timestamp - (start + (seq // burst) * burst_s))
            prev = max(prev, seq)
    unique = sum(seen)
    first_missing = seen.find(0) if unique < sent else None
    return {
        "frames_in_file": frames,
        "flood_frames": flood,
        "other_frames": other,
        "corrupt": corrupt,
        "duplicates": dup,
        "out_of_order": out_of_order,
        "seq_beyond_sent": beyond,
        "unique": unique,
        "lost": sent - unique,
        "first_missing_seq": first_missing,
        "ingest_lag_ms": ingest.summary(digits=1),
    }


# -- the run -----------------------------------------------------------------


class Child:
    """A child process, its stdout lines read by a thread, the wall time it exited."""

    def __init__(self, name: str, argv: list[str]) -> None:
        self.name = name
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, start_new_session=True)
        self.lines: list[str] = []
        self.first = threading.Event()
        self.exited_at: float | None = None
        threading.Thread(target=self._read, args=(self.proc.stdout,), daemon=True).start()

    def _read(self, stream: IO[bytes] | None) -> None:
        assert stream is not None
        for raw in stream:
            self.lines.append(raw.decode(errors="replace").strip())
            self.first.set()
        self.proc.wait()
        self.exited_at = time.time()
        self.first.set()

    def wait_first_line(self) -> str:
        if not self.first.wait(READY_TIMEOUT_S) or not self.lines:
            self.proc.kill()
            raise OSError(f"{self.name} did not start (exit {self.proc.poll()})")
        return self.lines[0]

    def stop(self, timeout: float = 180.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return self.proc.wait()

    def exit_time(self) -> float:
        for _ in range(100):
            if self.exited_at is not None:
                return self.exited_at
            time.sleep(0.01)
        return time.time()


def _self(*args: str) -> list[str]:
    return [sys.executable, __file__, *args]


@dataclass
class FloodFiles:
    """The files of one flood run, all in its ``out`` directory."""

    trace: Path
    log_stats: Path
    recv_out: Path
    send_out: Path

    @classmethod
    def under(cls, out: Path) -> FloodFiles:
        return cls(out / "flood.blf", out / "log.json", out / "receiver.json", out / "sender.json")


@dataclass
class Ended:
    """What the children left when the flood was over: their figures and exit times."""

    sent_fig: dict[str, Any]
    log_final: dict[str, Any]
    rx_fig: dict[str, Any]
    t_term: float
    """Wall time the logger and the receiver were sent SIGTERM."""
    t_log_exit: float
    t_rx_exit: float


def start_listeners(files: FloodFiles, children: list[Child]) -> tuple[str, Child, Child]:
    """The bus server, ``pneubench log`` and the reference receiver, each ready; the bus's url."""
    server = Child("bus-server", self_command("bus-server", "--port", "0"))
    children.append(server)
    url = server.wait_first_line()
    logger = Child(
        "pneubench log",
        self_command(
            "log", str(files.trace), "-i", "remote", "-c", url, "--stats", str(files.log_stats)
        ),
    )
    children.append(logger)
    rx = Child("reference receiver", _self("--receiver-child", url, str(files.recv_out)))
    children.append(rx)
    for c in (logger, rx):
        if c.wait_first_line() != "ready":
            raise OSError(f"{c.name} did not print ready: {c.lines[:1]}")
    return url, logger, rx


def start_sender(url: str, files: FloodFiles, rate: float, duration_s: float, burst: int) -> Child:
    """The flood sender in a process of its own: it prints ready, then sends."""
    args = ("--rate", str(rate), "--duration", str(duration_s), "--burst", str(burst))
    return Child("sender", _self("--sender-child", url, str(files.send_out), *args))


def watch(tx: Child, files: FloodFiles) -> None:
    """Wait for the sender to finish, printing the counts every :data:`PROGRESS_EVERY_S`."""
    t0 = time.monotonic()
    next_report = PROGRESS_EVERY_S
    while True:
        try:
            tx.proc.wait(timeout=0.02)
            break
        except subprocess.TimeoutExpired:
            pass
        elapsed = time.monotonic() - t0
        if elapsed >= next_report:
            next_report += PROGRESS_EVERY_S
            s = read_json(files.send_out.with_name(files.send_out.name + ".progress")) or {}
            lg = read_json(files.log_stats) or {}
            r = read_json(files.recv_out.with_name(files.recv_out.name + ".progress")) or {}
            print(
                f"  {elapsed:5.0f} s  sent {s.get('sent', 0):9d}  logged "
                f"{lg.get('frames', 0):9d}  relayed to receiver {r.get('frames', 0):9d}",
                flush=True,
            )


def run_flood(files: FloodFiles, rate: float, duration_s: float, burst: int) -> Ended:
    """Every process started, the flood sent, the logger and the receiver stopped."""
    children: list[Child] = []
    try:
        url, logger, rx = start_listeners(files, children)
        print(
            f"bus {url}; flood {rate:g} frames/s in bursts of {burst} for {duration_s:g} s; "
            f"pneubench log -> {files.trace.name} and a reference receiver",
            flush=True,
        )
        tx = start_sender(url, files, rate, duration_s, burst)
        children.append(tx)
        tx.wait_first_line()
        watch(tx, files)
        sent_fig = read_json(files.send_out)
        if tx.proc.returncode != 0 or sent_fig is None:
            raise OSError(f"the sender failed (exit {tx.proc.returncode})")
        t_term = time.time()
        for c in (logger, rx):
            c.proc.send_signal(signal.SIGTERM)
        rc_log = logger.stop()
        rx.stop()
        t_log_exit, t_rx_exit = logger.exit_time(), rx.exit_time()
    finally:
        for c in reversed(children):
            c.stop(timeout=10.0)
    if rc_log != 0:
        raise OSError(f"pneubench log exited with {rc_log}")
    log_final = (
        json.loads(logger.lines[-1]) if logger.lines[1:] else (read_json(files.log_stats) or {})
    )
    rx_fig = read_json(files.recv_out) or {}
    return Ended(sent_fig, log_final, rx_fig, t_term, t_log_exit, t_rx_exit)


def sender_figures(e: Ended) -> dict[str, Any]:
    f = e.sent_fig
    return {
        "sent": f["sent"],
        "planned": f["planned"],
        "send_errors": f["send_errors"],
        "rate_fps": f["rate_fps"],
        "behind_max_s": f["behind_max_s"],
        "wall_s": round(f["end"] - f["start"], 3),
        "closed_after_last_send_s": round(f["closed"] - f["end"], 3),
    }


def logger_figures(e: Ended, counted: dict[str, Any], trace: Path, read_s: float) -> dict[str, Any]:
    """The trace's counts (ingest lag taken out), the logger's rate, drain and own figures."""
    sent, t_start, t_end = e.sent_fig["sent"], e.sent_fig["start"], e.sent_fig["end"]
    # the logger: exit minus its quiet wait is when it had the last frame
    log_caught_up = e.t_log_exit - DRAIN_QUIET_S - t_end
    return {
        **counted,
        "logged_over_sent": round(counted["unique"] / sent, 6) if sent else None,
        "rate_fps": round(counted["frames_in_file"] / (t_end + log_caught_up - t_start), 1),
        "caught_up_after_sender_s": round(log_caught_up, 3),
        "exit_after_sigterm_s": round(e.t_log_exit - e.t_term, 3),
        "drain_cap_s": DRAIN_MAX_S,
        "drain_cap_hit": e.t_log_exit - e.t_term >= DRAIN_MAX_S,
        "own_figures": {
            k: e.log_final.get(k) for k in ("frames", "rate_fps", "bus_errors", "stopped_by")
        },
        "file_bytes": trace.stat().st_size,
        "read_back_s": round(read_s, 2),
    }


def receiver_figures(e: Ended) -> dict[str, Any]:
    """The reference receiver's count, loss, relay and arrival rates, lag and exit."""
    rx_fig, sent = e.rx_fig, e.sent_fig["sent"]
    t_start, t_end = e.sent_fig["start"], e.sent_fig["end"]
    rx_caught_up = (rx_fig["last_arrival"] - t_end) if rx_fig.get("last_arrival") else None
    rx_span = (
        (rx_fig["last_arrival"] - rx_fig["first_arrival"]) if rx_fig.get("first_arrival") else None
    )
    return {
        "frames": rx_fig.get("frames"),
        "lost": sent - rx_fig.get("frames", 0),
        "relay_rate_fps": (
            round(rx_fig["frames"] / (t_end + rx_caught_up - t_start), 1)
            if rx_caught_up is not None
            else None
        ),
        "arrival_rate_fps": (round(rx_fig["frames"] / rx_span, 1) if rx_span else None),
        "caught_up_after_sender_s": (round(rx_caught_up, 3) if rx_caught_up is not None else None),
        "lag_ms": rx_fig.get("lag_ms"),
        "exit_after_sigterm_s": round(e.t_rx_exit - e.t_term, 3),
    }


def flood(out: Path, rate: float, duration_s: float, burst: int) -> dict[str, Any]:
    """One flood run, its trace counted against what was sent; the figures as ``--json``."""
    out.mkdir(parents=True, exist_ok=True)
    load_before = [round(x, 2) for x in os.getloadavg()]
    files = FloodFiles.under(out)
    e = run_flood(files, rate, duration_s, burst)
    sent_fig = e.sent_fig
    t_read = time.perf_counter()
    counted = count_trace(
        files.trace, sent_fig["sent"], sent_fig["start"], burst, sent_fig["burst_s"]
    )
    read_s = time.perf_counter() - t_read
    ingest_lag = counted.pop("ingest_lag_ms")
    return {
        "duration_s": duration_s,
        "rate_asked_fps": rate,
        "burst": burst,
        "sender": sender_figures(e),
        "server_ingest_lag_ms": ingest_lag,
        "logger": logger_figures(e, counted, files.trace, read_s),
        "reference_receiver": receiver_figures(e),
        "loadavg_before": load_before,
        "loadavg_after": [round(x, 2) for x in os.getloadavg()],
        "zero_lost": counted["lost"] == 0 and sent_fig["sent"] >= rate * duration_s,
        "rate_sustained": (sent_fig["rate_fps"] or 0) >= rate,
    }


def print_result(r: dict[str, Any]) -> None:
    s, lg, rx = r["sender"], r["logger"], r["reference_receiver"]
    lag = rx["lag_ms"] or {}
    print(
        f"\nflood of {r['rate_asked_fps']:g} frames/s asked, bursts of {r['burst']}, "
        f"{r['duration_s']:g} s"
    )
    print(
        f"  sender               sent {s['sent']:>10,d} in {s['wall_s']:.1f} s = "
        f"{s['rate_fps']:>9,.0f} frames/s (worst {s['behind_max_s'] * 1e3:.1f} ms behind "
        f"schedule, {s['send_errors']} send errors)"
    )
    print(f"  {'':20s} {'frames':>10s} {'lost':>8s} {'rate f/s':>10s} {'caught up':>10s}")
    print(
        f"  {'pneubench log':20s} {lg['frames_in_file']:10,d} {lg['lost']:8d} "
        f"{lg['rate_fps']:10,.0f} <={lg['caught_up_after_sender_s']:7.2f}s"
    )
    print(
        f"  {'reference receiver':20s} {rx['frames']:10,d} {rx['lost']:8d} "
        f"{rx['relay_rate_fps'] or 0:10,.0f} {rx['caught_up_after_sender_s'] or 0:9.2f}s"
    )
    print(
        f"  trace: {lg['unique']:,d} of {s['sent']:,d} sequence numbers, "
        f"{lg['duplicates']} duplicates, {lg['out_of_order']} out of order, "
        f"{lg['corrupt']} corrupt, {lg['other_frames']} other frames; "
        f"{lg['file_bytes'] / 1e6:.1f} MB, read back in {lg['read_back_s']:.1f} s"
    )
    print(
        f"  logger: exit {lg['exit_after_sigterm_s']:.2f} s after SIGTERM (drain cap "
        f"{lg['drain_cap_s']:g} s{', HIT' if lg['drain_cap_hit'] else ''}); caught up = "
        f"exit - {DRAIN_QUIET_S:g} s quiet wait"
    )
    ing = r["server_ingest_lag_ms"] or {}
    print(f"  {'lag, ms':28s} {'p50':>8s} {'p99':>8s} {'max':>8s}")
    for label, q in (("server ingest (stamp - due)", ing), ("relay (arrival - stamp)", lag)):
        print(f"  {label:28s} {q.get('p50', 0):8.1f} {q.get('p99', 0):8.1f} {q.get('max', 0):8.1f}")
    print(
        f"  the sender's bus closed {s['closed_after_last_send_s']:.2f} s after its last "
        f"send (the server had read all it sent)"
    )
    print(
        f"  load average {r['loadavg_before']} before, {r['loadavg_after']} after "
        "(the machine is shared)"
    )
    print(
        f"  goal: zero lost {'yes' if r['zero_lost'] else 'NO'}; sent at >= "
        f"{r['rate_asked_fps']:,.0f} frames/s for {r['duration_s']:g} s "
        f"{'yes' if r['rate_sustained'] else 'NO'} ({s['rate_fps']:,.0f})"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--duration", type=float, default=60.0, metavar="S", help="seconds of flood (default 60)"
    )
    ap.add_argument(
        "--rate",
        type=float,
        default=20000.0,
        metavar="FPS",
        help="frames per second (default 20000)",
    )
    ap.add_argument(
        "--burst",
        type=int,
        default=20,
        metavar="N",
        help="frames per burst (default 20: one burst per ms at 20 k/s)",
    )
    ap.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="DIR",
        help="keep the trace and figures here (default: a temporary directory)",
    )
    ap.add_argument("--json", type=Path, default=None, metavar="FILE")
    ap.add_argument("--receiver-child", nargs=2, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--sender-child", nargs=2, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.receiver_child:
        receiver(args.receiver_child[0], Path(args.receiver_child[1]))
        return
    if args.sender_child:
        sender(
            args.sender_child[0], args.rate, args.duration, args.burst, Path(args.sender_child[1])
        )
        return
    if args.duration <= 0 or args.rate <= 0 or args.burst <= 0:
        ap.error("--duration, --rate and --burst must be > 0")
    with tempfile.TemporaryDirectory(prefix="pneubench-flood-") as tmp:
        out = args.out if args.out is not None else Path(tmp)
        result = flood(out, args.rate, args.duration, args.burst)
    print_result(result)
    if args.json:
        write_json(args.json, result)


if __name__ == "__main__":
    main()
