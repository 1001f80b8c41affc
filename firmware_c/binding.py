"""The C firmware on the bench (software in the loop): ``firmware_c._fwc`` behind the model's API.

:class:`CFirmwareNode`, :class:`CCalibration` and :class:`CXcpSlave` stand
where :class:`firmware_model.node.FirmwareNode`,
:class:`firmware_model.calibration.Calibration` and
:class:`firmware_model.xcp_slave.XcpSlave` stand, with the same methods and
readable attributes, so the bench, the node process and the XCP adapter take
either.  Every computation is the C's; this module only moves frames, images
and counters across (parameter sets cross as calibration images, the C's own
``fw_params_pack`` / ``fw_params_unpack`` on one side and the table's on the
other, so no field list is written twice).

Frames: the node's driver (any ``firmware_model.hal.CanDriver``) is drained in
Python, the period's frames handed to the C's host driver as packed records,
the C ticks, and the frames it sent are passed to the driver's ``send`` in
order; a send the driver refuses is counted in ``tx_failures`` here (the C's
transmit mailbox took it).

Threads: cffi releases the GIL in C, and the XCP adapter answers from its own
thread while the bench ticks, so every call into the C that touches a
calibration runs under that calibration's lock (on the MCU the same sections
run with interrupts masked, ``FW_CRITICAL_ENTER``).

Where no C compiler was found at install the module is missing:
:func:`unavailable_reason` says why in one line and :func:`require` raises
ValueError with it (``pneubench run --firmware c`` prints it as its error).
"""

from __future__ import annotations

import importlib
import importlib.metadata
import importlib.util
import shutil
import struct
import sys
import sysconfig
import threading
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Any

from firmware_model import nvm
from firmware_model.calibration import Rejection, Rule, StoreState
from firmware_model.hal import CanDriver, CanFrame
from firmware_model.node import REJECT_REASONS
from firmware_model.params import CAL_SIZE, PARAMS, Params, pack_image, unpack_image

_FRAME = struct.Struct("<HB8s")
"""One packed frame record of firmware_c/host/fw_host.h: id, length, 8 data bytes."""
_FRAME_SIZE = _FRAME.size

_NVM_REASONS = {
    0: "ok",
    1: "NVM image missing",
    2: "NVM image is {length} bytes, expected {expected}",
    3: "NVM image has no PNVM magic",
    4: "NVM image CRC mismatch",
    5: "NVM image written for another parameter table layout",
    6: "NVM image holds an invalid set ({rejection})",
}
"""The C's fw_nvm_reason_t as firmware_model.nvm.decode words it (a twin, tested equal)."""

_module: Any = None
_reason: str | None = None


def _load() -> Any:
    global _module, _reason
    if _module is None and _reason is None:
        try:
            _module = importlib.import_module("firmware_c._fwc")
        except ImportError as exc:
            _module = _installed()
            if _module is None:
                _reason = _why_missing(exc)
    return _module


def _installed() -> Any:
    """The installed distribution's compiled module, where the ``firmware_c`` imported is a
    checkout's source folder that shadows the installed package (a clean clone first on the
    import path: a ``python -c`` child started inside it); None if there is none, or if the
    module is blocked on purpose (``sys.modules["firmware_c._fwc"] = None``)."""
    if "firmware_c._fwc" in sys.modules and sys.modules["firmware_c._fwc"] is None:
        return None
    for dist in importlib.metadata.distributions(name="pneubench"):  # the checkout's egg-info too
        for file in dist.files or ():
            if file.parts[:1] != ("firmware_c",) or not file.name.startswith("_fwc."):
                continue
            path = Path(str(dist.locate_file(file)))
            spec = importlib.util.spec_from_file_location("firmware_c._fwc", path)
            if not path.is_file() or spec is None or spec.loader is None:
                continue
            module = importlib.util.module_from_spec(spec)
            try:
                spec.loader.exec_module(module)
            except ImportError:
                continue
            sys.modules["firmware_c._fwc"] = module
            return module
    return None


def _why_missing(exc: ImportError) -> str:
    note = None
    try:
        note = resources.files("firmware_c").joinpath("BUILD_FAILED.txt").read_text().strip()
    except (OSError, ModuleNotFoundError):
        pass
    if note:
        return f"the C firmware was not built at install ({note})"
    if exc.name == "firmware_c._fwc":
        return (
            "the C firmware is not built: install with a C compiler on the PATH "
            "(pip install . compiles it with cffi)"
        )
    return f"the C firmware's module does not load: {exc}"


def available() -> bool:
    """Whether the compiled C firmware can be used here."""
    return _load() is not None


def unavailable_reason() -> str | None:
    """Why the C firmware cannot be used (one line), or None when it can."""
    _load()
    return _reason


def compiler() -> str | None:
    """The C compiler this Python would build extensions with, if one is on the PATH."""
    cc = (sysconfig.get_config_var("CC") or "cc").split()[0]
    return shutil.which(cc) or shutil.which("cc") or shutil.which("gcc")


class CUnavailable(RuntimeError):
    """The C firmware is not built here (the message says why, in one line)."""


def require() -> Any:
    """The compiled module; :class:`CUnavailable` (one line, why) when it is not built."""
    mod = _load()
    if mod is None:
        raise CUnavailable(f"C firmware unavailable: {_reason}")
    return mod


# ------------------------------------------------------------------ parameter sets
def c_params(params: Params) -> Any:
    """A ``fw_params_t`` holding ``params`` (through the image, unpacked by the C)."""
    mod = require()
    out = mod.ffi.new("fw_params_t *")
    mod.lib.fw_params_unpack(out, bytes(pack_image(params)))
    return out


def py_params(c: Any) -> Params:
    """The :class:`Params` in a ``fw_params_t`` (packed by the C, decoded by the table)."""
    mod = require()
    img = mod.ffi.new("uint8_t[]", CAL_SIZE)
    mod.lib.fw_params_pack(img, c)
    return unpack_image(bytes(mod.ffi.buffer(img, CAL_SIZE)))


def _rejection(r: Any) -> Rejection | None:
    if r.rule == Rule.NONE:
        return None
    return Rejection(PARAMS[r.param].name, Rule(r.rule))


def validate(values: Params) -> Rejection | None:
    """The C's commit validation of a whole set (firmware_model.calibration.validate)."""
    return _rejection(require().lib.fw_cal_validate(c_params(values)))


# ------------------------------------------------------------------ NVM
def nvm_encode(values: Params) -> bytes:
    """The C's NVM image of ``values``."""
    mod = require()
    out = mod.ffi.new("uint8_t[]", mod.lib.FW_NVM_IMAGE_SIZE)
    mod.lib.fw_nvm_encode(out, c_params(values))
    return bytes(mod.ffi.buffer(out))


def nvm_decode(data: bytes | bytearray | None) -> nvm.NvmLoad:
    """The C's decode of an NVM image (None: no image), as :func:`firmware_model.nvm.decode`."""
    mod = require()
    load = mod.ffi.new("fw_nvm_load_t *")
    if data is None:
        mod.lib.fw_nvm_decode(load, mod.ffi.NULL, 0)
    else:
        data = bytes(data)
        mod.lib.fw_nvm_decode(load, data, min(len(data), 0xFFFF_FFFF))
    reason = _NVM_REASONS[load.reason].format(
        length=0 if data is None else len(data),
        expected=mod.lib.FW_NVM_IMAGE_SIZE,
        rejection=_rejection(load.rejection),
    )
    return nvm.NvmLoad(py_params(mod.ffi.addressof(load, "params")), load.fault_flags, reason)


# ------------------------------------------------------------------ calibration
class CCalibration:
    """``fw_cal_t``: the pages and the commit, with the methods of the model's Calibration."""

    def __init__(self, active: Params | None = None, *, fault_flags: int = 0) -> None:
        mod = require()
        self._ffi, self._lib = mod.ffi, mod.lib
        self.c = self._ffi.new("fw_cal_t *")
        self.lock = threading.Lock()
        given = c_params(active) if active is not None else self._ffi.NULL
        bad = _rejection(self._lib.fw_cal_init(self.c, given, fault_flags & 0xFF))
        if bad is not None:
            raise ValueError(f"initial calibration set invalid: {bad}")

    def take_commit(self) -> Params | None:
        out = self._ffi.new("fw_params_t *")
        with self.lock:
            taken = self._lib.fw_cal_take_commit(self.c, out)
        return py_params(out) if taken else None

    def fault_flags(self) -> int:
        with self.lock:
            return int(self._lib.fw_cal_fault_flags(self.c))

    def active(self) -> Params:
        out = self._ffi.new("fw_params_t *")
        with self.lock:
            self._lib.fw_cal_active(self.c, out)
        return py_params(out)

    def read(self, page: int, offset: int, length: int) -> bytes:
        buf = self._ffi.new("uint8_t[]", max(length, 1))
        with self.lock:
            self._lib.fw_cal_read(self.c, page, offset, buf, length)
        return bytes(self._ffi.buffer(buf, length))

    def write_working(self, offset: int, data: bytes) -> None:
        if offset < 0 or offset + len(data) > CAL_SIZE:
            raise IndexError("write outside the calibration image")
        with self.lock:
            ok = self._lib.fw_cal_write_working(self.c, offset, bytes(data), len(data))
        if not ok:  # inside the image, so the C refused the struct's padding
            raise IndexError("write into the calibration struct's padding")

    def reset_working(self) -> None:
        with self.lock:
            self._lib.fw_cal_reset_working(self.c)

    def request_commit(self) -> Rejection | None:
        with self.lock:
            return _rejection(self._lib.fw_cal_request_commit(self.c))

    def request_store(self) -> None:
        with self.lock:
            self._lib.fw_cal_request_store(self.c)

    def store_requested(self) -> bool:
        with self.lock:
            return bool(self._lib.fw_cal_store_requested(self.c))

    def take_store(self) -> Params | None:
        out = self._ffi.new("fw_params_t *")
        with self.lock:
            requested = self._lib.fw_cal_take_store(self.c, out)
        return py_params(out) if requested else None

    def store_done(self) -> None:
        with self.lock:
            self._lib.fw_cal_store_done(self.c)

    def store_failed(self, state: StoreState) -> None:
        with self.lock:
            self._lib.fw_cal_store_failed(self.c, int(state))

    def status_image(self) -> bytes:
        out = self._ffi.new("uint8_t[]", self._lib.FW_CAL_STATUS_SIZE)
        with self.lock:
            self._lib.fw_cal_status_image(self.c, out)
        return bytes(self._ffi.buffer(out))


# ------------------------------------------------------------------ XCP
class CXcpSlave:
    """``fw_xcp_t``: one XCP slave session over a :class:`CCalibration` (XcpSlave.handle)."""

    def __init__(
        self,
        calibration: CCalibration,
        *,
        locked: bool = True,
        seed_state: int = 0x2545_F491,
        ticks: Callable[[], int] | None = None,
        daq: bool = True,
    ) -> None:
        mod = require()
        if not 0 < seed_state <= 0xFFFF_FFFF:
            raise ValueError("seed_state must be a non-zero 32-bit value")
        self._ffi, self._lib = mod.ffi, mod.lib
        self.calibration = calibration
        self.c = self._ffi.new("fw_xcp_t *")
        self._dtos = self._ffi.new("fw_daq_dto_t[]", self._lib.FW_DAQ_EVENT_DTO_LIMIT)
        self._resp = self._ffi.new("uint8_t[]", self._lib.FW_XCP_MAX_CTO)
        # the session's idle clock: the C reads a tick count, set from ``ticks`` per command
        self._ticks = ticks
        self._now = self._ffi.new("uint32_t *")
        clock = self._now if ticks is not None else self._ffi.NULL
        self._lib.fw_xcp_init(self.c, calibration.c, locked, seed_state, clock)
        if not daq:
            self._lib.fw_xcp_offer_daq(self.c, False)

    @property
    def connected(self) -> bool:
        return bool(self.c.connected)

    @property
    def connects_refused(self) -> int:
        return int(self.c.connects_refused)

    def handle(self, cto: bytes | bytearray) -> bytes | None:
        """Process one command packet; the response packet, or None for no response."""
        cto = bytes(cto)[:255]
        if self._ticks is not None:
            self._now[0] = self._ticks() & 0xFFFF_FFFF
        with self.calibration.lock:
            n = self._lib.fw_xcp_handle(self.c, cto, len(cto), self._resp)
            return bytes(self._ffi.buffer(self._resp, n)) if n else None

    @property
    def daq_pool_used(self) -> int:
        """Bytes of the DAQ pool the configuration takes (``DaqProcessor.pool_used``)."""
        with self.calibration.lock:
            return int(self._lib.fw_daq_pool_used(self._ffi.addressof(self.c, "daq")))

    def daq_event(self, event: int, sample: Callable[[], bytes], timestamp: int) -> list[bytes]:
        """The DTO packets of DAQ event ``event`` (XcpSlave.daq_event), computed by the C.

        ``sample`` (the node's measurement block) is called only when a list is due, and
        outside the calibration's lock, which the C node's own call takes.
        """
        with self.calibration.lock:
            if not self._lib.fw_xcp_daq_active(self.c, event):
                return []
            due = self._lib.fw_xcp_daq_due(self.c, event)
        image = sample() if due else self._ffi.NULL
        ts = timestamp & 0xFFFF
        with self.calibration.lock:
            n = self._lib.fw_xcp_daq_event(self.c, event, image, ts, self._dtos)
            return [bytes(self._dtos[i].data[0 : self._dtos[i].len]) for i in range(n)]


# ------------------------------------------------------------------ node
class CLearning:
    """The C node's learning ILC, as ``FirmwareNode.lilc`` reads: counts and the stored trial."""

    def __init__(self, c: Any, ffi: Any) -> None:
        self._c = c
        self._ffi = ffi

    trials = property(lambda self: int(self._c.trials))
    updates = property(lambda self: int(self._c.updates))
    frozen = property(lambda self: int(self._c.frozen))
    n = property(lambda self: int(self._c.n))
    idx = property(lambda self: int(self._c.idx))
    trial_frozen = property(lambda self: self._c.idx >= 0 and not self._c.cur_valid)

    def buffers(self) -> tuple[bytes, bytes]:
        """The stored feedforward (int32 uV) and recorded error (int32 um), as machine bytes."""
        return bytes(self._ffi.buffer(self._c.uff)), bytes(self._ffi.buffer(self._c.ebuf))


class CFirmwareNode:
    """``fw_node_t`` on a CAN driver: the interface and readable state of FirmwareNode.

    Parameters
    ----------
    driver : CanDriver
        The driver the node drains and sends on, as FirmwareNode's.
    params : Params, optional
        Initial set (defaults if None); outside the table's limits: ValueError.
    calibration : CCalibration, optional
        The C calibration pages the node takes commits and fault flags from.
    """

    implementation = "c"
    """What metrics.json calls this firmware (nodes.firmware.implementation)."""

    def __init__(
        self,
        driver: CanDriver,
        params: Params | None = None,
        calibration: CCalibration | None = None,
    ) -> None:
        mod = require()
        if calibration is not None and not isinstance(calibration, CCalibration):
            raise TypeError("the C firmware takes its calibration from the C pages (CCalibration)")
        self._ffi, self._lib = mod.ffi, mod.lib
        self.driver = driver
        self.calibration = calibration
        self.lock = calibration.lock if calibration is not None else threading.Lock()
        self.c = self._ffi.new("fw_node_t *")
        self._host = self._ffi.new("fw_host_driver_t *")
        self._lib.fw_host_driver_init(self._host)
        given = c_params(params) if params is not None else self._ffi.NULL
        cal = calibration.c if calibration is not None else self._ffi.NULL
        bad = self._lib.fw_node_init(self.c, self._ffi.addressof(self._host, "driver"), cal, given)
        if bad >= 0:
            assert params is not None
            name = PARAMS[bad].name
            raise ValueError(f"parameter {name}={getattr(params, name)} is outside its limits")
        self.host_driver = self._host
        """The ``fw_host_driver_t`` the node's driver reads (the compiled bench loop fills it)."""
        self.lilc = CLearning(self._ffi.addressof(self.c, "lilc"), self._ffi)
        self._tx_refused = 0
        self._tx_buf = self._ffi.buffer(self._host.tx)

    # ---- the tick and the runtime's calls
    def tick(self, new_period: bool = True) -> None:
        """One 100 Hz period: the driver's frames in, the C's tick, its frames out.

        ``new_period`` False: ``fw_node_tick_same_period`` (the model's ``tick(False)``).
        """
        frames = self.driver.receive()
        pack = _FRAME.pack
        # a CAN payload is at most 64 bytes: its length fits the record's length byte
        rx = b"".join([pack(f.can_id, len(f.data), f.data) for f in frames])
        with self.lock:
            n_tx = self._lib.fw_host_tick(self.c, self._host, rx, len(frames), new_period)
            tx = self._tx_buf[: n_tx * _FRAME_SIZE]
        send = self.driver.send
        for can_id, length, data in _FRAME.iter_unpack(tx):
            if not send(CanFrame(can_id, data[:length])):
                self._tx_refused += 1

    def reset(self) -> None:
        with self.lock:
            self._lib.fw_node_reset(self.c)

    def enable_timing(self, *, trigger_frame: bool) -> None:
        with self.lock:
            self._lib.fw_node_enable_timing(self.c, trigger_frame)

    def note_timing(self, period_err_us: int, reply_us: int) -> None:
        clamp = lambda v: max(-0x8000_0000, min(int(v), 0x7FFF_FFFF))  # noqa: E731
        with self.lock:
            self._lib.fw_node_note_timing(self.c, clamp(period_err_us), clamp(reply_us))

    def note_overrun(self) -> None:
        with self.lock:
            self._lib.fw_node_note_overrun(self.c)

    def apply_params(self, params: Params) -> None:
        c = c_params(params)
        with self.lock:
            self._lib.fw_node_apply_params(self.c, c)

    # ---- readable state, as FirmwareNode's attributes
    state = property(lambda self: int(self.c.state))
    active_controller = property(lambda self: int(self.c.active_controller))
    fault_flags = property(lambda self: int(self.c.fault_flags))
    rejected_total = property(lambda self: int(self.c.rejected_total))
    timeout_count = property(lambda self: int(self.c.timeout_count))
    overrun_count = property(lambda self: int(self.c.overrun_count))
    u_mv = property(lambda self: int(self.c.u_mv))
    u_uv = property(lambda self: int(self.c.u_uv))
    e_um = property(lambda self: int(self.c.e_um))
    ticks = property(lambda self: int(self.c.ticks))
    ignored_frames = property(lambda self: int(self.c.ignored_frames))
    pos_um = property(lambda self: int(self.c.pos_um))
    sp_um = property(lambda self: int(self.c.sp_um))
    enable = property(lambda self: int(self.c.enable))
    select = property(lambda self: int(self.c.select))
    valid_run = property(lambda self: int(self.c.valid_run))
    fb_age = property(lambda self: int(self.c.fb_age))
    sp_age = property(lambda self: int(self.c.sp_age))

    timing_reports = property(lambda self: int(self.c.timing_reports))

    def measurement_image(self) -> bytes:
        """The node's measurement block now, as the C's fw_meas_sample fills it."""
        buf = self._ffi.new("uint8_t[]", self._lib.FW_MEAS_SIZE)
        with self.lock:
            self._lib.fw_meas_sample(buf, self.c)
        return bytes(self._ffi.buffer(buf))

    @property
    def tx_failures(self) -> int:
        return int(self.c.tx_failures) + self._tx_refused

    @property
    def rejections(self) -> list[int]:
        return [int(v) for v in self.c.rejections]

    @property
    def rejections_by_reason(self) -> dict[str, int]:
        return dict(zip(REJECT_REASONS, self.rejections, strict=True))

    @property
    def params(self) -> Params:
        return py_params(self._ffi.addressof(self.c, "params"))
