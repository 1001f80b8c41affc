"""End-to-end protection of the cyclic frames, as the database's comment defines it.

The layout is that of AUTOSAR E2E profile 11 with the data id in both-bytes mode:

* byte 0: CRC-8 SAE J1850 (polynomial 0x1D, start value 0xFF, final XOR 0xFF)
  over the 16-bit data id (low byte, then high byte) followed by bytes 1..DLC-1;
* low nibble of byte 1: a 4-bit alive counter, one more (mod 16) per frame sent;
  the high nibble of byte 1 belongs to signals.

The CRC is AUTOSAR's ``Crc_CalculateCRC8`` as the ``autosar-e2e`` package
implements it (its start and final values are SAE J1850's 0xFF; profile 11
proper starts from 0x00, so this is profile 11's layout, not its exact CRC).
The firmware keeps its own table-driven twin (``firmware_model.e2e``), tested
equal to this one.
"""

from __future__ import annotations

from functools import cache

from e2e.crc import calculate_crc8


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


def counter(data: bytes | bytearray) -> int:
    """The alive counter of a protected frame."""
    return data[1] & 0x0F
