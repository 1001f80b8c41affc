"""One node process on the wall clock: its 100 Hz grid, stop signals and timing figures.

Separate MCUs on a bench each run their own timer.  Here every node process
keeps absolute deadlines on a shared grid of the wall clock::

    t_k = k * 10 ms + phase          (k: grid index, t: Unix seconds)

so nodes started independently agree on where a period starts without any
synchronisation frame, and each node's phase (the plant at 0, the host's
setpoint a few ms before it, a timer-driven firmware a few ms after it) fixes
the order of work within a period, as the in-process bench's tick does.
Deadlines are kept on ``time.monotonic`` (immune to clock steps); the grid is
converted once at start.

:class:`GridClock` takes its clocks injected (``wall`` and ``mono``
functions): tests drive it with fake clocks and never sleep.
"""

from __future__ import annotations

import bisect
import ctypes
import ctypes.util
import itertools
import json
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from dbc import PERIOD_S
from host.base.errors import UsageError
from host.base.jsonfile import write_json

__all__ = [
    "PARENT_PID_ENV",
    "OVERRUN_TOLERANCE_S",
    "PERIOD_S",
    "EventLog",
    "MAX_TIME_SCALE",
    "GridClock",
    "Percentiles",
    "StatsFile",
    "StopFlag",
    "announce",
    "check_time_scale",
    "die_with_parent",
    "stop_on_signals",
]
OVERRUN_TOLERANCE_S = 0.002
"""A period that starts more than this after its deadline is an overrun."""


class GridClock:
    """Absolute deadlines on the shared 10 ms grid, shifted by this node's phase.

    Parameters
    ----------
    phase_s : float
        Offset of this node's deadlines from the grid (may be negative), in
        seconds of scenario time.
    period_s : float > 0
        The grid's period in scenario time (10 ms).
    time_scale : float >= 1
        Wall seconds per second of scenario time: 1 is real time; 4 makes
        every period (and every phase) last four times as long on the wall
        clock, for a machine too slow to keep the 10 ms grid (an emulated
        one).  :attr:`period_s` and :attr:`phase_s` are the wall figures.
    wall, mono : callables returning seconds
        ``time.time`` and ``time.monotonic`` unless injected.
    """

    def __init__(
        self,
        phase_s: float = 0.0,
        *,
        period_s: float = PERIOD_S,
        time_scale: float = 1.0,
        wall: Callable[[], float] = time.time,
        mono: Callable[[], float] = time.monotonic,
    ) -> None:
        check_time_scale(time_scale)
        self.time_scale = time_scale
        self.phase_s = phase_s * time_scale
        self.period_s = period_s * time_scale
        self.overrun_tolerance_s = OVERRUN_TOLERANCE_S * time_scale
        """A period that starts more than this after its deadline is an overrun (wall s)."""
        self._mono = mono
        self._offset = wall() - mono()  # wall = mono + offset, fixed for the run

    def now(self) -> float:
        """Wall time (Unix seconds) on this node's monotonic clock."""
        return self._mono() + self._offset

    def deadline(self, k: int) -> float:
        return k * self.period_s + self.phase_s

    def index_after(self, t: float) -> int:
        """The first grid index whose deadline is strictly after ``t``."""
        return math.floor((t - self.phase_s) / self.period_s) + 1

    def scenario_s(self, wall_s: float) -> float:
        """A wall-clock span (s) in scenario time."""
        return wall_s / self.time_scale


MAX_TIME_SCALE = 100.0


def check_time_scale(time_scale: float) -> None:
    """UsageError (one line) unless 1 <= ``time_scale`` <= :data:`MAX_TIME_SCALE`."""
    if not 1.0 <= time_scale <= MAX_TIME_SCALE:
        raise UsageError(
            f"--time-scale must be between 1 (real time) and {MAX_TIME_SCALE:g}, got {time_scale:g}"
        )


class Percentiles:
    """Samples of one figure (s, >= 0), summarised as p50/p99/max at any moment in O(bins).

    A histogram of ``bin_s`` bins (10 us) up to ``range_s`` (100 ms; larger
    values in the last bin, the maximum kept exactly), so a node can rewrite its
    figures every second however long it runs.  Percentiles are nearest-rank
    on the bins, reported as the bin's upper edge (never flattering).
    """

    BIN_S = 1e-5
    RANGE_S = 0.1

    def __init__(self, *, bin_s: float = BIN_S, range_s: float = RANGE_S) -> None:
        self.bin_s = bin_s
        self._bins = [0] * (round(range_s / bin_s) + 1)
        self.n = 0
        self.max = 0.0

    def add(self, value: float) -> None:
        value = max(value, 0.0)
        i = min(int(value / self.bin_s), len(self._bins) - 1)
        self._bins[i] += 1
        self.n += 1
        if value > self.max:
            self.max = value

    def quantiles(self, *qs: float) -> list[float]:
        """Nearest-rank quantiles (s), each as its bin's upper edge capped at the max."""
        if self.n == 0:
            return [math.nan for _ in qs]
        cumulative = list(itertools.accumulate(self._bins))
        return [
            min(
                (bisect.bisect_left(cumulative, max(1, math.ceil(q * self.n))) + 1) * self.bin_s,
                self.max,
            )
            for q in qs
        ]

    def summary(self, scale: float = 1e3, digits: int = 3) -> dict[str, float | int] | None:
        """p50, p99, max in ``1/scale`` units (ms by default); None without samples."""
        if self.n == 0:
            return None
        p50, p99 = self.quantiles(0.50, 0.99)
        return {
            "n": self.n,
            "p50": round(p50 * scale, digits),
            "p99": round(p99 * scale, digits),
            "max": round(self.max * scale, digits),
        }


class StopFlag:
    """Set by SIGINT or SIGTERM: the node finishes its period, then closes cleanly."""

    def __init__(self) -> None:
        self.signal: int | None = None

    def __bool__(self) -> bool:
        return self.signal is not None

    def set(self, signum: int = signal.SIGTERM) -> None:
        self.signal = signum


@contextmanager
def stop_on_signals(flag: StopFlag) -> Iterator[StopFlag]:
    """Route SIGINT and SIGTERM to ``flag`` for the duration (main thread only)."""

    def handler(signum: int, frame: object) -> None:
        flag.set(signum)

    previous = {}
    try:
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, handler)
    except ValueError:  # not the main thread: the caller sets the flag itself
        pass
    try:
        yield flag
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


PARENT_PID_ENV = "PNEUBENCH_PARENT_PID"
"""Set by ``run --processes`` for its children: the pid they must not outlive."""
PR_SET_PDEATHSIG = 1
PARENT_WATCH_S = 0.5


def die_with_parent(env: dict[str, str] | None = None) -> str | None:
    """End this process with SIGTERM when the parent named in :data:`PARENT_PID_ENV` dies.

    On Linux the kernel does it: ``prctl(PR_SET_PDEATHSIG, SIGTERM)`` (through
    ctypes), then a check that the parent has not died already (the race
    before the call).  Elsewhere a daemon thread watches ``os.getppid()``
    every :data:`PARENT_WATCH_S` and sends this process SIGTERM itself.
    Either way the process stops as on any SIGTERM (files closed).  Returns
    how ("pdeathsig", "watch") or None when no parent is named.
    """
    text = (os.environ if env is None else env).get(PARENT_PID_ENV)
    if not text:
        return None
    parent = int(text)
    how = "watch"
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        if libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0) == 0:
            how = "pdeathsig"
    if os.getppid() != parent:  # already orphaned (before the prctl took effect)
        os.kill(os.getpid(), signal.SIGTERM)
    elif how == "watch":

        def watch() -> None:
            while os.getppid() == parent:
                time.sleep(PARENT_WATCH_S)
            os.kill(os.getpid(), signal.SIGTERM)

        threading.Thread(target=watch, name="parent-watch", daemon=True).start()
    return how


class EventLog:
    """A node's timed events (an overrun, a missing frame), appended to a JSON-lines file.

    Each line is ``{"t": Unix s, "kind": ..., **fields}``, ``t`` the deadline of
    the period it belongs to.  Lines are kept in memory and appended when
    :meth:`flush` is called (the stats file does, once a second and at the end),
    so a period never waits on the disk and a node killed with SIGKILL loses
    at most its last second.  At most ``limit`` events are written; the rest
    are counted (``dropped``).  Without a path nothing is written, but the
    events are still counted by kind.
    """

    LIMIT = 100_000

    def __init__(self, path: Path | None, *, limit: int = LIMIT) -> None:
        self.path = Path(path) if path is not None else None
        self.limit = limit
        self.written = 0
        self.dropped = 0
        self.by_kind: dict[str, int] = {}
        self._pending: list[str] = []
        self._file: Any = None
        self._lock = threading.Lock()  # the pending lines
        self._flush_lock = threading.Lock()  # the file

    def add(self, t: float, kind: str, **fields: object) -> None:
        self.by_kind[kind] = self.by_kind.get(kind, 0) + 1
        if self.path is None:
            return
        line = json.dumps({"t": round(t, 4), "kind": kind, **fields})
        with self._lock:  # the stats file's writer thread may be taking the pending lines
            if self.written + len(self._pending) >= self.limit:
                self.dropped += 1
                return
            self._pending.append(line)

    def flush(self) -> None:
        """Append the pending lines (from any thread: the node's loop, or its stats writer)."""
        if self.path is None:
            return
        with self._flush_lock:
            with self._lock:
                pending, self._pending = self._pending, []
                self.written += len(pending)
            if not pending:
                return
            if self._file is None:
                self._file = open(self.path, "w", encoding="utf-8")  # noqa: SIM115 - closed in close()
            self._file.write("\n".join(pending) + "\n")
            self._file.flush()

    def close(self) -> None:
        self.flush()
        with self._flush_lock:
            if self._file is not None:
                self._file.close()
                self._file = None

    def figures(self) -> dict[str, object]:
        return {
            "file": self.path.name if self.path is not None else None,
            "by_kind": dict(self.by_kind),
            "dropped": self.dropped,
        }


def read_events(path: Path) -> list[dict[str, object]]:
    """A node's event log (:class:`EventLog`); a cut last line (a killed node) is left out."""
    out = []
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError:
        return []
    for line in text.splitlines():
        try:
            item = json.loads(line)
        except ValueError:
            continue
        if isinstance(item, dict) and "t" in item and "kind" in item:
            out.append(item)
    return out


def events_path(stats_path: Path) -> Path:
    """Where a node whose stats file is ``NAME.json`` writes its events: ``NAME.events.jsonl``."""
    return stats_path.with_name(f"{stats_path.stem}.events.jsonl")


class StatsFile:
    """A node's figures as JSON, rewritten atomically about once a second.

    A node killed with SIGKILL leaves the figures of its last second; a node
    that stops cleanly writes its final figures.  Its :class:`EventLog`
    (``events``, beside it: :func:`events_path`) is flushed with every write.

    :meth:`post` hands the figures to a writer thread of its own, off the
    real-time policy, so a real-time loop never waits on encoding the JSON or
    on the disk (measured: a write on the loop's thread took 3.8-10.5 ms and
    made deadline misses); :meth:`write` writes at once, after any posted write.
    """

    def __init__(
        self, path: Path | None, *, every_s: float = 1.0, mono: Callable[[], float] = time.monotonic
    ) -> None:
        self.path = Path(path) if path is not None else None
        self.every_s = every_s
        self._mono = mono
        self._last = -math.inf
        self.events = EventLog(events_path(self.path) if self.path is not None else None)
        self._posted: Mapping[str, object] | None = None
        self._wake = threading.Condition()
        self._writer: threading.Thread | None = None
        self._busy = False
        self.write_errors = 0

    def due(self) -> bool:
        """True once a second (never without a path)."""
        return self.path is not None and self._mono() - self._last >= self.every_s

    def maybe_write(self, make: Callable[[], Mapping[str, object]]) -> None:
        """Post the figures ``make`` gives, once a second."""
        if self.due():
            self.post(make())

    def post(self, data: Mapping[str, object]) -> None:
        """Write ``data`` (and flush the events) on the writer thread; a later post replaces
        one not yet written (the figures are cumulative: the latest says everything)."""
        if self.path is None:
            return
        self._last = self._mono()
        with self._wake:
            self._posted = data
            if self._writer is None:
                self._writer = threading.Thread(target=self._run, name="stats-writer", daemon=True)
                self._writer.start()
            self._wake.notify()

    def write(self, data: Mapping[str, object]) -> None:
        """Write ``data`` now (the final figures), after a posted write in progress."""
        if self.path is None:
            return
        self._last = self._mono()
        with self._wake:
            self._posted = None  # superseded
            while self._busy:
                self._wake.wait(timeout=1.0)
        self.events.flush()
        write_json(self.path, data)

    def _run(self) -> None:
        _ordinary_policy()
        while True:
            with self._wake:
                while self._posted is None:
                    self._wake.wait()
                data, self._posted = self._posted, None
                self._busy = True
            try:
                self.events.flush()
                if self.path is not None:
                    write_json(self.path, data)
            except (OSError, ValueError):  # a full disk or a NaN: the final write says it
                self.write_errors += 1
            finally:
                with self._wake:
                    self._busy = False
                    self._wake.notify_all()


def _ordinary_policy() -> None:
    """Put the calling thread back on the ordinary policy (a thread inherits its creator's
    real-time one); where the OS has no such call, nothing."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):
        pass


def announce(line: str) -> None:
    """One line on stdout, flushed: how a node tells its parent it is up."""
    print(line, flush=True)
