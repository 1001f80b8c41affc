"""End-to-end protection of the cyclic frames (see the DBC's database comment).

Profile, in the style of AUTOSAR E2E profile 11 with the data id in both-bytes mode:

* CRC-8 SAE J1850: polynomial 0x1D, initial value 0xFF, final XOR 0xFF, not reflected;
* computed over the 16-bit data id (low byte, then high byte) followed by frame bytes
  1..DLC-1, and stored in byte 0;
* a 4-bit alive counter in the low nibble of byte 1, incremented by one (mod 16) per
  transmission; the high nibble of byte 1 belongs to signals.

:func:`check` verifies the CRC only; the counter rule (repetition, jumps) belongs to
the receiver (``firmware_model.node``).  Pure: standard library only.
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
