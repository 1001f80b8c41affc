"""``interface = "faulty"``: a python-can bus that passes frames through seeded faults.

:class:`FaultyBus` wraps any other python-can bus (the *inner* bus) and is
registered under python-can's ``can.interface`` entry point, so a node, a
tool or the bench reaches it like any interface::

    pneubench firmware -i faulty -c ws://127.0.0.1:54701/ \\
        --bus-kwargs inner_interface=remote faults=drop:p=0.1,ids=0x100 seed=7

    # ~/.canrc
    [lossy]
    interface = faulty
    inner_interface = remote
    channel = ws://127.0.0.1:54701/
    faults = drop:p=0.1,ids=0x100;bitflip:bits=2,p=0.01
    seed = 7

``channel`` and every keyword it does not know go to the inner bus
(``inner={...}`` gives the inner bus's whole configuration at once, as the
bench does).  ``faults`` is a list of :class:`~host.interfaces.faultspec.FaultSpec`
or the text form of :func:`host.interfaces.faultspec.parse_many`; a fault's
``node`` is ignored here (this bus is the node's).  Time for the windows
comes from ``clock`` (a callable returning seconds: the bench injects its
own, so lock-step runs are exact), else the wall clock from ``epoch`` (Unix
s, default: when the bus opened); ``span`` is the length of the run the
``at=N`` windows are spread over (s, default 60).  ``keep_sent`` (the bench's
host connection, whose own frames its recorder traces) keeps every frame that
reached the inner bus, in order, for :meth:`FaultyBus.take_sent`: a frame a
send-side fault dropped or still holds is not among them, a held one is once
it is released.

Receive-side faults change what :meth:`recv` returns; send-side faults what
reaches the inner bus.  Everything injected is counted in :attr:`log`
(per fault: what it did how many times) beside the fault's windows.  A
frame consumed by a fault never ends a non-blocking drain early: the next
one is taken from the inner bus at once.
"""

from __future__ import annotations

import math
import random
import time
from collections import Counter, deque
from collections.abc import Callable
from typing import Any

import can

import dbc
from dbc import e2e
from dbc.codec import codec
from host.base.errors import UsageError
from host.interfaces.faultspec import KINDS, RX_IDS, FaultSpec, parse_many

PERIOD_S = dbc.PERIOD_S
EPS_S = 1e-9
KNOWN_IDS = frozenset(m.frame_id for m in dbc.load().messages)
UNKNOWN_IDS = tuple(i for i in range(0x800) if i not in KNOWN_IDS)
HISTORY_MAX = 1001
MAX_HELD = 100_000
"""Bound on the frames a fault holds (delay, stall): the rest are counted as dropped."""


def _copy(msg: can.Message, data: bytes | bytearray | None = None, **changes: Any) -> can.Message:
    fields: dict[str, Any] = {
        "timestamp": msg.timestamp,
        "arbitration_id": msg.arbitration_id,
        "is_extended_id": msg.is_extended_id,
        "is_remote_frame": msg.is_remote_frame,
        "is_error_frame": msg.is_error_frame,
        "is_fd": msg.is_fd,
        "channel": msg.channel,
        "data": bytes(msg.data) if data is None else bytes(data),
    }
    fields.update(changes)
    if fields["is_remote_frame"]:
        fields["dlc"] = len(fields.pop("data")) or msg.dlc
    return can.Message(**fields)


def _data_id(frame_id: int) -> int | None:
    try:
        return dbc.e2e_data_id(frame_id)
    except KeyError:
        return None


class ActiveFault:
    """One fault at work: its spec, windows, random stream, held frames and counts."""

    def __init__(self, spec: FaultSpec, rng: random.Random, span_s: float, node: str) -> None:
        self.spec = spec
        self.rng = rng
        self.windows = spec.windows(span_s, rng)
        self.ids = frozenset(spec.ids if spec.ids is not None else RX_IDS[node])
        self.counts: Counter[str] = Counter()
        p = spec.params
        self.p = float(p.get("p", 1.0))
        self._burst_left: dict[int, int] = {}
        self._held: list[tuple[float, can.Message]] = []  # (release time, frame)
        self._reorder: dict[int, can.Message] = {}
        self._history: dict[int, deque[can.Message]] = {}
        self._frozen: dict[int, int] = {}
        self._skipped: dict[int, int] = {}
        self._last: dict[int, can.Message] = {}
        self._period = -1
        self.periods: list[int] = []
        """Periods (index of the 10 ms grid) in which the fault acted, in order."""

    def _count(self, what: str, t: float, n: int = 1) -> None:
        self.counts[what] += n
        k = math.floor(t / PERIOD_S + EPS_S)
        if not self.periods or self.periods[-1] != k:
            self.periods.append(k)

    def affected(self) -> list[list[int]]:
        """The periods it acted in, as [first, last] runs."""
        runs: list[list[int]] = []
        for k in self.periods:
            if runs and k == runs[-1][1] + 1:
                runs[-1][1] = k
            elif not runs or k > runs[-1][1]:
                runs.append([k, k])
        return runs

    def active(self, t: float) -> bool:
        return any(a - EPS_S <= t < b - EPS_S for a, b in self.windows)

    def _hit(self) -> bool:
        return self.rng.random() < self.p

    def _hold(self, due: float, msg: can.Message, t: float) -> None:
        if len(self._held) >= MAX_HELD:
            self._count("dropped", t)
            return
        self._held.append((due, msg))

    def release(self, t: float) -> list[can.Message]:
        """Held frames due by ``t`` (delay), or all once the window is over (stall)."""
        if not self._held:
            return []
        if self.spec.name == "stall":
            if self.active(t):
                return []
            out = [m for _, m in self._held]
            self._held.clear()
            self.counts["released"] += len(out)
            return out
        due = [m for d, m in self._held if d <= t + EPS_S]
        if due:
            self._held = [(d, m) for d, m in self._held if d > t + EPS_S]
        return due

    # -- receive side ----------------------------------------------------
    def on_rx(self, msg: can.Message, t: float) -> list[can.Message]:
        name = self.spec.name
        cid = msg.arbitration_id
        mine = cid in self.ids and not msg.is_extended_id
        if mine:
            self._last[cid] = msg
        if not mine or not self.active(t):
            if name == "replay" and mine:
                self._remember(msg)
            if name == "reorder" and cid in self._reorder:
                return [msg, self._reorder.pop(cid)]
            return [msg]
        if name == "drop":
            left = self._burst_left.get(cid, 0)
            if left > 0 or self._hit():
                self._burst_left[cid] = left - 1 if left > 0 else int(self.spec.params["burst"]) - 1
                self._count("dropped", t)
                return []
            return [msg]
        if name == "delay":
            if self._hit():
                self._hold(t + self.spec.params["periods"] * PERIOD_S, msg, t)
                self._count("delayed", t)
                return []
            return [msg]
        if name == "duplicate":
            if self._hit():
                self._count("duplicated", t)
                return [msg, _copy(msg)]
            return [msg]
        if name == "reorder":
            if cid in self._reorder:
                return [msg, self._reorder.pop(cid)]
            if self._hit():
                self._reorder[cid] = msg
                self._count("reordered", t)
                return []
            return [msg]
        if name == "bitflip":
            if self._hit() and msg.data:
                data = bytearray(msg.data)
                for bit in self.rng.sample(
                    range(len(data) * 8), min(int(self.spec.params["bits"]), len(data) * 8)
                ):
                    data[bit // 8] ^= 1 << (bit % 8)
                self._count("corrupted", t)
                return [_copy(msg, data)]
            return [msg]
        if name == "freeze-counter":
            data_id = _data_id(cid)
            if data_id is None or len(msg.data) < 2:
                return [msg]
            frozen = self._frozen.setdefault(cid, e2e.counter(msg.data))
            data = bytearray(msg.data)
            e2e.protect(data_id, data, frozen)
            self._count("frozen", t)
            return [_copy(msg, data)]
        if name in ("skip-counter", "bad-crc"):
            return self._protection(msg, t)
        if name == "replay":
            out = [msg]
            hist = self._history.get(cid)
            age = int(self.spec.params["age"])
            if hist is not None and len(hist) >= age and self._hit():
                old = _copy(hist[-age], timestamp=msg.timestamp)
                out = [old, msg] if self.rng.random() < 0.5 else [msg, old]
                self._count("replayed", t)
            self._remember(msg)
            return out
        if name == "out-of-range":
            if self._hit():
                bad = self._out_of_range(msg)
                if bad is not None:
                    self._count("out_of_range", t)
                    return [bad]
            return [msg]
        return [msg]

    def _protection(self, msg: can.Message, t: float) -> list[can.Message]:
        """skip-counter (the counter ahead of time) or bad-crc (the CRC byte wrong)."""
        data_id = _data_id(msg.arbitration_id)
        if data_id is None or len(msg.data) < 2:
            return [msg]
        data = bytearray(msg.data)
        cid = msg.arbitration_id
        if self.spec.name == "bad-crc":
            if not self._hit():
                return [msg]
            data[0] ^= 0xA5  # any other byte: the payload is intact, its protection is not
            self._count("corrupted", t)
            return [_copy(msg, data)]
        first = self._frozen.setdefault(cid, e2e.counter(msg.data))
        k = self._skipped.get(cid, 0)
        self._skipped[cid] = k + 1
        e2e.protect(data_id, data, (first + int(self.spec.params["step"]) * k) & 0x0F)
        self._count("skipped", t)
        return [_copy(msg, data)]

    def _remember(self, msg: can.Message) -> None:
        hist = self._history.setdefault(msg.arbitration_id, deque(maxlen=HISTORY_MAX))
        hist.append(msg)

    def _out_of_range(self, msg: can.Message) -> can.Message | None:
        """The frame with one signal beyond its DBC maximum, E2E intact (None if none can be)."""
        data_id = _data_id(msg.arbitration_id)
        if data_id is None or msg.arbitration_id == dbc.EXPERIMENT_INFO_ID:
            return None  # unprotected, or multiplexed (its items have no common layout)
        c = codec(msg.arbitration_id)
        if len(msg.data) != c.length:
            return None
        raw = c.decode_raw(msg.data)
        room = [
            (name, *span)
            for name in c.signals
            if name not in ("Crc", "AliveCounter") and (span := c.beyond_maximum(name))
        ]
        if not room:
            return None
        name, lo, hi = self.rng.choice(room)
        raw[name] = self.rng.randint(lo, hi)
        data = bytearray(c.encode_raw(raw))
        e2e.protect(data_id, data, e2e.counter(msg.data))
        return _copy(msg, data)

    def inject(self, t: float) -> list[can.Message]:
        """Frames a flood or malformed fault adds in the period of ``t`` (once per period)."""
        name = self.spec.name
        if name not in ("flood", "malformed"):
            return []
        k = math.floor(t / PERIOD_S + EPS_S)
        if k <= self._period:
            return []
        self._period = k
        if not self.active(t):
            return []
        out = [self._injected(t) for _ in range(int(self.spec.params["rate"]))]
        if out:
            self._count("injected", t, len(out))
        return out

    def _injected(self, t: float) -> can.Message:
        rng = self.rng
        if self.spec.name == "flood":
            ids = tuple(self.spec.ids) if self.spec.ids is not None else UNKNOWN_IDS
            n = rng.randint(0, 8)
            return can.Message(
                timestamp=t,
                arbitration_id=rng.choice(ids),
                data=bytes(rng.getrandbits(8) for _ in range(n)),
                is_extended_id=False,
            )
        cid = rng.choice(sorted(self.ids))
        template = self._last.get(cid)
        length = dbc.frame_length(cid) if cid in KNOWN_IDS and _data_id(cid) is not None else 8
        data = bytes(template.data) if template is not None else bytes(length)
        base = can.Message(timestamp=t, arbitration_id=cid, data=data, is_extended_id=False)
        kind = self.spec.kind
        if kind == "length":
            other = rng.choice([n for n in range(9) if n != len(data)])
            return _copy(base, (data + bytes(8))[:other])
        if kind == "remote":
            return _copy(base, is_remote_frame=True)
        if kind == "extended":
            return _copy(base, is_extended_id=True)
        if kind == "fd":
            return _copy(base, is_fd=True)
        return _copy(base, is_error_frame=True)

    # -- send side -------------------------------------------------------
    def on_tx(self, msg: can.Message, t: float) -> list[can.Message]:
        if not self.active(t) or (self.spec.ids is not None and msg.arbitration_id not in self.ids):
            return [msg]
        name = self.spec.name
        if name == "send-fail":
            if self._hit():
                self._count("send_failed", t)
                raise can.CanOperationError("send failed (injected by the fault layer)")
            return [msg]
        if name == "silent":
            self._count("dropped", t)
            return []
        if name == "stall":
            self._hold(math.inf, msg, t)
            self._count("held", t)
            return []
        return [msg]

    def summary(self) -> dict[str, object]:
        return {
            "fault": self.spec.describe(),
            "windows": len(self.windows),
            "injected": dict(self.counts),
            "affected_periods": self.affected(),
        }


class FaultyBus(can.BusABC):
    """A python-can bus that passes every frame through seeded faults (module docstring)."""

    def __init__(
        self,
        channel: Any = None,
        *,
        inner: dict[str, Any] | None = None,
        inner_interface: str | None = None,
        faults: str | list[FaultSpec] = "",
        seed: int | str = 0,
        clock: Callable[[], float] | None = None,
        epoch: float | None = None,
        span: float = 60.0,
        node: str = "firmware",
        keep_sent: bool = False,
        **kwargs: Any,
    ) -> None:
        config = dict(inner or {})
        if inner_interface is not None:
            config["interface"] = inner_interface
        if channel is not None:
            config.setdefault("channel", channel)
        config.update(kwargs)
        if config.get("interface") in (None, "faulty"):
            raise UsageError("interface 'faulty' needs inner_interface (the bus it wraps)")
        specs = parse_many(faults) if isinstance(faults, str) else list(faults)
        if node not in RX_IDS:
            raise UsageError(f"node must be one of {', '.join(RX_IDS)}, got {node!r}")
        span = float(span)  # from a configuration file, every value is text
        self.inner = can.Bus(**config)
        if clock is None:
            t0 = time.time() if epoch is None else float(epoch)
            clock = lambda: time.time() - t0  # noqa: E731
        self._clock = clock
        self.faults = [
            ActiveFault(spec, random.Random(f"pneubench-fault/{seed}/{i}/{spec.name}"), span, node)
            for i, spec in enumerate(specs)
        ]
        self._rx = [f for f in self.faults if KINDS[f.spec.name].side == "rx"]
        self._tx = [f for f in self.faults if KINDS[f.spec.name].side == "tx"]
        self._ready: deque[can.Message] = deque()
        self._sent: list[can.Message] | None = [] if keep_sent else None
        self.channel_info = f"faulty on {self.inner.channel_info}"
        super().__init__(channel=channel)

    @property
    def log(self) -> list[dict[str, object]]:
        """What each fault did, in spec order."""
        return [f.summary() for f in self.faults]

    def windows(self) -> list[tuple[str, float, float]]:
        """(fault, start, end) of every active window, for plots."""
        return [(f.spec.name, a, b) for f in self.faults for a, b in f.windows]

    # -- send ------------------------------------------------------------
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        t = self._clock()
        out = [m for f in self._tx for m in f.release(t)]
        frames = [msg]
        for fault in self._tx:
            frames = [m for frame in frames for m in fault.on_tx(frame, t)]
        for frame in out + frames:
            self.inner.send(frame, timeout)
            if self._sent is not None:
                self._sent.append(frame)

    def take_sent(self) -> list[can.Message] | None:
        """The frames that reached the inner bus since the last call, in order; None
        unless the bus was opened with ``keep_sent``."""
        if self._sent is None:
            return None
        out, self._sent = self._sent, []
        return out

    # -- receive ---------------------------------------------------------
    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        t = self._clock()
        for fault in self._rx:
            self._ready.extend(fault.inject(t))
            self._ready.extend(fault.release(t))
        for fault in self._tx:  # a stall ends even while the node only listens
            for frame in fault.release(t):
                self.inner.send(frame)
                if self._sent is not None:
                    self._sent.append(frame)
        wait = timeout
        while not self._ready:
            msg = self.inner.recv(wait)
            if msg is None:
                break
            wait = 0.0  # a frame a fault consumed does not end a drain: take the next now
            frames = [msg]
            for fault in self._rx:
                frames = [m for frame in frames for m in fault.on_rx(frame, t)]
            self._ready.extend(frames)
        if self._ready:
            return self._ready.popleft(), False
        return None, False

    def shutdown(self) -> None:
        try:
            self.inner.shutdown()
        finally:
            super().shutdown()
