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

import errno
import pickle
import socket
import threading
from array import array
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

from host.analysis.trace import Record
from host.live.session import BenchState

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
BATCH: Literal["batch"] = "batch"
STATE: Literal["state"] = "state"
DAQ: Literal["daq"] = "daq"

Packed = tuple[bytes, bytes, bytes, bytes]
"""A batch of frames (:func:`pack_records`)."""
Samples = list[tuple[float, dict[str, float]]]
"""Measured samples: (time on the frames' clock, {``daq.<name>``: value})."""
Message = (
    tuple[Literal["batch"], int, Packed]
    | tuple[Literal["daq"], int, Samples]
    | tuple[Literal["state"], BenchState]
)
"""What the data channel carries: a run's (by its id) frames, or its measured samples, or
the bench's state."""


@dataclass(frozen=True)
class Command:
    """One of the page's commands: the :class:`~host.live.session.LiveBench` method and its
    arguments (``start``, ``stop``, ``set_speed``, ``request_push``, ``t0``)."""

    serial: int
    method: str
    args: tuple[object, ...] = ()


@dataclass(frozen=True)
class Reply:
    serial: int
    value: object = None
    error: str | None = None
    """A refusal's one line (a :class:`~host.base.errors.PneubenchError` in the bench)."""


def pack_records(records: Sequence[Record]) -> Packed:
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


def unpack_records(packed: Packed) -> list[Record]:
    times_b, ids_b, lens, data = packed
    times, ids = array("d"), array("I")
    times.frombytes(times_b)
    ids.frombytes(ids_b)
    out, pos = [], 0
    for t, i, n in zip(times, ids, lens, strict=True):
        out.append(Record(t, i, data[pos : pos + n]))
        pos += n
    return out


def batches(records: Sequence[Record], max_bytes: int = MAX_MESSAGE) -> list[Sequence[Record]]:
    """``records`` in slices that each fit one message of ``max_bytes``."""
    per = max(1, max_bytes // FRAME_BYTES)
    return [records[i : i + per] for i in range(0, len(records), per)]


def channel_pair() -> tuple[socket.socket, socket.socket]:
    """(the bench's end, the view's end) of the data channel."""
    return socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)


class DataSender:
    """The bench's end of the data channel: :meth:`send` never blocks (see the module docstring)."""

    def __init__(self, sock: socket.socket, *, buffer: int = SEND_BUFFER) -> None:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, buffer)
        sock.setblocking(False)
        self.sock = sock
        self.max_message = min(
            MAX_MESSAGE, sock.getsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF) // 4
        )
        """The largest batch sent (a quarter of the buffer the kernel granted: one that does
        not fit the buffer at all would never go)."""
        self.sent = 0
        self.sent_frames = 0
        self.dropped_batches = 0
        self.dropped_frames = 0
        self.dropped_states = 0
        self.peer_gone = False
        self._lock = threading.Lock()

    def send(self, message: Message, *, frames: int = 0) -> bool:
        """Send ``message`` whole now, or drop it (counted, with the ``frames`` it held)."""
        return self.send_bytes(
            pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL), frames, state=False
        )

    def send_bytes(self, data: bytes, frames: int = 0, *, state: bool = True) -> bool:
        """:meth:`send` of a message pickled already (``state``: the bench's state, whose
        drop loses nothing: the next one says it all again)."""
        with self._lock:
            if not self.peer_gone:
                try:
                    self.sock.send(data)
                except (BlockingIOError, InterruptedError):
                    pass
                except OSError as exc:
                    # too big for the buffer (a state that holds a large run's metrics): this
                    # one is dropped; anything else: the view has gone, nobody to send to
                    self.peer_gone = exc.errno != errno.EMSGSIZE
                else:
                    self.sent += 1
                    self.sent_frames += frames
                    return True
            if state:
                self.dropped_states += 1
            else:
                self.dropped_batches += 1
                self.dropped_frames += frames
            return False

    def counts(self) -> dict[str, int]:
        """What was dropped: ``frames``, the ``batches`` (of frames, or measured samples) that
        held them, and ``states``."""
        return {
            "frames": self.dropped_frames,
            "batches": self.dropped_batches,
            "states": self.dropped_states,
        }

    def close(self) -> None:
        self.sock.close()


def receive(sock: socket.socket, timeout: float) -> Message | None:
    """The next message on the view's end (None when none came within ``timeout``).

    EOFError when the bench's end has closed."""
    sock.settimeout(timeout)
    try:
        data = sock.recv(RECEIVE_MAX)
    except TimeoutError:
        return None
    if not data:
        raise EOFError("the bench's end of the data channel has closed")
    message: Message = pickle.loads(data)  # noqa: S301 - our own child's pair
    return message
