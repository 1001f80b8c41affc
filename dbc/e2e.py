"""End-to-end protection of the cyclic frames, as the database's comment defines it.

The layout is that of AUTOSAR E2E profile 11 with the data id in both-bytes mode:

* byte 0: CRC-8 SAE J1850 (polynomial 0x1D, start value 0xFF, final XOR 0xFF)
  over the 16-bit data id (low byte, then high byte) followed by bytes 1..DLC-1;
* low nibble of byte 1: a 4-bit alive counter, one more (mod 16) per frame sent;
  the high nibble of byte 1 belongs to signals.

The CRC is AUTOSAR's ``Crc_CalculateCRC8`` as the ``autosar-e2e`` package
implements it (its start and final values are SAE J1850's 0xFF; profile 11
proper starts from 0x00, so this is profile 11's layout, not its exact CRC).

:class:`Receiver` is the receiving side of one message: the alive-counter
rule of every node that takes a protected frame (the plant here; the
firmware through its twin).  The rule, per period (docs/firmware.md, "E2E
and validation"):

* each frame of the period, in arrival order: length, then CRC (a failure
  tells nothing about the sender's sequence: counted, nothing else);
* then the alive counter against the reference, the counter of the last
  accepted frame, ``delta = (counter - reference) mod 16``.  The sender
  counts one per period, so the counter must advance with time: the
  period's frames so far, this one included, must have advanced it by the
  periods elapsed since the last accepted frame was due, or by one less (a
  frame up to one period late).  The reference's own lateness counts: after a
  frame taken a period late, the next frame is measured from the period that
  frame was due in, so an on-time frame after a late one is on time, and a
  frame is used exactly when it is at most one period late.  That is
  MaxDeltaCounter bounded by time, at most :data:`MAX_DELTA_COUNTER`.  Ahead
  of time is a replay or a frame out of order; behind it is stale (delayed)
  data: both refused (``counter``);
* ``delta = 0``: a repetition.  An exact duplicate of the reference is only
  counted; a *different* payload under the reference's counter means one of
  the two is not genuine (a frame 16 frames old, a corrupted sender), and if
  the reference was accepted in this period, nothing of this period is used;
* a refused frame never moves the reference (AUTOSAR's profile check
  resynchronises on a wrong sequence; that lets a replayed pair through);
* after power-on the first frame with a good CRC is accepted as it is, and
  the frames after it in its period that continue its sequence (the newest
  :data:`ACCEPT_MAX` of them kept); the newest is taken as on time (had
  the periods before the first frame counted, a node that took two frames
  in its first period held the stream a period late from then on, and
  refused the next frame that came a period late as stale);
  after the receiver's timeout (:meth:`Receiver.lost`, the node's own
  rule) the first such frame only re-establishes the reference and the
  next one in sequence is the first used (a frozen counter never is).

The firmware keeps its own table-driven twins of the CRC and of this rule
(``firmware_model.e2e``), tested equal to this module.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from functools import cache

import numpy as np
from e2e.crc import calculate_crc8

MAX_DELTA_COUNTER = 14
"""Largest alive-counter step ever accepted: beyond it a 4-bit counter wraps into doubt.

The step that is accepted is bounded by time first (the module docstring)."""

ACCEPT_MAX = 3
"""Frames one period can accept: the first after power-on and two more in sequence, or two
in step with time (one a period late, the next on time).  The firmware's C keeps this many."""

REASONS = ("length", "crc", "counter")
"""Why :meth:`Receiver.period` refused a frame, as the nodes count it."""

# receiver states (the firmware's twin uses the same values)
SYNC_POWER_ON = 0
SYNC_NO_DATA = 1
SYNC_OK = 2


@cache
def _after_data_id(data_id: int) -> int:
    """The CRC's running value after the data id's two bytes (the start of every frame's CRC)."""
    return int(calculate_crc8(bytes((data_id & 0xFF, (data_id >> 8) & 0xFF))))


def crc8(data_id: int, data: bytes | bytearray) -> int:
    """The CRC of a frame: over ``[data_id & 0xFF, data_id >> 8]`` and ``data[1:]``.

    Computed in two calls of the library's CRC (AUTOSAR's ``first_call``
    sequence): the data id's part once per data id, then the frame's bytes.
    """
    # the C function takes any bytes-like object (its docstring), its stub says bytes
    return calculate_crc8(data[1:], _after_data_id(data_id), False)  # type: ignore[arg-type]


def protect(data_id: int, data: bytearray, counter: int) -> None:
    """Write the alive counter (low nibble of byte 1, high nibble kept), then the CRC in byte 0."""
    data[1] = (data[1] & 0xF0) | (counter & 0x0F)
    data[0] = crc8(data_id, data)


def check(data_id: int, data: bytes | bytearray) -> bool:
    """True if byte 0 holds the CRC of the rest of the frame (the counter is the receiver's)."""
    return len(data) >= 2 and data[0] == crc8(data_id, data)


@cache
def _crc_table() -> np.ndarray:
    """The CRC's byte step from the library: entry ``r`` is the register after one byte ``r``.

    AUTOSAR's CRC continued from a previous result ``s`` (``first_call`` False)
    starts its register at ``s ^ 0xFF`` and ends with ``^ 0xFF``, so from
    ``s = 0xFF`` (register 0) one byte ``b`` gives ``table[b] ^ 0xFF``.
    """
    return np.array(
        [calculate_crc8(bytes((b,)), 0xFF, False) ^ 0xFF for b in range(256)], dtype=np.uint8
    )


def crc_table() -> np.ndarray:
    """The CRC's byte step (:func:`_crc_table`, from the library), for :func:`protect_in`."""
    return _crc_table()


def crc_start(data_id: int) -> int:
    """The register :func:`protect_in` starts a frame's CRC from (the data id's bytes in)."""
    return _after_data_id(data_id) ^ 0xFF


# functions of integers and byte arrays: the compiled bench loop (host/bench/kernel_loop.py)
# compiles these same functions
def crc_in(table: np.ndarray, start: int, buf: np.ndarray, at: int, length: int) -> int:
    """:func:`crc8` of the ``length``-byte frame at ``buf[at:]``, through the byte step ``table``.

    ``table``: :func:`crc_table`; ``start``: :func:`crc_start` of the frame's data id.
    """
    reg = start
    for j in range(at + 1, at + length):
        reg = table[reg ^ buf[j]]
    return reg ^ 0xFF


def protect_in(
    table: np.ndarray, start: int, buf: np.ndarray, at: int, length: int, counter: int
) -> None:
    """:func:`protect` of the frame at ``buf[at:]``: its alive counter, then its CRC."""
    buf[at + 1] = (buf[at + 1] & 0xF0) | (counter & 0x0F)
    buf[at] = crc_in(table, start, buf, at, length)


def check_many(data_id: int, frames: Sequence[bytes]) -> np.ndarray:
    """:func:`check` of many frames of one length at once: a bool array, frame by frame.

    The same CRC, one byte position of every frame per step (a trace's analysis
    checks every periodic frame it decodes).
    """
    if not frames:
        return np.zeros(0, dtype=bool)
    length = len(frames[0])
    if length < 2 or any(len(f) != length for f in frames):
        raise ValueError("check_many takes frames of one length, at least 2 bytes")
    data = np.frombuffer(b"".join(frames), dtype=np.uint8).reshape(len(frames), length)
    return check_rows(data_id, data)


def check_rows(data_id: int, data: np.ndarray) -> np.ndarray:
    """:func:`check` of each row of a ``uint8`` array (one frame of one length per row)."""
    table = _crc_table()
    reg = np.full(len(data), _after_data_id(data_id) ^ 0xFF, dtype=np.uint8)
    for j in range(1, data.shape[1]):
        reg = table[reg ^ data[:, j]]
    return np.asarray((reg ^ 0xFF) == data[:, 0])


def counter(data: bytes | bytearray) -> int:
    """The alive counter of a protected frame."""
    return data[1] & 0x0F


class Receiver:
    """The E2E receiver of one message: length, CRC and the alive-counter rule, per period.

    Parameters
    ----------
    data_id : int
        The message's E2E data id.
    length : int
        Its DLC; any other length is refused.

    Call :meth:`period` once per period of the receiving node (also with no
    frames: the periods count), and :meth:`lost` when the node's timeout
    for this message expires.
    """

    def __init__(self, data_id: int, length: int) -> None:
        self.data_id = data_id
        self.length = length
        self.reset()

    def reset(self) -> None:
        """Power-on: no reference; the first frame with a good CRC is accepted."""
        self.sync = SYNC_POWER_ON
        self._ref: int | None = None
        self._ref_data = b""
        self._since = 0

    def lost(self) -> None:
        """The message timed out: the next good frame only re-establishes the reference."""
        self.sync = SYNC_NO_DATA
        self._ref = None

    def period(
        self, frames: Iterable[bytes], new_period: bool = True
    ) -> tuple[list[bytes], list[str]]:
        """Check one period's frames (oldest first).

        Returns the accepted payloads, oldest first (the newest is the
        period's data), and one reason of :data:`REASONS` per refused frame.
        ``new_period`` False: a second check in the period that had one (a
        node that steps on each frame as well as on a timer); the age does
        not count on.
        """
        if new_period:
            self._since = min(self._since + 1, 255)
        accepted: list[bytes] = []
        refused: list[str] = []
        advance = 0
        late = 0  # periods the newest accepted frame was late (0 or 1)
        ref_now = False  # the reference was accepted in this period
        first = False  # this period took the first frame after power-on
        for data in (bytes(f) for f in frames):
            if len(data) != self.length:
                refused.append("length")
                continue
            if not check(self.data_id, data):
                refused.append("crc")
                continue
            c = counter(data)
            if self.sync == SYNC_POWER_ON:
                self.sync = SYNC_OK
                self._ref, self._ref_data = c, data
                accepted.append(data)
                ref_now = first = True
                continue
            if self._ref is None:  # no data: this frame is the new reference, not used
                self._candidate(c, data)
                refused.append("counter")
                continue
            delta = (c - self._ref) & 0x0F
            if delta == 0:
                refused.append("counter")
                if ref_now and data != self._ref_data:  # two payloads under one counter
                    refused += ["counter"] * len(accepted)
                    accepted.clear()
                    ref_now = False
                continue
            if first:  # after the first frame, its period's frames in sequence; the newest on time
                if delta != 1:
                    refused.append("counter")
                    continue
                if len(accepted) == ACCEPT_MAX:  # the newest kept: the oldest goes
                    accepted.pop(0)
                    refused.append("counter")
                self._ref, self._ref_data = c, data
                accepted.append(data)
                ref_now = True
                continue
            total = advance + delta
            if delta > MAX_DELTA_COUNTER or not self._since - 1 <= total <= self._since:
                refused.append("counter")  # ahead of time, or behind it
                if self.sync == SYNC_NO_DATA:  # still looking for a pair in sequence
                    self._candidate(c, data)
                continue
            advance = total
            late = self._since - total
            self.sync = SYNC_OK
            self._ref, self._ref_data = c, data
            accepted.append(data)
            ref_now = True
        if accepted:
            # the age of the reference from the period it was due in, not from its arrival
            self._since = late
        return accepted, refused

    def _candidate(self, c: int, data: bytes) -> None:
        """A frame that only re-establishes the reference, taken as on time.

        Its lateness is not known; taken as none, a later frame shows whether it
        was late (an on-time frame then looks ahead, is refused and becomes the
        candidate in its turn), and stale data is never taken as fresh.
        """
        self._ref, self._ref_data, self._since = c, data, 0
