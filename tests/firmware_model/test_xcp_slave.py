"""XCP slave protocol logic, packet by packet, without a bus."""

from __future__ import annotations

import struct
import zlib

import pytest

from firmware_model import xcp_slave as xs
from firmware_model.calibration import Calibration, CommitState, Rule, StoreState, param_index
from firmware_model.params import CAL_BASE_ADDR, CAL_SIZE, PARAM_BY_NAME, pack_image
from firmware_model.xcp_slave import XcpSlave

Q16 = 1 << 16


@pytest.fixture(autouse=True, params=["model", "c-twin"])
def _implementation(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every sequence below on the model alone, and on the model and the C firmware's slave
    at once (tests/helpers/c_twin.py: each response and both pages compared after every command)."""
    if request.param == "c-twin":
        from tests.helpers.c_twin import TwinCalibration, TwinSlave

        monkeypatch.setitem(globals(), "XcpSlave", TwinSlave)
        monkeypatch.setitem(globals(), "Calibration", TwinCalibration)


OK = bytes([0xFF])


def err(code: xs.Err, extra: bytes = b"") -> bytes:
    return bytes([0xFE, code]) + extra


def set_mta(addr: int) -> bytes:
    return bytes([0xF6, 0, 0, 0]) + struct.pack("<I", addr)


def short_upload(n: int, addr: int) -> bytes:
    return bytes([0xF4, n, 0, 0]) + struct.pack("<I", addr)


def download(data: bytes) -> bytes:
    return bytes([0xF0, len(data)]) + data


COPY_COMMIT = bytes([0xE4, 0, 1, 0, 0])


def connected(locked: bool = False) -> XcpSlave:
    s = XcpSlave(Calibration(), locked=locked)
    assert s.handle(b"\xff\x00")[0] == 0xFF
    return s


def unlock(s: XcpSlave) -> None:
    seed_res = s.handle(bytes([0xF8, 0, xs.RESOURCE_CALPAG]))
    assert seed_res[:2] == bytes([0xFF, 4])
    key = xs.compute_key(seed_res[2:6])
    assert s.handle(bytes([0xF7, 4]) + key) == bytes([0xFF, 0])


def test_silent_until_connect() -> None:
    s = XcpSlave(Calibration())
    assert s.handle(bytes([0xFD])) is None
    assert s.handle(short_upload(4, CAL_BASE_ADDR)) is None


def test_connect_response_layout() -> None:
    s = XcpSlave(Calibration())
    res = s.handle(b"\xff\x00")
    assert res == bytes([0xFF, 0x05, 0x80, 8, 8, 0, 1, 1])  # CAL/PAG + DAQ, Intel, byte AG, 8/8


def test_a_slave_without_daq_announces_calpag_alone() -> None:
    s = XcpSlave(Calibration(), daq=False)
    assert s.handle(b"\xff\x00") == bytes([0xFF, 0x01, 0x80, 8, 8, 0, 1, 1])
    assert s.handle(bytes([0xDA])) == err(xs.Err.CMD_UNKNOWN)  # GET_DAQ_PROCESSOR_INFO


def test_get_status_shows_calpag_locked_by_default() -> None:
    s = connected(locked=True)
    assert s.handle(bytes([0xFD])) == bytes([0xFF, 0, 0x01, 0, 0, 0])


def test_synch_answers_err_cmd_synch() -> None:
    assert connected().handle(bytes([0xFC])) == err(xs.Err.CMD_SYNCH)


def test_unknown_command_answers_err_cmd_unknown() -> None:
    s = connected()
    for code in (0xFA, 0xEF, 0xD0, 0xC0):  # GET_ID, DOWNLOAD_NEXT, PROGRAM_START, extended
        assert s.handle(bytes([code, 0, 0, 0, 0, 0, 0, 0])) == err(xs.Err.CMD_UNKNOWN)


def test_short_command_answers_err_cmd_syntax() -> None:
    s = connected()
    assert s.handle(bytes([0xF6, 0, 0])) == err(xs.Err.CMD_SYNTAX)
    assert s.handle(bytes([0xF0, 4, 1, 2])) == err(xs.Err.CMD_SYNTAX)


def test_upload_reads_every_parameter_at_its_address() -> None:
    s = connected()
    img = bytes(pack_image(s.calibration.active()))
    for p in PARAM_BY_NAME.values():
        assert s.handle(short_upload(p.size, p.address)) == OK + img[p.offset : p.offset + p.size]


def test_upload_advances_the_mta() -> None:
    s = connected()
    img = bytes(pack_image(s.calibration.active()))
    assert s.handle(set_mta(CAL_BASE_ADDR)) == OK
    assert s.handle(bytes([0xF5, 7])) == OK + img[:7]
    assert s.handle(bytes([0xF5, 7])) == OK + img[7:14]


def test_upload_outside_memory_is_access_denied_and_too_long_out_of_range() -> None:
    s = connected()
    assert s.handle(short_upload(4, CAL_BASE_ADDR + CAL_SIZE - 2)) == err(xs.Err.ACCESS_DENIED)
    assert s.handle(short_upload(4, 0x0800_0000)) == err(xs.Err.ACCESS_DENIED)
    assert s.handle(short_upload(8, CAL_BASE_ADDR)) == err(xs.Err.OUT_OF_RANGE)


def test_download_while_locked_is_access_locked_and_changes_nothing() -> None:
    s = connected(locked=True)
    before = s.calibration.read(1, 0, CAL_SIZE)
    s.handle(set_mta(CAL_BASE_ADDR))
    assert s.handle(download(b"\x00\x00\x00\x00")) == err(xs.Err.ACCESS_LOCKED)
    assert s.handle(COPY_COMMIT) == err(xs.Err.ACCESS_LOCKED)
    assert s.calibration.read(1, 0, CAL_SIZE) == before


def test_wrong_key_is_access_locked_and_disconnects() -> None:
    s = connected(locked=True)
    s.handle(bytes([0xF8, 0, 1]))
    assert s.handle(bytes([0xF7, 4, 0, 0, 0, 0])) == err(xs.Err.ACCESS_LOCKED)
    assert not s.connected
    assert s.handle(bytes([0xFD])) is None


def test_unlock_without_seed_is_sequence_error() -> None:
    assert connected(locked=True).handle(bytes([0xF7, 4, 0, 0, 0, 0])) == err(xs.Err.SEQUENCE)


def test_seed_differs_between_requests_and_unlock_works() -> None:
    s = connected(locked=True)
    a = s.handle(bytes([0xF8, 0, 1]))
    b = s.handle(bytes([0xF8, 0, 1]))
    assert a != b
    unlock(s)
    assert s.handle(bytes([0xF8, 0, 1])) == bytes([0xFF, 0])  # unlocked: zero-length seed


def test_protection_is_restored_at_each_connect() -> None:
    s = connected(locked=True)
    unlock(s)
    s.handle(bytes([0xFE]))
    s.handle(b"\xff\x00")
    assert s.handle(bytes([0xFD]))[2] == 0x01


def test_download_writes_the_working_page_only() -> None:
    s = connected()
    kp = PARAM_BY_NAME["pid_kp_q16"]
    s.handle(set_mta(kp.address))
    assert s.handle(download(struct.pack("<i", 123 * Q16))) == OK
    assert s.calibration.read(1, kp.offset, 4) == struct.pack("<i", 123 * Q16)
    assert s.calibration.active().pid_kp_q16 == 100 * Q16


def test_repeated_download_after_set_mta_writes_the_same_bytes() -> None:
    # pyxcp's timeout handling: SYNCH, SET_MTA(same address), DOWNLOAD again.
    s = connected()
    kp = PARAM_BY_NAME["pid_kp_q16"]
    frame = download(struct.pack("<i", 77 * Q16))
    s.handle(set_mta(kp.address))
    s.handle(frame)
    after_first = s.calibration.read(1, 0, CAL_SIZE)
    s.handle(bytes([0xFC]))
    s.handle(set_mta(kp.address))
    s.handle(frame)
    assert s.calibration.read(1, 0, CAL_SIZE) == after_first


def test_active_page_and_status_block_are_write_protected() -> None:
    s = connected()
    assert s.handle(bytes([0xEB, 0x02, 0, 0])) == OK  # XCP accesses page 0
    s.handle(set_mta(CAL_BASE_ADDR))
    assert s.handle(download(b"\x01")) == err(xs.Err.WRITE_PROTECTED)
    s.handle(bytes([0xEB, 0x02, 0, 1]))
    s.handle(set_mta(xs.STATUS_ADDR))
    assert s.handle(download(b"\x01")) == err(xs.Err.WRITE_PROTECTED)


def test_cal_page_commands() -> None:
    s = connected()
    assert s.handle(bytes([0xEA, 0x02, 0])) == bytes([0xFF, 0, 0, 1])  # XCP on working page
    assert s.handle(bytes([0xEA, 0x01, 0])) == bytes([0xFF, 0, 0, 0])  # ECU on active page
    assert s.handle(bytes([0xEB, 0x01, 0, 1])) == err(xs.Err.MODE_NOT_VALID)
    assert s.handle(bytes([0xEB, 0x02, 0, 2])) == err(xs.Err.PAGE_NOT_VALID)
    assert s.handle(bytes([0xEB, 0x02, 1, 0])) == err(xs.Err.SEGMENT_NOT_VALID)
    assert s.handle(bytes([0xE9])) == bytes([0xFF, 1, 0])


def test_commit_of_a_valid_set_waits_for_the_tick() -> None:
    s = connected()
    kp = PARAM_BY_NAME["pid_kp_q16"]
    s.handle(set_mta(kp.address))
    s.handle(download(struct.pack("<i", 250 * Q16)))
    assert s.handle(COPY_COMMIT) == OK
    assert s.calibration.active().pid_kp_q16 == 100 * Q16
    assert s.handle(short_upload(1, xs.STATUS_ADDR)) == bytes([0xFF, CommitState.PENDING])
    assert s.calibration.take_commit().pid_kp_q16 == 250 * Q16
    assert s.handle(short_upload(1, xs.STATUS_ADDR)) == bytes([0xFF, CommitState.APPLIED])


def test_rejected_commit_answers_out_of_range_with_rule_and_row() -> None:
    s = connected()
    m0 = PARAM_BY_NAME["ilc_m0_q16"]
    s.handle(set_mta(m0.address))
    s.handle(download(struct.pack("<i", 0)))
    assert s.handle(COPY_COMMIT) == err(
        xs.Err.OUT_OF_RANGE, bytes([Rule.RHO, param_index("ilc_m0_q16")])
    )
    assert s.calibration.take_commit() is None


def test_connect_reloads_the_working_page_from_the_active_one() -> None:
    s = connected()
    kp = PARAM_BY_NAME["pid_kp_q16"]
    s.handle(set_mta(kp.address))
    s.handle(download(struct.pack("<i", 1)))
    s.handle(bytes([0xFE]))
    s.handle(b"\xff\x00")
    assert s.calibration.read(1, 0, CAL_SIZE) == s.calibration.read(0, 0, CAL_SIZE)


def test_copy_active_to_working_discards_edits() -> None:
    s = connected()
    s.handle(set_mta(CAL_BASE_ADDR))
    s.handle(download(b"\x00"))
    assert s.handle(bytes([0xE4, 0, 0, 0, 1])) == OK
    assert s.calibration.read(1, 0, CAL_SIZE) == s.calibration.read(0, 0, CAL_SIZE)


def test_build_checksum_is_crc32_of_the_block() -> None:
    s = connected()
    s.handle(set_mta(CAL_BASE_ADDR))
    res = s.handle(bytes([0xF3, 0, 0, 0]) + struct.pack("<I", CAL_SIZE))
    assert res[:4] == bytes([0xFF, xs.CHECKSUM_XCP_CRC_32, 0, 0])
    assert struct.unpack("<I", res[4:])[0] == zlib.crc32(s.calibration.read(1, 0, CAL_SIZE))


def test_set_request_store_cal_is_shown_in_get_status() -> None:
    s = connected()
    assert s.handle(bytes([0xF9, 0x01, 0, 0])) == OK
    assert s.handle(bytes([0xFD]))[1] & xs.SESSION_STORE_CAL_REQ
    assert s.calibration.take_store() == s.calibration.active()
    # the request stays pending until the NVM side says how the store ended
    assert s.handle(bytes([0xFD]))[1] & xs.SESSION_STORE_CAL_REQ
    s.calibration.store_done()
    assert not s.handle(bytes([0xFD]))[1] & xs.SESSION_STORE_CAL_REQ
    assert s.calibration.status_image()[8] == StoreState.STORED
    assert s.handle(bytes([0xF9, 0x02, 0, 0])) == err(xs.Err.OUT_OF_RANGE)  # no DAQ


def test_seed_state_must_be_nonzero() -> None:
    with pytest.raises(ValueError):
        XcpSlave(Calibration(), seed_state=0)


@pytest.mark.parametrize("offset", [0x26, 0x27, 0x2D, 0x2E, 0x2F])
def test_padding_of_the_calibration_struct_is_not_writable(offset) -> None:
    """Probe (issue 12, finding 3): a DOWNLOAD into the padding was acknowledged and, once
    committed, made every later read-back differ until the firmware restarted."""
    s = connected()
    before = s.calibration.read(1, 0, CAL_SIZE)
    assert s.handle(set_mta(CAL_BASE_ADDR + offset)) == OK
    assert s.handle(download(b"\xaa")) == err(xs.Err.ACCESS_DENIED)
    assert s.handle(set_mta(CAL_BASE_ADDR + offset - 1)) == OK
    assert s.handle(download(b"\x05\xaa")) == err(xs.Err.ACCESS_DENIED)  # straddling: nothing
    assert s.calibration.read(1, 0, CAL_SIZE) == before
    assert s.handle(COPY_COMMIT) == OK
    s.calibration.take_commit()
    assert s.calibration.read(0, 0, CAL_SIZE) == bytes(pack_image(s.calibration.active()))


def test_padding_offsets_are_the_bytes_no_parameter_covers() -> None:
    from firmware_model.params import PADDING_OFFSETS, PARAMS

    covered = {o for p in PARAMS for o in range(p.offset, p.offset + p.size)}
    assert PADDING_OFFSETS == frozenset(range(CAL_SIZE)) - covered
    assert PADDING_OFFSETS == {0x26, 0x27, 0x2D, 0x2E, 0x2F}


def test_a_second_master_gets_no_answer_while_a_session_is_live() -> None:
    """Issue 12, finding 4: XCP on CAN is one master at a time (the ids are shared)."""
    ticks = [0]
    s = XcpSlave(Calibration(), locked=False, ticks=lambda: ticks[0])
    assert s.handle(b"\xff\x00")[0] == 0xFF
    assert s.handle(b"\xff\x00")[0] == 0xFF  # no command since: the same master's retry
    assert s.handle(bytes([0xFD]))[0] == 0xFF  # GET_STATUS: the session is in use
    assert s.handle(b"\xff\x00") is None  # another master's CONNECT: silence
    assert s.connects_refused == 1
    ticks[0] += xs.SESSION_IDLE_TICKS - 1
    assert s.handle(b"\xff\x00") is None
    ticks[0] += xs.SESSION_IDLE_TICKS  # the first master went quiet for 2 s: released
    assert s.handle(b"\xff\x00")[0] == 0xFF
    assert s.handle(bytes([0xFE])) == OK  # DISCONNECT
    assert s.handle(b"\xff\x00")[0] == 0xFF
