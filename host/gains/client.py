"""Host side of calibration: pyxcp master helpers to read, push, save and load gains.

Everything goes through pyxcp's ``Master`` over a bus the caller opened
with python-can (handed to pyxcp as its ``transport_layer_interface``;
pyxcp never builds a bus itself here).  The parameter table in
:mod:`firmware_model.params` gives names, addresses, types and scaling.

A push, step by step (:func:`push`):

1. CONNECT (the slave reloads its working page from the active page),
   unlock CAL/PAG with seed and key if it is locked;
2. read the active set, merge the requested changes;
3. write every changed parameter to the working page with one
   SET_MTA + DOWNLOAD each (absolute: pyxcp's timeout retry, SYNCH +
   SET_MTA + DOWNLOAD, rewrites the same bytes), then read the whole
   working page back and compare;
4. COPY_CAL_PAGE working -> active: the firmware validates the whole set
   at once; a rejection raises :class:`GainsRejected` naming the
   parameter and the rule (read from the slave's status block);
5. wait until the firmware has ticked: either call ``tick()`` (lock-step
   bench: one firmware tick) or poll the status block until the commit is
   applied (real-time bench);
6. read the active page back and compare it with the requested set.

Values: the Python API takes raw integers keyed by table name
(``{"ilc_m0_q16": 60 << 16}``); :func:`parse_assignments` turns CLI text
(``ilc_m0=60`` physical, or raw with ``raw=True``) into that form.
"""

from __future__ import annotations

import json
import logging
import os
import struct
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

import can

from dbc import XCP_MASTER_ID, XCP_SLAVE_ID
from firmware_model import calibration as calib
from firmware_model.nvm import crc32, layout_id
from firmware_model.params import (
    CAL_BASE_ADDR,
    CAL_SIZE,
    PARAM_BY_NAME,
    PARAMS,
    ParamDef,
    Params,
    pack_image,
    unpack_image,
)
from firmware_model.xcp_slave import (
    MAX_DOWNLOAD,
    MAX_UPLOAD,
    SET_CAL_PAGE_XCP,
    SET_REQUEST_STORE_CAL,
    STATUS_ADDR,
    compute_key,
)

log = logging.getLogger(__name__)

DEFAULT_TIMEOUT_S = 0.5
"""pyxcp response timeout per command (s); pyxcp retries a timed-out command twice."""
DEFAULT_APPLY_TIMEOUT_S = 1.0
"""How long a real-time push waits for the firmware tick that applies a commit (s)."""
POLL_PERIOD_S = 0.002
"""Pause between status polls while waiting for the tick on a real-time bench (s)."""

SAVE_FORMAT = "pneubench-gains"
SAVE_VERSION = 1

_XCP_ERROR_NAMES = {
    0x10: "ERR_CMD_BUSY",
    0x20: "ERR_CMD_UNKNOWN",
    0x21: "ERR_CMD_SYNTAX",
    0x22: "ERR_OUT_OF_RANGE",
    0x23: "ERR_WRITE_PROTECTED",
    0x24: "ERR_ACCESS_DENIED",
    0x25: "ERR_ACCESS_LOCKED",
    0x26: "ERR_PAGE_NOT_VALID",
    0x27: "ERR_MODE_NOT_VALID",
    0x28: "ERR_SEGMENT_NOT_VALID",
    0x29: "ERR_SEQUENCE",
}


class XcpCommError(OSError):
    """The XCP conversation failed: timeout, negative response, lost session."""

    def __init__(self, message: str, error_code: int | None = None) -> None:
        super().__init__(message)
        self.error_code = error_code


class VerifyError(OSError):
    """Read-back after a write or a commit differs from what was sent."""


class GainsRejected(ValueError):
    """The firmware refused a commit; the message names the parameter and the rule."""

    def __init__(self, message: str, param: str, rule: calib.Rule) -> None:
        super().__init__(message)
        self.param = param
        self.rule = rule


# ---------------------------------------------------------------------------
# names and values
# ---------------------------------------------------------------------------
def _aliases() -> dict[str, str]:
    """Short names: the table name without its format suffix (``ilc_m0_q16`` -> ``ilc_m0``)."""
    out: dict[str, str] = {}
    for p in PARAMS:
        head, _, tail = p.name.rpartition("_")
        if head and tail in ("q16", "mv", "um") and head not in PARAM_BY_NAME:
            out[head] = p.name
    return out


def resolve(name: str) -> ParamDef:
    """The table row for a table name or its short alias; KeyError with the choices."""
    if name in PARAM_BY_NAME:
        return PARAM_BY_NAME[name]
    alias = _aliases().get(name)
    if alias is not None:
        return PARAM_BY_NAME[alias]
    choices = ", ".join(p.name for p in PARAMS)
    raise KeyError(f"unknown parameter {name!r} (known: {choices})")


def physical(p: ParamDef, raw: int) -> Fraction:
    """Exact physical value of a raw value, in ``p.unit``."""
    return Fraction(raw * p.scale_num, p.scale_den)


def format_physical(p: ParamDef, raw: int) -> str:
    """Shortest text that parses back to the same raw value."""
    x = physical(p, raw)
    if x.denominator == 1:
        return str(x.numerator)
    return repr(float(x))


def to_raw(p: ParamDef, text: str | int | float | Fraction) -> int:
    """Raw value for a physical value in ``p.unit``, nearest LSB (half away from zero).

    Integer-scaled parameters (counts) need a whole number.  Raises
    ValueError with the parameter's name on bad text or a value outside
    the parameter's C type.
    """
    try:
        x = Fraction(str(text).strip()) if not isinstance(text, Fraction) else text
    except (ValueError, ZeroDivisionError):
        raise ValueError(f"{p.name}: {text!r} is not a number") from None
    scaled = x * p.scale_den / p.scale_num
    if p.scale_num == p.scale_den == 1 and scaled.denominator != 1:
        raise ValueError(f"{p.name}: {text} is not a whole number of {p.unit}")
    q, r = divmod(abs(scaled.numerator), scaled.denominator)
    if 2 * r >= scaled.denominator:
        q += 1
    raw = q if scaled >= 0 else -q
    try:
        struct.pack(p.fmt, raw)
    except struct.error:
        raise ValueError(f"{p.name}: {text} {p.unit} does not fit {p.ctype}") from None
    return raw


def parse_assignments(items: Iterable[str], *, raw: bool = False) -> dict[str, int]:
    """``["ilc_m0=60", "u_max=10"]`` -> ``{"ilc_m0_q16": 3932160, "u_max_mv": 10000}``.

    Values are physical in the table's unit unless ``raw`` (then integers,
    decimal or 0x hex).
    """
    out: dict[str, int] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name.strip() or not value.strip():
            raise ValueError(f"expected NAME=VALUE, got {item!r}")
        p = resolve(name.strip())
        if raw:
            try:
                v = int(value.strip(), 0)
            except ValueError:
                raise ValueError(f"{p.name}: raw value {value!r} is not an integer") from None
        else:
            v = to_raw(p, value)
        out[p.name] = v
    return out


def merged(base: Params, changes: Mapping[str, int]) -> Params:
    """``base`` with raw ``changes`` (table names) applied."""
    values = base.as_dict()
    for name, v in changes.items():
        values[resolve(name).name] = int(v)
    return Params(**values)


def explain(values: Params, rejection: calib.Rejection) -> str:
    """One line: which parameter, which rule, with the figures."""
    p = PARAM_BY_NAME[rejection.param]
    raw = getattr(values, p.name)
    shown = f"{p.name} = {format_physical(p, raw)} {p.unit} (raw {raw})"
    p1 = calib.P1_NUM / calib.P_DEN
    p2 = calib.P2_NUM / calib.P_DEN
    m0 = values.ilc_m0_q16 / calib.Q16_ONE
    m1 = values.ilc_m1_q16 / calib.Q16_ONE
    if rejection.rule == calib.Rule.RANGE:
        lo, hi = format_physical(p, p.min_raw), format_physical(p, p.max_raw)
        return f"{shown} is outside the table range [{lo}, {hi}] {p.unit}"
    if rejection.rule == calib.Rule.RHO:
        rho = abs(1 - m0 * p1)
        return (
            f"{shown}: eq. 52 needs rho(I - MP) = |1 - m0*P1| < 1, got {rho:.4f} "
            f"(0 < m0 < {2 / p1:.0f} V/m)"
        )
    if rejection.rule == calib.Rule.SIGMA:
        a = 1 - m0 * p1
        b = m0 * p2 + m1 * p1
        sigma = (abs(b) + (4 * a * a + b * b) ** 0.5) / 4
        return f"{shown}: eq. 52 needs sigma((I - MP)/2) < 1, got {sigma:.4f} (m0 = {m0:g} V/m)"
    if rejection.rule == calib.Rule.SATURATION:
        bound = values.u_max_mv / 1000 / (calib.STROKE_UM / 1e6)
        return (
            f"{shown}: saturation bound |gain| <= u_max / 0.2 m = {bound:g} V/m "
            f"(u_max = {values.u_max_mv / 1000:g} V)"
        )
    return f"{shown}: rejected ({rejection.rule.name})"


# ---------------------------------------------------------------------------
# the XCP client
# ---------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class CommitStatus:
    """The slave's status block (see Calibration.status_image)."""

    state: calib.CommitState
    rule: calib.Rule
    param_index: int
    fault_flags: int
    applied: int
    requests: int

    @classmethod
    def parse(cls, data: bytes) -> CommitStatus:
        state, rule, index, faults, applied, requests = struct.unpack("<BBBBHH", data)
        return cls(calib.CommitState(state), calib.Rule(rule), index, faults, applied, requests)

    @property
    def rejection(self) -> calib.Rejection | None:
        if self.state != calib.CommitState.REJECTED or self.param_index >= len(PARAMS):
            return None
        return calib.Rejection(PARAMS[self.param_index].name, self.rule)


def _pyxcp_config(timeout: float, key: Callable[[bytes], bytes]) -> Any:
    from pyxcp.config import create_application_from_config

    def seed_n_key(resource: int, seed: bytes) -> bytes:
        return key(seed)

    app = create_application_from_config(
        {
            "Transport": {"CAN": {"can_id_master": XCP_MASTER_ID, "can_id_slave": XCP_SLAVE_ID}},
            "General": {"seed_n_key_function": seed_n_key, "connect_retries": 1},
        },
        log_level=logging.CRITICAL,
    )
    app.transport.timeout = timeout
    return app


def _error_code(exc: BaseException) -> int | None:
    code = getattr(exc, "error_code", None)
    if code is None and hasattr(exc, "get_error_code"):
        code = exc.get_error_code()
    try:
        return int(code) if code is not None else None
    except (TypeError, ValueError):
        return None


class GainsClient:
    """An XCP session with the firmware over a caller-owned python-can bus.

    Parameters
    ----------
    bus : can.BusABC
        Open bus; the client does not shut it down.
    timeout : float > 0
        pyxcp response timeout per command (s).
    key : callable
        Seed -> key function (the firmware's documented rule by default).
    """

    def __init__(
        self,
        bus: can.BusABC,
        *,
        timeout: float = DEFAULT_TIMEOUT_S,
        key: Callable[[bytes], bytes] = compute_key,
    ) -> None:
        from pyxcp.master import Master

        self.bus = bus
        self._master = Master(
            "can", config=_pyxcp_config(timeout, key), transport_layer_interface=bus
        )
        self._open = False

    # -- plumbing -------------------------------------------------------------
    def _xcp(self, what: str, fn: Callable[..., Any], *args: Any) -> Any:
        """Call a pyxcp service; translate its many failure types into XcpCommError."""
        from pyxcp.master.errorhandler import SystemExit as XcpExit
        from pyxcp.master.errorhandler import UnrecoverableError
        from pyxcp.types import XcpResponseError, XcpTimeoutError

        try:
            return fn(*args)
        except XcpTimeoutError as exc:
            raise XcpCommError(f"{what}: no response from the firmware (XCP timeout)") from exc
        except (XcpExit, XcpResponseError) as exc:
            code = _error_code(exc)
            name = _XCP_ERROR_NAMES.get(code, f"0x{code:02X}" if code is not None else "?")
            raise XcpCommError(f"{what}: firmware answered {name}", code) from exc
        except UnrecoverableError as exc:
            raise XcpCommError(f"{what}: no response from the firmware after retries") from exc
        except NotImplementedError as exc:  # pyxcp's pre-action for ERR_ACCESS_LOCKED
            raise XcpCommError(f"{what}: firmware answered ERR_ACCESS_LOCKED", 0x25) from exc

    def __enter__(self) -> GainsClient:
        self._master.__enter__()
        try:
            self._xcp("CONNECT", self._master.connect)
            self._open = True
            status = self._xcp("GET_STATUS", self._master.getStatus)
            if status.resourceProtectionStatus.calpag:
                self._xcp("unlock CAL/PAG", self._master.cond_unlock, "calpag")
        except BaseException:
            self._close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self._close()

    def _close(self) -> None:
        try:
            if self._open:
                try:
                    self._xcp("DISCONNECT", self._master.disconnect)
                except XcpCommError as e:
                    log.debug("disconnect failed: %s", e)
        finally:
            self._open = False
            self._master.close()
            # pyxcp's CAN transport close() signals its listener thread but does not join
            # it; a listener left reading the caller's bus would swallow the next
            # session's first response (measured: a 1-timeout stall per session).
            listener = getattr(self._master.transport, "listener", None)
            if listener is not None and listener.is_alive():
                listener.join(timeout=1.0)

    # -- memory ---------------------------------------------------------------
    def read(self, address: int, length: int) -> bytes:
        """Read memory with absolute SHORT_UPLOADs (a retried one reads the same bytes)."""
        out = bytearray()
        while len(out) < length:
            n = min(MAX_UPLOAD, length - len(out))
            addr = address + len(out)
            out += self._xcp(f"SHORT_UPLOAD 0x{addr:08X}", self._master.shortUpload, n, addr)[:n]
        return bytes(out)

    def _select_page(self, page: int) -> None:
        self._xcp(f"SET_CAL_PAGE {page}", self._master.setCalPage, SET_CAL_PAGE_XCP, 0, page)

    def read_page(self, page: int) -> bytes:
        """The calibration image of page 0 (active) or 1 (working)."""
        self._select_page(page)
        try:
            return self.read(CAL_BASE_ADDR, CAL_SIZE)
        finally:
            if page != calib.PAGE_WORKING:
                self._select_page(calib.PAGE_WORKING)

    def read_active(self) -> Params:
        return unpack_image(self.read_page(calib.PAGE_ACTIVE))

    def read_working(self) -> Params:
        return unpack_image(self.read_page(calib.PAGE_WORKING))

    def status(self) -> CommitStatus:
        return CommitStatus.parse(self.read(STATUS_ADDR, calib.STATUS_SIZE))

    def write_working(self, target: Params) -> list[str]:
        """Write every parameter that differs on the working page; verify the whole page.

        Returns the names written.
        """
        current = self.read_working()
        img = pack_image(target)
        written: list[str] = []
        for p in PARAMS:
            if getattr(current, p.name) == getattr(target, p.name):
                continue
            for start in range(0, p.size, MAX_DOWNLOAD):
                chunk = bytes(img[p.offset + start : p.offset + min(p.size, start + MAX_DOWNLOAD)])
                self._xcp(f"SET_MTA {p.name}", self._master.setMta, p.address + start)
                self._xcp(f"DOWNLOAD {p.name}", self._master.download, chunk)
            written.append(p.name)
        back = self.read_page(calib.PAGE_WORKING)
        if back != bytes(img):
            raise VerifyError("working page read-back differs from the values written")
        return written

    def checksum(self, page: int) -> int:
        """BUILD_CHECKSUM (CRC-32) of a page's calibration image, checked against its content."""
        self._select_page(page)
        try:
            self._xcp("SET_MTA", self._master.setMta, CAL_BASE_ADDR)
            res = self._xcp("BUILD_CHECKSUM", self._master.buildChecksum, CAL_SIZE)
            data = self.read(CAL_BASE_ADDR, CAL_SIZE)
        finally:
            if page != calib.PAGE_WORKING:
                self._select_page(calib.PAGE_WORKING)
        if int(res.checksum) != crc32(data):
            raise VerifyError(f"BUILD_CHECKSUM 0x{int(res.checksum):08X} != CRC-32 of the page")
        return int(res.checksum)

    def request_commit(self, target: Params) -> None:
        """COPY_CAL_PAGE working -> active; GainsRejected with the firmware's reason."""
        try:
            self._xcp("COPY_CAL_PAGE", self._master.copyCalPage, 0, 1, 0, 0)
        except XcpCommError as exc:
            if exc.error_code != 0x22:
                raise
            st = self.status()
            rej = st.rejection
            if rej is None:
                raise
            raise GainsRejected(
                f"firmware rejected the set: {explain(target, rej)}", rej.param, rej.rule
            ) from None

    def wait_applied(
        self,
        before: CommitStatus,
        *,
        tick: Callable[[], None] | None = None,
        timeout: float = DEFAULT_APPLY_TIMEOUT_S,
    ) -> CommitStatus:
        """Wait for the tick that applies the pending commit.

        With ``tick`` (lock-step bench) it is called once; otherwise the
        status block is polled until the applied counter moves, for at most
        ``timeout`` seconds of wall clock.
        """
        if tick is not None:
            tick()
            st = self.status()
            if st.applied == before.applied:
                raise VerifyError("the firmware tick did not apply the pending commit")
            return st
        deadline = time.monotonic() + timeout
        while True:
            st = self.status()
            if st.applied != before.applied:
                return st
            if time.monotonic() >= deadline:
                raise VerifyError(
                    f"commit still pending after {timeout:g} s: is the firmware ticking?"
                )
            time.sleep(POLL_PERIOD_S)

    def store(self, *, timeout: float = DEFAULT_APPLY_TIMEOUT_S) -> None:
        """SET_REQUEST STORE_CAL_REQ, then wait until the slave has written its NVM image."""
        self._xcp("SET_REQUEST", self._master.setRequest, SET_REQUEST_STORE_CAL, 0)
        deadline = time.monotonic() + timeout
        while self._xcp("GET_STATUS", self._master.getStatus).sessionStatus.storeCalRequest:
            if time.monotonic() >= deadline:
                raise XcpCommError(f"NVM store not finished after {timeout:g} s")
            time.sleep(POLL_PERIOD_S)


@dataclass(frozen=True, slots=True)
class PushResult:
    """What a push changed."""

    before: Params
    after: Params
    written: tuple[str, ...]
    status: CommitStatus


def push(
    bus: can.BusABC,
    changes: Mapping[str, int] | Params,
    *,
    tick: Callable[[], None] | None = None,
    timeout: float = DEFAULT_TIMEOUT_S,
    apply_timeout: float = DEFAULT_APPLY_TIMEOUT_S,
    store: bool = False,
) -> PushResult:
    """Write, commit and verify a parameter set on a running firmware.

    Parameters
    ----------
    bus : can.BusABC
        Open bus to the firmware (not shut down here).
    changes : mapping of table name -> raw int, or Params
        Parameters to change (others keep their active values), or a whole set.
    tick : callable, optional
        Lock-step bench: advance the firmware by one tick (it calls
        ``take_commit`` at its start).  Without it the push polls until a
        real-time firmware has applied the commit.
    timeout : float > 0
        pyxcp response timeout per command (s).
    apply_timeout : float > 0
        Real-time only: longest wait for the applying tick (s).
    store : bool
        Also write the new active set to the firmware's NVM.

    Raises
    ------
    GainsRejected
        The firmware refused the set (active set untouched).
    VerifyError, XcpCommError
        Read-back mismatch or communication failure.
    KeyError
        Unknown parameter name.
    """
    with GainsClient(bus, timeout=timeout) as client:
        before = client.read_active()
        target = changes if isinstance(changes, Params) else merged(before, changes)
        written = client.write_working(target)
        before_status = client.status()
        client.request_commit(target)
        status = client.wait_applied(before_status, tick=tick, timeout=apply_timeout)
        after = client.read_active()
        if after != target:
            raise VerifyError("active set read back after the commit differs from the set pushed")
        if store:
            client.store(timeout=apply_timeout)
    return PushResult(before, after, tuple(written), status)


def read_active(bus: can.BusABC, *, timeout: float = DEFAULT_TIMEOUT_S) -> Params:
    """The firmware's active set."""
    with GainsClient(bus, timeout=timeout) as client:
        return client.read_active()


# ---------------------------------------------------------------------------
# files
# ---------------------------------------------------------------------------
def to_json(values: Params) -> dict[str, Any]:
    """A saved set: raw values (exact) with the physical value and unit beside them."""
    return {
        "format": SAVE_FORMAT,
        "version": SAVE_VERSION,
        "layout_id": f"0x{layout_id():08X}",
        "params": {
            p.name: {
                "raw": getattr(values, p.name),
                "value": format_physical(p, getattr(values, p.name)),
                "unit": p.unit,
            }
            for p in PARAMS
        },
    }


def save(path: str | os.PathLike[str], values: Params) -> None:
    Path(path).write_text(json.dumps(to_json(values), indent=2) + "\n", encoding="utf-8")


def load(path: str | os.PathLike[str]) -> dict[str, int]:
    """Raw values by table name from a saved file (the raw field is authoritative)."""
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not JSON ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(doc, dict) or doc.get("format") != SAVE_FORMAT:
        raise ValueError(f"{path}: not a {SAVE_FORMAT} file")
    if doc.get("version") != SAVE_VERSION:
        raise ValueError(f"{path}: unsupported version {doc.get('version')!r}")
    params = doc.get("params")
    if not isinstance(params, dict):
        raise ValueError(f"{path}: no 'params' object")
    out: dict[str, int] = {}
    for name, entry in params.items():
        if name not in PARAM_BY_NAME:
            raise ValueError(f"{path}: unknown parameter {name!r}")
        raw = entry.get("raw") if isinstance(entry, dict) else None
        if not isinstance(raw, int) or isinstance(raw, bool):
            raise ValueError(f"{path}: {name} has no integer 'raw' value")
        out[name] = raw
    return out
