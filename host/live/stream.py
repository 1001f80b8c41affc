"""A run's frames as one flat sample per tick, in physical units, kept for every viewer.

:class:`TickDecoder` takes frames as the bus or the recorder gave them and makes one
sample per 10 ms tick: every signal of the tick's cyclic frames, named as the DBC
names it (``PLANT_FEEDBACK.RodPosition``), in the DBC's unit, decoded through the
codec generated from the DBC (:mod:`dbc.codec`), plus ``bench.Error`` (the setpoint
minus the position, the error the +-2 mm criterion judges), ``timestamp`` (s from tick
0) and ``tick``.  A frame whose E2E CRC fails is counted and not decoded (a receiving
node refuses it); gaps in each frame's alive counter are counted as lost frames.

Ticks are the metrics' (:func:`host.analysis.metrics.experiment_window`): tick ``k``
holds the frames with ``round((t - t0) / 10 ms) == k``, ``t0`` given (lock-step: the
run's epoch) or found from the first frames as the metrics find it.  A tick's sample is
complete when frames two ticks later have arrived (a real-time node's frame may come
up to a period late); :meth:`TickDecoder.flush` ends the last ones.

Any other decoded stream (the firmware's XCP DAQ variables, ``daq.<name>``) merges
into the same ticks through :meth:`TickDecoder.merge`: the view takes samples, not
frames, from then on.

:class:`SampleStore` keeps every sample of a run in columns (``array('d')``, NaN where
a tick lacked a key), appended by one thread and read by any number of viewers, each
with its own cursor.
"""

from __future__ import annotations

import math
import threading
from array import array
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import dbc
from dbc import PERIOD_S, e2e
from dbc.codec import codec
from host.analysis.metrics import experiment_window
from host.analysis.trace import Record

Sample = dict[str, float]
"""One tick's values by key (``timestamp`` and ``tick`` always; the rest where present)."""

ERROR_KEY = "bench.Error"
"""SETPOINT.PositionSetpoint - PLANT_FEEDBACK.RodPosition (m), the criterion's error."""
STREAM_IDS: tuple[int, ...] = (*dbc.PERIODIC_IDS, dbc.CONTROLLER_TIMING_ID)
"""The frames decoded into samples: the control frames, EXPERIMENT, CONTROLLER_TIMING."""
SETTLE_TICKS = 2
"""A tick's sample is complete once a frame this many ticks later has arrived."""
T0_FEEDBACK_FRAMES = 5
"""Frames of the plant the decoder waits for before it places tick 0 (when not given)."""
_HOUSEKEEPING = ("Crc", "AliveCounter")


@dataclass(frozen=True)
class _Frame:
    """How one frame id is decoded: its message's name, signals, unpacker, E2E data id."""

    name: str
    signals: tuple[str, ...]
    keys: tuple[str, ...]
    length: int
    data_id: int | None
    unpack: object


def _frames() -> dict[int, _Frame]:
    out = {}
    for frame_id in STREAM_IDS:
        msg = dbc.load().get_message_by_frame_id(frame_id)
        names = tuple(str(s.name) for s in msg.signals if s.name not in _HOUSEKEEPING)
        c = codec(frame_id)
        protected = frame_id in dbc.PROTECTED_FRAME_IDS
        out[frame_id] = _Frame(
            str(msg.name),
            names,
            tuple(f"{msg.name}.{n}" for n in names),
            c.length,
            dbc.e2e_data_id(frame_id) if protected else None,
            c.unpacker(names),
        )
    return out


@dataclass
class Counters:
    """What the decoder saw, per message name: frames, E2E CRC failures, alive-counter gaps."""

    frames: dict[str, int] = field(default_factory=dict)
    crc_failures: dict[str, int] = field(default_factory=dict)
    lost: dict[str, int] = field(default_factory=dict)
    late: int = 0
    """Frames that arrived after their tick's sample was complete (not in any sample)."""

    def as_dict(self) -> dict[str, object]:
        return {
            "frames": dict(self.frames),
            "crc_failures": dict(self.crc_failures),
            "lost": dict(self.lost),
            "late": self.late,
        }


class TickDecoder:
    """Frames in, one :data:`Sample` per tick out (see the module docstring).

    Parameters
    ----------
    t0 : float or None
        Time of tick 0 on the frames' clock (s); None: found from the first frames.
    """

    def __init__(self, t0: float | None = None) -> None:
        self.t0 = t0
        self.counters = Counters()
        self._frames = _frames()
        self._open: dict[int, Sample] = {}
        self._done = -1
        """The last tick whose sample was emitted."""
        self._pending: list[Record] = []
        self._counter: dict[int, int] = {}

    def feed(self, records: Iterable[Record]) -> list[Sample]:
        """Decode ``records`` (in arrival order); the samples completed by them, in tick order."""
        if self.t0 is None:
            self._pending.extend(records)
            if not self._place_tick0():
                return []
            records, self._pending = self._pending, []
        t0 = self.t0
        assert t0 is not None
        newest = self._done
        take = self._take
        for rec in records:
            k = round((rec.t_s - t0) / PERIOD_S)
            if k >= 0 and take(rec, k) and k > newest:  # k < 0: the pre-roll, before tick 0
                newest = k
        return self._complete(newest - SETTLE_TICKS)

    def merge(self, t_s: float, values: Mapping[str, float]) -> list[Sample]:
        """Another stream's values at time ``t_s`` (the frames' clock), into their tick.

        A tick already emitted gets a sample of its own with these values (its
        ``timestamp`` and ``tick``), returned at once.
        """
        if self.t0 is None:
            return []
        k = round((t_s - self.t0) / PERIOD_S)
        if k < 0:
            return []
        if k <= self._done:
            return [{**_stamp(k), **values}]
        self._row(k).update(values)
        return []

    def flush(self) -> list[Sample]:
        """Every open sample, completed (the run has ended)."""
        return self._complete(max(self._open, default=self._done))

    # -- inside ----------------------------------------------------------------------
    def _place_tick0(self) -> bool:
        fb = sum(1 for r in self._pending if r.can_id == dbc.PLANT_FEEDBACK_ID)
        has_exp = any(r.can_id == dbc.EXPERIMENT_ID for r in self._pending)
        if fb < T0_FEEDBACK_FRAMES or not has_exp:
            return False
        self.t0 = experiment_window(self._pending)[0]
        return True

    def _row(self, k: int) -> Sample:
        row = self._open.get(k)
        if row is None:
            row = self._open[k] = _stamp(k)
        return row

    def _take(self, rec: Record, k: int) -> bool:
        # the feed's hot path (every frame of the run): locals, no call that can be saved
        data = rec.data
        frame = self._frames.get(rec.can_id)
        if frame is None or len(data) != frame.length:
            return False
        counters = self.counters
        name = frame.name
        seen = counters.frames
        seen[name] = seen.get(name, 0) + 1
        if frame.data_id is not None:
            if not e2e.check(frame.data_id, data):
                counters.crc_failures[name] = counters.crc_failures.get(name, 0) + 1
                return False
            last = self._counter.get(rec.can_id)
            counter = data[1] & 0x0F  # e2e.counter
            self._counter[rec.can_id] = counter
            if last is not None and (gap := (counter - last - 1) % 16):
                counters.lost[name] = counters.lost.get(name, 0) + gap
        if k <= self._done:
            counters.late += 1
            return False
        row = self._open.get(k)
        if row is None:
            row = self._open[k] = _stamp(k)
        row.update(zip(frame.keys, map(float, frame.unpack(data)), strict=True))  # type: ignore[operator]
        return True

    def _complete(self, upto: int) -> list[Sample]:
        if upto <= self._done:
            return []
        out = []
        for k in sorted(k for k in self._open if k <= upto):
            row = self._open.pop(k)
            sp = row.get("SETPOINT.PositionSetpoint")
            y = row.get("PLANT_FEEDBACK.RodPosition")
            if sp is not None and y is not None:
                row[ERROR_KEY] = sp - y
            out.append(row)
        self._done = upto
        return out


def _stamp(k: int) -> Sample:
    return {"timestamp": round(k * PERIOD_S, 9), "tick": float(k)}


class SampleStore:
    """Every sample of a run, in columns; one writer, any number of readers with cursors.

    A key first seen in a later sample gets NaN for the samples before it; a sample
    without a key gets NaN for it.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._cols: dict[str, array[float]] = {}
        self._n = 0

    def __len__(self) -> int:
        return self._n

    @property
    def keys(self) -> list[str]:
        with self._lock:
            return list(self._cols)

    def append(self, samples: Iterable[Mapping[str, float]]) -> None:
        nan = math.nan
        with self._lock:
            cols = self._cols
            for sample in samples:
                n = self._n
                for key, value in sample.items():
                    col = cols.get(key)
                    if col is None:
                        col = cols[key] = array("d", [nan]) * n
                    col.append(value)
                self._n = n + 1
                if len(sample) < len(cols):  # a key it lacks: NaN (else every column grew)
                    for col in cols.values():
                        if len(col) == n:
                            col.append(nan)

    def since(
        self, cursor: int, keys: Iterable[str] | None = None
    ) -> tuple[int, dict[str, list[float]]]:
        """The samples from index ``cursor`` on: (the next cursor, columns by key)."""
        with self._lock:
            n = self._n
            names = list(self._cols) if keys is None else [k for k in keys if k in self._cols]
            return n, {k: self._cols[k][cursor:n].tolist() for k in names}

    def last(self, key: str) -> float:
        """The newest value of ``key`` that is not NaN (NaN if none)."""
        with self._lock:
            col = self._cols.get(key)
            if col is None:
                return math.nan
            for v in reversed(col):
                if not math.isnan(v):
                    return v
            return math.nan
