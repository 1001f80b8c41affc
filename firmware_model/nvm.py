"""Non-volatile calibration image: byte format with a CRC, encode and decode.

Layout (little-endian)::

    offset  size  field
    0       4     magic b"PNVM"
    4       2     format version (1)
    6       2     payload length = CAL_SIZE
    8       4     layout id: CRC-32 of the parameter table's names, offsets, types
    12      n     calibration image (firmware_model.params.pack_image)
    12+n    4     CRC-32 (IEEE 802.3, as zlib.crc32) of bytes [0, 12+n)

:func:`decode` never raises: a missing, short, corrupt, foreign or
out-of-date image (another table layout) or one whose set fails
:func:`firmware_model.calibration.validate` gives the default set plus
:data:`firmware_model.calibration.FAULT_NVM`, with a one-line reason.
The file I/O (atomic write) lives in :mod:`host.nodes.xcp_adapter`.

Pure: standard library only, integers only, no I/O.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from firmware_model.calibration import FAULT_NVM, validate
from firmware_model.params import CAL_SIZE, PARAMS, Params, default_params, pack_image, unpack_image

MAGIC = b"PNVM"
VERSION = 1
_HEADER = struct.Struct("<4sHHI")
HEADER_SIZE = _HEADER.size
IMAGE_SIZE = HEADER_SIZE + CAL_SIZE + 4


def _crc32_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        c = byte
        for _ in range(8):
            c = (c >> 1) ^ (0xEDB8_8320 & -(c & 1))
        table.append(c)
    return tuple(table)


CRC32_TABLE: tuple[int, ...] = _crc32_table()
"""256-entry table of the reflected CRC-32, as the MCU keeps it in flash (1 KiB)."""


def crc32(data: bytes | bytearray | memoryview, crc: int = 0) -> int:
    """CRC-32/ISO-HDLC (poly 0x04C11DB7 reflected = 0xEDB88320, init and xorout 0xFFFFFFFF).

    Table-driven, byte at a time, as the MCU's C does it; a deliberate twin of
    ``zlib.crc32`` (which the host uses), tested equal to it.  ``crc``
    continues a previous result.
    """
    t = CRC32_TABLE
    c = crc ^ 0xFFFF_FFFF
    for byte in bytes(data):
        c = t[(c ^ byte) & 0xFF] ^ (c >> 8)
    return c ^ 0xFFFF_FFFF


def layout_id() -> int:
    """CRC-32 of the table layout: changes when a row is added, moved or retyped."""
    text = ";".join(f"{p.name}@{p.offset}:{p.ctype}" for p in PARAMS)
    return crc32(text.encode("ascii"))


def encode(values: Params) -> bytes:
    """NVM image of ``values`` (the active set)."""
    body = _HEADER.pack(MAGIC, VERSION, CAL_SIZE, layout_id()) + bytes(pack_image(values))
    return body + struct.pack("<I", crc32(body))


@dataclass(frozen=True, slots=True)
class NvmLoad:
    """Result of reading an NVM image at firmware start."""

    params: Params
    fault_flags: int
    reason: str
    """"ok", or why the defaults are in use."""

    @property
    def ok(self) -> bool:
        return self.fault_flags == 0


def _defaults(reason: str) -> NvmLoad:
    return NvmLoad(default_params(), FAULT_NVM, reason)


def decode(data: bytes | bytearray | None) -> NvmLoad:
    """Decode an image; ``None`` means no image exists.  Never raises."""
    if data is None:
        return _defaults("NVM image missing")
    data = bytes(data)
    if len(data) != IMAGE_SIZE:
        return _defaults(f"NVM image is {len(data)} bytes, expected {IMAGE_SIZE}")
    magic, version, size, layout = _HEADER.unpack_from(data, 0)
    if magic != MAGIC:
        return _defaults("NVM image has no PNVM magic")
    (stored_crc,) = struct.unpack_from("<I", data, IMAGE_SIZE - 4)
    if crc32(data[: IMAGE_SIZE - 4]) != stored_crc:
        return _defaults("NVM image CRC mismatch")
    if version != VERSION or size != CAL_SIZE or layout != layout_id():
        return _defaults("NVM image written for another parameter table layout")
    values = unpack_image(data[HEADER_SIZE : HEADER_SIZE + CAL_SIZE])
    bad = validate(values)
    if bad is not None:
        return _defaults(f"NVM image holds an invalid set ({bad})")
    return NvmLoad(values, 0, "ok")
