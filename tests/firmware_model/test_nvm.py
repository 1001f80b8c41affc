"""NVM image: round trip, CRC, missing and corrupt images, atomic file write."""

from __future__ import annotations

import zlib

from hypothesis import given
from hypothesis import strategies as st

from firmware_model import nvm
from firmware_model.calibration import FAULT_NVM
from firmware_model.params import Params
from host.nodes.xcp_adapter import load_calibration, read_nvm, write_nvm_atomic

Q16 = 1 << 16
CUSTOM = Params(
    **{
        **Params().as_dict(),
        "pid_kp_q16": 150 * Q16,
        "u_max_mv": 11000,
        "ilc_m0_q16": 50 * Q16,
        "ilc_m1_q16": -40 * Q16,
    }
)


@given(st.binary(max_size=300))
def test_crc32_equals_zlib(data: bytes) -> None:
    assert nvm.crc32(data) == zlib.crc32(data)


def test_round_trip() -> None:
    load = nvm.decode(nvm.encode(CUSTOM))
    assert load.ok and load.reason == "ok"
    assert load.params == CUSTOM


def test_missing_image_gives_defaults_and_fault_bit2() -> None:
    load = nvm.decode(None)
    assert load.params == Params()
    assert load.fault_flags == FAULT_NVM


@given(st.data())
def test_any_single_bit_flip_gives_defaults_and_fault(data: st.DataObject) -> None:
    img = bytearray(nvm.encode(CUSTOM))
    bit = data.draw(st.integers(0, len(img) * 8 - 1))
    img[bit // 8] ^= 1 << (bit % 8)
    load = nvm.decode(bytes(img))
    assert load.params == Params()
    assert load.fault_flags == FAULT_NVM


@given(st.binary(max_size=nvm.IMAGE_SIZE + 8))
def test_arbitrary_bytes_never_crash(data: bytes) -> None:
    load = nvm.decode(data)
    assert load.fault_flags in (0, FAULT_NVM)


def test_truncated_image_is_reported_by_length() -> None:
    load = nvm.decode(nvm.encode(CUSTOM)[:-1])
    assert not load.ok and "bytes" in load.reason


def test_valid_crc_but_invalid_set_gives_defaults() -> None:
    # A correctly framed image whose set breaks eq. 52 (m0 = 0) must not be used.
    import struct

    from firmware_model.params import pack_image

    bad = Params(**{**Params().as_dict(), "ilc_m0_q16": 0})
    body = struct.pack("<4sHHI", nvm.MAGIC, nvm.VERSION, len(pack_image(bad)), nvm.layout_id())
    body += bytes(pack_image(bad))
    img = body + struct.pack("<I", nvm.crc32(body))
    load = nvm.decode(img)
    assert load.fault_flags == FAULT_NVM and "invalid set" in load.reason


def test_file_round_trip_and_firmware_start(tmp_path) -> None:
    path = tmp_path / "nvm" / "cal.bin"
    write_nvm_atomic(path, nvm.encode(CUSTOM))
    assert read_nvm(path).params == CUSTOM
    cal = load_calibration(path)
    assert cal.active() == CUSTOM and cal.fault_flags() == 0
    assert [p.name for p in path.parent.iterdir()] == ["cal.bin"]  # no temporary left


def test_firmware_start_with_missing_or_corrupt_file(tmp_path) -> None:
    cal = load_calibration(tmp_path / "absent.bin")
    assert cal.active() == Params() and cal.fault_flags() == FAULT_NVM
    corrupt = tmp_path / "corrupt.bin"
    corrupt.write_bytes(b"\x00" * 17)
    cal = load_calibration(corrupt)
    assert cal.active() == Params() and cal.fault_flags() == FAULT_NVM
    folder = tmp_path / "a_folder"
    folder.mkdir()
    assert load_calibration(folder).fault_flags() == FAULT_NVM  # unreadable, no crash
