"""XCP slave protocol logic (ASAM MCD-1 XCP 1.x, CAN transport rules) over calibration memory.

:meth:`XcpSlave.handle` takes one command packet (CTO, the CAN payload of
an XCP_MASTER frame) and returns the response packet to send in an
XCP_SLAVE frame, or ``None`` when the protocol says nothing is sent
(any command other than CONNECT while disconnected).  It never blocks
and needs no control tick, as an MCU answers XCP from its CAN receive
interrupt; only the commit's swap waits for the tick
(:meth:`firmware_model.calibration.Calibration.take_commit`).

Memory map (byte granularity, Intel byte order):

* ``CAL_BASE_ADDR .. + CAL_SIZE``: calibration segment 0, two pages.
  Page 1 (working, XCP default) is read/write except the struct's padding
  bytes (a DOWNLOAD touching one answers ``ERR_ACCESS_DENIED`` and writes
  nothing; they read 0); page 0 (active, what the controller runs on) is
  read-only to XCP (``ERR_WRITE_PROTECTED``).
  ``SET_CAL_PAGE`` mode 0x02 selects the page XCP accesses; the ECU
  always runs on page 0 (asking it to run on page 1 gives
  ``ERR_MODE_NOT_VALID``).  ``COPY_CAL_PAGE 0/1 -> 0/0`` is the commit:
  the whole working page is validated and, if valid, swapped in at the
  next tick; a rejection answers ``ERR_OUT_OF_RANGE`` followed by the
  rule and the parameter index.  ``COPY_CAL_PAGE 0/0 -> 0/1`` reloads
  the working page from the active one.  CONNECT does the same, so a
  session never commits leftovers of an interrupted one.
* ``STATUS_ADDR .. + STATUS_SIZE``: read-only commit status
  (:meth:`~firmware_model.calibration.Calibration.status_image`).
* ``MEAS_BASE_ADDR .. + MEAS_SIZE``: the node's measurement block
  (:mod:`firmware_model.measurements`), read only through DAQ.

DAQ (built with ``daq=True``, the default): CONNECT announces the DAQ
resource beside CAL/PAG, and the dynamic DAQ commands go to the slave's
:class:`~firmware_model.daq.DaqProcessor` (its docstring has the rules);
:meth:`XcpSlave.daq_event` makes an event's DTOs.  CONNECT, DISCONNECT and
a wrong key stop and free every DAQ list; GET_STATUS shows DAQ_RUNNING.  A
measuring master sends no commands, so it keeps its session live with one
now and then (the host's GET_DAQ_CLOCK each second).

Resource protection: CAL/PAG is locked at every CONNECT when the slave is
built with ``locked=True`` (the default).  GET_SEED returns a 4-byte seed;
the key is :func:`compute_key` (CRC-32 of the seed followed by
:data:`KEY_SALT`, little-endian).  A wrong key answers
``ERR_ACCESS_LOCKED`` and ends the session, as the standard prescribes.

One master at a time.  XCP on CAN has one pair of identifiers, so the slave
cannot tell two masters apart, and a response to one would be taken by the
other.  While a session is live, a CONNECT is therefore answered only when
it can be the same master's retry (no other command since the last
CONNECT); any other CONNECT gets no response at all, so the master in
session never sees an answer it did not ask for, and the other times out.
A session is live until DISCONNECT, a wrong key, or
:data:`SESSION_IDLE_TICKS` control ticks without a command (a master that
died mid-session), counted on the firmware's tick clock given as
``ticks`` (without one, only DISCONNECT and a wrong key end it).

Writes are absolute (DOWNLOAD at the MTA), so pyxcp's timeout handling
(SYNCH, SET_MTA to the same address, DOWNLOAD again) rewrites the same
bytes: a repeated DOWNLOAD is harmless.

Pure: standard library only, integers only, no I/O, no clock.
"""

from __future__ import annotations

import struct
from collections.abc import Callable

from firmware_model.calibration import (
    PAGE_ACTIVE,
    PAGE_WORKING,
    STATUS_SIZE,
    Calibration,
    touches_padding,
)
from firmware_model.daq import DAQ_COMMANDS, MAX_DTO, DaqProcessor
from firmware_model.measurements import STATUS_ADDR
from firmware_model.nvm import crc32
from firmware_model.params import CAL_BASE_ADDR, CAL_SIZE
from firmware_model.xcp_codes import PID_ERR, PID_RES, Cmd, Err, XcpError

__all__ = ["PID_ERR", "PID_RES", "STATUS_ADDR", "Cmd", "Err", "XcpSlave", "compute_key"]

MAX_CTO = 8
PROTOCOL_LAYER_VERSION = 1
TRANSPORT_LAYER_VERSION = 1
DRIVER_VERSION = 0x10
MAX_DOWNLOAD = MAX_CTO - 2
MAX_UPLOAD = MAX_CTO - 1
MAX_CHECKSUM_BLOCK = 0x1_0000

RESOURCE_CALPAG = 0x01
RESOURCE_DAQ = 0x04
SESSION_STORE_CAL_REQ = 0x01
SESSION_DAQ_RUNNING = 0x40
SET_REQUEST_STORE_CAL = 0x01
SET_CAL_PAGE_ECU = 0x01
SET_CAL_PAGE_XCP = 0x02
SET_CAL_PAGE_ALL = 0x80
CHECKSUM_XCP_CRC_32 = 0x09

SEGMENT = 0
KEY_SALT = b"pneubench"
SESSION_IDLE_TICKS = 200
"""Control ticks (2 s) without any command after which a session is no longer live."""


def compute_key(seed: bytes) -> bytes:
    """The unlock key for a seed: CRC-32(seed + KEY_SALT), 4 bytes little-endian.

    Documented on purpose: this is a rehearsal of the seed/key procedure,
    not security.
    """
    return struct.pack("<I", crc32(bytes(seed) + KEY_SALT))


class XcpSlave:
    """One XCP slave session over a :class:`Calibration`.

    Parameters
    ----------
    calibration : Calibration
        The pages this slave reads and writes.
    locked : bool
        Whether CAL/PAG is protected at each CONNECT (seed and key needed).
    seed_state : int
        Non-zero 32-bit start state of the xorshift32 seed generator.
    ticks : callable returning int, optional
        The firmware's control tick counter (the session's idle clock and the DAQ clock).
    daq : bool
        Offer dynamic DAQ (:mod:`firmware_model.daq`): CONNECT announces the DAQ
        resource and the DAQ commands are answered; without it they answer
        ``ERR_CMD_UNKNOWN``, as a build without DAQ would.
    """

    def __init__(
        self,
        calibration: Calibration,
        *,
        locked: bool = True,
        seed_state: int = 0x2545_F491,
        ticks: Callable[[], int] | None = None,
        daq: bool = True,
    ) -> None:
        if not 0 < seed_state <= 0xFFFF_FFFF:
            raise ValueError("seed_state must be a non-zero 32-bit value")
        self.calibration = calibration
        self.locked_by_default = locked
        self._seed_state = seed_state
        self.connected = False
        self._protection = 0
        self._mta = 0
        self._xcp_page = PAGE_WORKING
        self._seed: bytes | None = None
        self._ticks = ticks
        self._last_tick = 0
        self._since_connect = 0  # commands since the last CONNECT answered
        self.connects_refused = 0
        self.daq = DaqProcessor(clock=ticks) if daq else None

    # ---- helpers -----------------------------------------------------------
    def _next_seed(self) -> bytes:
        x = self._seed_state
        x ^= (x << 13) & 0xFFFF_FFFF
        x ^= x >> 17
        x ^= (x << 5) & 0xFFFF_FFFF
        self._seed_state = x
        return struct.pack("<I", x)

    def _require_unlocked(self) -> None:
        if self._protection & RESOURCE_CALPAG:
            raise XcpError(Err.ACCESS_LOCKED)

    def _region(self, address: int, length: int) -> str:
        """'cal' or 'status' if [address, address+length) lies inside one region."""
        if CAL_BASE_ADDR <= address and address + length <= CAL_BASE_ADDR + CAL_SIZE:
            return "cal"
        if STATUS_ADDR <= address and address + length <= STATUS_ADDR + STATUS_SIZE:
            return "status"
        raise XcpError(Err.ACCESS_DENIED)

    def _read(self, address: int, length: int) -> bytes:
        if self._region(address, length) == "cal":
            return self.calibration.read(self._xcp_page, address - CAL_BASE_ADDR, length)
        start = address - STATUS_ADDR
        return self.calibration.status_image()[start : start + length]

    # ---- entry point ---------------------------------------------------------
    def handle(self, cto: bytes | bytearray) -> bytes | None:
        """Process one command packet; the response packet, or None for no response."""
        cto = bytes(cto)
        if not cto:
            return None
        code = cto[0]
        if not self.connected and code != Cmd.CONNECT:
            return None
        now = self._ticks() if self._ticks is not None else 0
        if code == Cmd.CONNECT and self.connected:
            idle = self._ticks is not None and now - self._last_tick >= SESSION_IDLE_TICKS
            if self._since_connect and not idle:
                self.connects_refused += 1
                return None  # another master: the one in session keeps its answers
        self._last_tick = now
        self._since_connect = 0 if code == Cmd.CONNECT else self._since_connect + 1
        try:
            if code in DAQ_COMMANDS and self.daq is not None:
                return self.daq.handle(code, cto)
            handler = _HANDLERS.get(code)
            if handler is None:
                raise XcpError(Err.CMD_UNKNOWN)
            return handler(self, cto)
        except XcpError as exc:
            return bytes([PID_ERR, exc.code]) + exc.extra

    def daq_event(self, event: int, sample: Callable[[], bytes], timestamp: int) -> list[bytes]:
        """The DTO packets of DAQ event ``event`` (:meth:`firmware_model.daq.DaqProcessor.event`).

        The firmware calls it at the end of the event's task: ``sample`` gives
        the node's measurement block then (:func:`firmware_model.measurements.sample`),
        ``timestamp`` the DAQ clock at the task's start.  Nothing while
        disconnected or without DAQ.
        """
        if self.daq is None or not self.connected:
            return []
        return self.daq.event(event, sample, self.calibration.status_image, timestamp)

    def _end_daq(self) -> None:
        if self.daq is not None:
            self.daq.reset()

    # ---- commands --------------------------------------------------------------
    def _connect(self, cto: bytes) -> bytes:
        if len(cto) < 2:
            raise XcpError(Err.CMD_SYNTAX)
        self.connected = True
        self._protection = RESOURCE_CALPAG if self.locked_by_default else 0
        self._mta = 0
        self._xcp_page = PAGE_WORKING
        self._seed = None
        self.calibration.reset_working()
        self._end_daq()
        comm_mode_basic = 0x80  # Intel byte order, byte granularity, GET_COMM_MODE_INFO available
        resources = RESOURCE_CALPAG | (RESOURCE_DAQ if self.daq is not None else 0)
        return struct.pack(
            "<BBBBHBB",
            PID_RES,
            resources,
            comm_mode_basic,
            MAX_CTO,
            MAX_DTO,
            PROTOCOL_LAYER_VERSION,
            TRANSPORT_LAYER_VERSION,
        )

    def _disconnect(self, cto: bytes) -> bytes:
        self.connected = False
        self._seed = None
        self._end_daq()
        return bytes([PID_RES])

    def _get_status(self, cto: bytes) -> bytes:
        session = SESSION_STORE_CAL_REQ if self.calibration.store_requested() else 0
        if self.daq is not None and self.daq.running():
            session |= SESSION_DAQ_RUNNING
        return struct.pack("<BBBBH", PID_RES, session, self._protection, 0, 0)

    def _synch(self, cto: bytes) -> bytes:
        raise XcpError(Err.CMD_SYNCH)

    def _get_comm_mode_info(self, cto: bytes) -> bytes:
        return bytes([PID_RES, 0, 0, 0, 0, 0, 0, DRIVER_VERSION])

    def _set_request(self, cto: bytes) -> bytes:
        if len(cto) < 2:
            raise XcpError(Err.CMD_SYNTAX)
        mode = cto[1]
        if mode != SET_REQUEST_STORE_CAL:
            raise XcpError(Err.OUT_OF_RANGE)
        self._require_unlocked()
        self.calibration.request_store()
        return bytes([PID_RES])

    def _get_seed(self, cto: bytes) -> bytes:
        if len(cto) < 3:
            raise XcpError(Err.CMD_SYNTAX)
        mode, resource = cto[1], cto[2]
        if mode != 0:
            raise XcpError(Err.OUT_OF_RANGE)  # the whole seed fits one frame
        if resource != RESOURCE_CALPAG:
            raise XcpError(Err.OUT_OF_RANGE)
        if not self._protection & resource:
            self._seed = None
            return bytes([PID_RES, 0])
        self._seed = self._next_seed()
        return bytes([PID_RES, len(self._seed)]) + self._seed

    def _unlock(self, cto: bytes) -> bytes:
        if len(cto) < 2:
            raise XcpError(Err.CMD_SYNTAX)
        if self._seed is None:
            raise XcpError(Err.SEQUENCE)
        length = cto[1]
        key = cto[2 : 2 + length]
        if length != 4 or len(key) != 4:
            raise XcpError(Err.CMD_SYNTAX)
        expected = compute_key(self._seed)
        self._seed = None
        if key != expected:
            self.connected = False  # wrong key: the slave goes to the disconnected state
            self._end_daq()
            raise XcpError(Err.ACCESS_LOCKED)
        self._protection &= ~RESOURCE_CALPAG
        return bytes([PID_RES, self._protection])

    def _set_mta(self, cto: bytes) -> bytes:
        if len(cto) < 8:
            raise XcpError(Err.CMD_SYNTAX)
        if cto[3] != 0:
            raise XcpError(Err.OUT_OF_RANGE)  # only address extension 0
        (self._mta,) = struct.unpack_from("<I", cto, 4)
        return bytes([PID_RES])

    def _upload(self, cto: bytes) -> bytes:
        if len(cto) < 2:
            raise XcpError(Err.CMD_SYNTAX)
        n = cto[1]
        if not 1 <= n <= MAX_UPLOAD:
            raise XcpError(Err.OUT_OF_RANGE)  # no slave block mode on CAN here
        data = self._read(self._mta, n)
        self._mta = (self._mta + n) & 0xFFFF_FFFF
        return bytes([PID_RES]) + data

    def _short_upload(self, cto: bytes) -> bytes:
        if len(cto) < 8:
            raise XcpError(Err.CMD_SYNTAX)
        n = cto[1]
        if not 1 <= n <= MAX_UPLOAD:
            raise XcpError(Err.OUT_OF_RANGE)
        if cto[3] != 0:
            raise XcpError(Err.OUT_OF_RANGE)
        (address,) = struct.unpack_from("<I", cto, 4)
        data = self._read(address, n)
        self._mta = (address + n) & 0xFFFF_FFFF
        return bytes([PID_RES]) + data

    def _build_checksum(self, cto: bytes) -> bytes:
        if len(cto) < 8:
            raise XcpError(Err.CMD_SYNTAX)
        (size,) = struct.unpack_from("<I", cto, 4)
        if not 1 <= size <= MAX_CHECKSUM_BLOCK:
            raise XcpError(Err.OUT_OF_RANGE, b"\x00\x00" + struct.pack("<I", MAX_CHECKSUM_BLOCK))
        crc = crc32(self._read(self._mta, size))
        self._mta = (self._mta + size) & 0xFFFF_FFFF
        return struct.pack("<BBHI", PID_RES, CHECKSUM_XCP_CRC_32, 0, crc)

    def _download(self, cto: bytes) -> bytes:
        self._require_unlocked()
        if len(cto) < 2:
            raise XcpError(Err.CMD_SYNTAX)
        n = cto[1]
        if not 1 <= n <= MAX_DOWNLOAD:
            raise XcpError(Err.OUT_OF_RANGE)  # no master block mode
        data = cto[2 : 2 + n]
        if len(data) != n:
            raise XcpError(Err.CMD_SYNTAX)
        region = self._region(self._mta, n)
        if region != "cal" or self._xcp_page != PAGE_WORKING:
            raise XcpError(Err.WRITE_PROTECTED)
        if touches_padding(self._mta - CAL_BASE_ADDR, n):
            raise XcpError(Err.ACCESS_DENIED)  # no parameter there: nothing is written
        self.calibration.write_working(self._mta - CAL_BASE_ADDR, data)
        self._mta = (self._mta + n) & 0xFFFF_FFFF
        return bytes([PID_RES])

    def _set_cal_page(self, cto: bytes) -> bytes:
        if len(cto) < 4:
            raise XcpError(Err.CMD_SYNTAX)
        self._require_unlocked()
        mode, segment, page = cto[1], cto[2], cto[3]
        if not mode & SET_CAL_PAGE_ALL and segment != SEGMENT:
            raise XcpError(Err.SEGMENT_NOT_VALID)
        if page not in (PAGE_ACTIVE, PAGE_WORKING):
            raise XcpError(Err.PAGE_NOT_VALID)
        if not mode & (SET_CAL_PAGE_ECU | SET_CAL_PAGE_XCP) or mode & ~0x83:
            raise XcpError(Err.MODE_NOT_VALID)
        if mode & SET_CAL_PAGE_ECU and page != PAGE_ACTIVE:
            raise XcpError(Err.MODE_NOT_VALID)  # the controller only runs on the active page
        if mode & SET_CAL_PAGE_XCP:
            self._xcp_page = page
        return bytes([PID_RES])

    def _get_cal_page(self, cto: bytes) -> bytes:
        if len(cto) < 3:
            raise XcpError(Err.CMD_SYNTAX)
        mode, segment = cto[1], cto[2]
        if segment != SEGMENT:
            raise XcpError(Err.SEGMENT_NOT_VALID)
        if mode == SET_CAL_PAGE_ECU:
            page = PAGE_ACTIVE
        elif mode == SET_CAL_PAGE_XCP:
            page = self._xcp_page
        else:
            raise XcpError(Err.MODE_NOT_VALID)
        return bytes([PID_RES, 0, 0, page])

    def _get_pag_processor_info(self, cto: bytes) -> bytes:
        return bytes([PID_RES, 1, 0])  # one segment, no freeze mode

    def _copy_cal_page(self, cto: bytes) -> bytes:
        if len(cto) < 5:
            raise XcpError(Err.CMD_SYNTAX)
        self._require_unlocked()
        src_seg, src_page, dst_seg, dst_page = cto[1], cto[2], cto[3], cto[4]
        if src_seg != SEGMENT or dst_seg != SEGMENT:
            raise XcpError(Err.SEGMENT_NOT_VALID)
        if (src_page, dst_page) == (PAGE_ACTIVE, PAGE_WORKING):
            self.calibration.reset_working()
            return bytes([PID_RES])
        if (src_page, dst_page) != (PAGE_WORKING, PAGE_ACTIVE):
            raise XcpError(Err.PAGE_NOT_VALID)
        bad = self.calibration.request_commit()
        if bad is not None:
            raise XcpError(Err.OUT_OF_RANGE, bytes([bad.rule, bad.param_index]))
        return bytes([PID_RES])


_HANDLERS: dict[int, Callable[[XcpSlave, bytes], bytes]] = {
    Cmd.CONNECT: XcpSlave._connect,
    Cmd.DISCONNECT: XcpSlave._disconnect,
    Cmd.GET_STATUS: XcpSlave._get_status,
    Cmd.SYNCH: XcpSlave._synch,
    Cmd.GET_COMM_MODE_INFO: XcpSlave._get_comm_mode_info,
    Cmd.SET_REQUEST: XcpSlave._set_request,
    Cmd.GET_SEED: XcpSlave._get_seed,
    Cmd.UNLOCK: XcpSlave._unlock,
    Cmd.SET_MTA: XcpSlave._set_mta,
    Cmd.UPLOAD: XcpSlave._upload,
    Cmd.SHORT_UPLOAD: XcpSlave._short_upload,
    Cmd.BUILD_CHECKSUM: XcpSlave._build_checksum,
    Cmd.DOWNLOAD: XcpSlave._download,
    Cmd.SET_CAL_PAGE: XcpSlave._set_cal_page,
    Cmd.GET_CAL_PAGE: XcpSlave._get_cal_page,
    Cmd.GET_PAG_PROCESSOR_INFO: XcpSlave._get_pag_processor_info,
    Cmd.COPY_CAL_PAGE: XcpSlave._copy_cal_page,
}
