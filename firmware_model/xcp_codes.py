"""XCP 1.x packet identifiers, command codes and error codes the firmware's slave uses.

Shared by the command handler (:mod:`firmware_model.xcp_slave`) and the DAQ
processor (:mod:`firmware_model.daq`); the C twin spells the same numbers in
``firmware_c/src/fw_xcp.c`` and ``fw_daq.c`` (tests hold them equal).

Pure: standard library only.
"""

from __future__ import annotations

from enum import IntEnum

PID_RES = 0xFF
PID_ERR = 0xFE


class Cmd(IntEnum):
    """Command codes implemented here (XCP 1.x)."""

    CONNECT = 0xFF
    DISCONNECT = 0xFE
    GET_STATUS = 0xFD
    SYNCH = 0xFC
    GET_COMM_MODE_INFO = 0xFB
    SET_REQUEST = 0xF9
    GET_SEED = 0xF8
    UNLOCK = 0xF7
    SET_MTA = 0xF6
    UPLOAD = 0xF5
    SHORT_UPLOAD = 0xF4
    BUILD_CHECKSUM = 0xF3
    DOWNLOAD = 0xF0
    SET_CAL_PAGE = 0xEB
    GET_CAL_PAGE = 0xEA
    GET_PAG_PROCESSOR_INFO = 0xE9
    COPY_CAL_PAGE = 0xE4
    # DAQ (the slave offers them when built with DAQ, firmware_model.daq)
    SET_DAQ_PTR = 0xE2
    WRITE_DAQ = 0xE1
    SET_DAQ_LIST_MODE = 0xE0
    GET_DAQ_LIST_MODE = 0xDF
    START_STOP_DAQ_LIST = 0xDE
    START_STOP_SYNCH = 0xDD
    GET_DAQ_CLOCK = 0xDC
    GET_DAQ_PROCESSOR_INFO = 0xDA
    GET_DAQ_RESOLUTION_INFO = 0xD9
    GET_DAQ_EVENT_INFO = 0xD7
    FREE_DAQ = 0xD6
    ALLOC_DAQ = 0xD5
    ALLOC_ODT = 0xD4
    ALLOC_ODT_ENTRY = 0xD3


class Err(IntEnum):
    """XCP error codes (second byte of an ERR packet)."""

    CMD_SYNCH = 0x00
    CMD_BUSY = 0x10
    DAQ_ACTIVE = 0x11
    CMD_UNKNOWN = 0x20
    CMD_SYNTAX = 0x21
    OUT_OF_RANGE = 0x22
    WRITE_PROTECTED = 0x23
    ACCESS_DENIED = 0x24
    ACCESS_LOCKED = 0x25
    PAGE_NOT_VALID = 0x26
    MODE_NOT_VALID = 0x27
    SEGMENT_NOT_VALID = 0x28
    SEQUENCE = 0x29
    DAQ_CONFIG = 0x2A
    MEMORY_OVERFLOW = 0x30


class XcpError(Exception):
    """A command's negative response: its error code and any bytes that follow it."""

    def __init__(self, code: Err, extra: bytes = b"") -> None:
        super().__init__(code)
        self.code = code
        self.extra = extra
