"""End-to-end protection of the cyclic frames (see the DBC's database comment).

Profile, in the style of AUTOSAR E2E profile 11 with the data id in both-bytes mode:

* CRC-8 SAE J1850: polynomial 0x1D, initial value 0xFF, final XOR 0xFF, not reflected;
* computed over the 16-bit data id (low byte, then high byte) followed by frame bytes
  1..DLC-1, and stored in byte 0;
* a 4-bit alive counter in the low nibble of byte 1, incremented by one (mod 16) per
  transmission; the high nibble of byte 1 belongs to signals.

:func:`check` verifies the CRC only; :class:`Receiver` is the receiver's alive-counter
rule, once per period (docs/firmware.md, "E2E and validation").  Both are twins of
the protocol layer's (``dbc.e2e``: the CRC by the autosar-e2e package, the
receiver written for the host and the plant), tested equal in
tests/firmware_model/test_protocol_twin.py.  Pure: standard library only, integers only.
"""

from __future__ import annotations

CRC8_POLY = 0x1D
CRC8_INIT = 0xFF
CRC8_XOROUT = 0xFF


def _make_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ CRC8_POLY) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


CRC8_TABLE: tuple[int, ...] = _make_table()
"""256-entry lookup table, as the MCU keeps it in flash (256 bytes)."""


def crc8(data_id: int, data: bytes | bytearray) -> int:
    """CRC-8 SAE J1850 over ``[data_id & 0xFF, data_id >> 8] + data[1:]``.

    Parameters
    ----------
    data_id : int, 0..65535
        E2E data id of the frame (attribute E2EDataId, equal to the frame id here).
    data : bytes
        The whole frame payload; byte 0 (the CRC itself) is skipped.
    """
    t = CRC8_TABLE
    crc = t[CRC8_INIT ^ (data_id & 0xFF)]
    crc = t[crc ^ ((data_id >> 8) & 0xFF)]
    for b in data[1:]:
        crc = t[crc ^ b]
    return crc ^ CRC8_XOROUT


def protect(data_id: int, data: bytearray, counter: int) -> None:
    """Write the alive counter (low nibble of byte 1, high nibble kept), then the CRC in byte 0."""
    data[1] = (data[1] & 0xF0) | (counter & 0x0F)
    data[0] = crc8(data_id, data)


def check(data_id: int, data: bytes | bytearray) -> bool:
    """True if byte 0 holds the CRC of the rest of the frame (counter not judged here)."""
    return len(data) >= 2 and data[0] == crc8(data_id, data)


COUNTER_MAX_DELTA = 14
"""Largest alive-counter step ever accepted (beyond it a 4-bit counter wraps into doubt);
the accepted step is bounded by the periods elapsed first."""

# rejection reasons of the E2E checks (the first three of the node's REJECT_REASONS)
REJ_LENGTH = 0
REJ_CRC = 1
REJ_COUNTER = 2

# receiver states
SYNC_POWER_ON = 0
"""After reset: the first frame with a good CRC is accepted as it is."""
SYNC_NO_DATA = 1
"""After the message's timeout: a good frame only re-establishes the reference."""
SYNC_OK = 2
"""In sequence: a frame is accepted when its counter advanced with the periods elapsed."""

COUNTER_AGE_MAX = 255
ACCEPT_MAX = 3
"""Frames one period can accept (the C's buffer): see ``dbc.e2e.ACCEPT_MAX``."""


class Receiver:
    """Alive-counter receiver of one message, checked once per period (the C struct + step).

    State: the reference counter (last accepted frame's, -1 when none) and its
    payload, and the reference's age in periods (``since``, uint8: the periods
    since it was accepted, one more when it came a period late).
    :meth:`period` takes the period's frames oldest first and returns the
    accepted payloads oldest first and one REJ_* code per refused frame; see
    the module docstring of ``dbc.e2e`` for the rule, which this mirrors step
    for step.
    """

    __slots__ = ("data_id", "length", "sync", "ref", "ref_data", "since")

    def __init__(self, data_id: int, length: int) -> None:
        self.data_id = data_id
        self.length = length
        self.sync = SYNC_POWER_ON
        self.ref = -1
        self.ref_data = b""
        self.since = 0

    def reset(self) -> None:
        """Power-on state."""
        self.sync = SYNC_POWER_ON
        self.ref = -1
        self.ref_data = b""
        self.since = 0

    def lost(self) -> None:
        """The node's timeout for this message expired."""
        self.sync = SYNC_NO_DATA
        self.ref = -1

    def period(self, frames: list[bytes], new_period: bool = True) -> tuple[list[bytes], list[int]]:
        """One tick's frames, oldest first -> (accepted payloads, REJ_* codes).

        ``new_period`` False: a second tick in the period that had one (the
        frame trigger's position after its watchdog); the age does not count on.
        """
        if new_period and self.since < COUNTER_AGE_MAX:
            self.since += 1
        accepted: list[bytes] = []
        refused: list[int] = []
        advance = 0
        late = 0  # periods the newest accepted frame was late (0 or 1)
        ref_now = False
        first = False  # this period took the first frame after power-on
        for data in frames:
            if len(data) != self.length:
                refused.append(REJ_LENGTH)
                continue
            if data[0] != crc8(self.data_id, data):
                refused.append(REJ_CRC)
                continue
            c = data[1] & 0x0F
            if self.sync == SYNC_POWER_ON:
                self.sync = SYNC_OK
                self.ref = c
                self.ref_data = data
                accepted.append(data)
                ref_now = True
                first = True
                continue
            if self.ref < 0:  # no data: the new reference, not used
                self._candidate(c, data)
                refused.append(REJ_COUNTER)
                continue
            delta = (c - self.ref) & 0x0F
            if delta == 0:
                refused.append(REJ_COUNTER)
                if ref_now and data != self.ref_data:  # two payloads under one counter
                    refused.extend([REJ_COUNTER] * len(accepted))
                    accepted = []
                    ref_now = False
                continue
            if first:  # after the first frame, its period's frames in sequence; the newest on time
                if delta != 1:
                    refused.append(REJ_COUNTER)
                    continue
                if len(accepted) == ACCEPT_MAX:  # the newest kept: the oldest goes
                    accepted.pop(0)
                    refused.append(REJ_COUNTER)
                self.ref = c
                self.ref_data = data
                accepted.append(data)
                ref_now = True
                continue
            total = advance + delta
            if delta > COUNTER_MAX_DELTA or total > self.since or total < self.since - 1:
                refused.append(REJ_COUNTER)  # ahead of time, or behind it
                if self.sync == SYNC_NO_DATA:
                    self._candidate(c, data)
                continue
            advance = total
            late = self.since - total
            self.sync = SYNC_OK
            self.ref = c
            self.ref_data = data
            accepted.append(data)
            ref_now = True
        if accepted:
            self.since = late  # the reference's age from the period it was due in
        return accepted, refused

    def _candidate(self, c: int, data: bytes) -> None:
        self.ref = c
        self.ref_data = data
        self.since = 0  # taken as on time (dbc.e2e.Receiver._candidate)
