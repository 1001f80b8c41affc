"""What the bench's process and the live view's process say to each other, and how.

The live view (Bokeh's server, the feed's decoding, the so-far judge, the UDP stream)
runs in a process of its own (:mod:`host.live.view`); the bench's process keeps the run
(:class:`host.live.session.LiveBench`).  Two channels join them:

- **data**, bench -> view: the run's raw frames in batches (:func:`pack_records`: the
  times, ids, lengths and payloads as four byte strings, not an object per frame), the
  measured DAQ samples, and the bench's state (:class:`~host.live.session.BenchState`), on a Unix
  ``SOCK_SEQPACKET`` socket pair: each message goes whole or not at all.  The bench's
  end never blocks (:class:`DataSender`): a message the socket cannot take now is
  dropped for the page, and counted; the run's own trace and results are the run's and
  never pass here.  The state is sent whole each time (the last one that arrives is the
  truth), so a dropped state is made good by the next.
- **commands**, view -> bench, and their replies (:class:`Command`, :class:`Reply`), on a
  ``multiprocessing`` pipe: the page's Start, Stop, speed and pushes; the bench's thread
  that serves them is not the run's.

Every message is a pickled tuple whose first item says what it is.
"""

from __future__ import annotations

import pickle
import socket
import threading
from array import array
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from host.analysis.trace import Record

MAX_MESSAGE = 60_000
"""Bytes a batch of frames holds at most (a bigger batch is split): well under the
socket's buffer, so one message never waits for a reader to make room."""
SEND_BUFFER = 1 << 21
"""The bench's end's send buffer (bytes asked; Linux doubles it, up to ``wmem_max``): a
finished run's state (its metrics) is one message and must fit."""
FRAME_BYTES = 21
"""A frame's bytes in a batch, payload of 8 included (time 8, id 4, length 1)."""
RECEIVE_MAX = 1 << 23
"""The largest message the view's end reads (more than the bench's end can send)."""
BATCH = "batch"
STATE = "state"
DAQ = "daq"


@dataclass(frozen=True)
class Command:
    """One of the page's commands: the :class:`~host.live.session.LiveBench` method and its
    arguments (``start``, ``stop``, ``set_speed``, ``request_push``, ``t0``)."""

    serial: int
    method: str
    args: tuple[Any, ...] = ()


@dataclass(frozen=True)
class Reply:
    serial: int
    value: Any = None
    error: str | None = None
    """A refusal's one line (a :class:`~host.errors.PneubenchError` in the bench)."""


def pack_records(records: Sequence[Record]) -> tuple[bytes, bytes, bytes, bytes]:
    """(times as doubles, ids as uint32, lengths as bytes, payloads joined)."""
    if not records:
        return b"", b"", b"", b""
    times, ids, payloads = zip(*records, strict=True)
    return (
        array("d", times).tobytes(),
        array("I", ids).tobytes(),
        bytes(map(len, payloads)),
        b"".join(payloads),
    )


def unpack_records(packed: tuple[bytes, bytes, bytes, bytes]) -> list[Record]:
    times_b, ids_b, lens, data = packed
    times, ids = array("d"), array("I")
    times.frombytes(times_b)
    ids.frombytes(ids_b)
    out, pos = [], 0
    for t, i, n in zip(times, ids, lens, strict=True):
        out.append(Record(t, i, data[pos : pos + n]))
        pos += n
    return out


def batches(records: Sequence[Record]) -> list[Sequence[Record]]:
    """``records`` in slices that each fit one message."""
    per = MAX_MESSAGE // FRAME_BYTES
    return [records[i : i + per] for i in range(0, len(records), per)]


def channel_pair() -> tuple[socket.socket, socket.socket]:
    """(the bench's end, the view's end) of the data channel."""
    return socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)


class DataSender:
    """The bench's end of the data channel: :meth:`send` never blocks (see the module docstring)."""

    def __init__(self, sock: socket.socket) -> None:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER)
        sock.setblocking(False)
        self.sock = sock
        self.sent = 0
        self.dropped_messages = 0
        self.dropped_frames = 0
        self.peer_gone = False
        self._lock = threading.Lock()

    def send(self, message: tuple[Any, ...], *, frames: int = 0) -> bool:
        """Send ``message`` whole now, or drop it (counted, with the ``frames`` it held)."""
        return self.send_bytes(pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL), frames)

    def send_bytes(self, data: bytes, frames: int = 0) -> bool:
        """:meth:`send` of a message pickled already."""
        with self._lock:
            if not self.peer_gone:
                try:
                    self.sock.send(data)
                except (BlockingIOError, InterruptedError):
                    pass
                except OSError:  # the view has gone (closed, killed): nobody to send to
                    self.peer_gone = True
                else:
                    self.sent += 1
                    return True
            self.dropped_messages += 1
            self.dropped_frames += frames
            return False

    def counts(self) -> dict[str, int]:
        return {"messages": self.dropped_messages, "frames": self.dropped_frames}

    def close(self) -> None:
        self.sock.close()


def receive(sock: socket.socket, timeout: float) -> tuple[Any, ...] | None:
    """The next message on the view's end (None when none came within ``timeout``).

    EOFError when the bench's end has closed."""
    sock.settimeout(timeout)
    try:
        data = sock.recv(RECEIVE_MAX)
    except TimeoutError:
        return None
    if not data:
        raise EOFError("the bench's end of the data channel has closed")
    message: tuple[Any, ...] = pickle.loads(data)  # noqa: S301 - our own child's pair
    return message
