"""The XCP client: a pyxcp session with the firmware over a caller-owned python-can bus.

pyxcp's ``Master`` gets the bus as its ``transport_layer_interface`` (it never
opens one itself here).  The parameter table (:mod:`firmware_model.params`)
gives addresses, types and sizes.

A change of the active set is two steps around the firmware tick that
applies it, so that whoever owns the tick (the lock-step bench's loop, or a
real firmware on its own timer) stays in charge of it:

1. :meth:`GainsClient.stage`: read the active set, merge the changes, write
   every changed parameter to the working page (SET_MTA + DOWNLOAD each,
   absolute, so pyxcp's timeout retry rewrites the same bytes), read the
   whole working page back and compare, then COPY_CAL_PAGE working ->
   active: the firmware validates the whole set at once and either makes it
   pending for its next tick or refuses it (:class:`GainsRejected`, naming
   the parameter and the rule from the slave's status block);
2. the firmware ticks (a lock-step loop runs its tick; a real-time
   firmware is waited for by polling the status block,
   :meth:`GainsClient.wait_applied`);
3. :meth:`GainsClient.confirm`: the commit was applied, and the active page
   read back equals the staged set.

:func:`push` does the three for a caller that owns no tick.  Values are raw
integers keyed by table name (``{"ilc_m0_q16": 60 << 16}``);
:func:`host.gains.units.parse_assignments` makes them from CLI text.

A session holds the bus's master lock (:mod:`host.gains.lock`) from before
CONNECT to after DISCONNECT: a second master of this machine fails at once
with :class:`~host.gains.lock.MasterBusy`, having sent nothing.

Truth after a failure: once the commit has been requested (COPY_CAL_PAGE
sent, whether or not its answer came back), a failure of any later step
does not decide the outcome.  :meth:`GainsClient.settle` finds it out:
a fresh session (reconnect; the working page reloads from the active one),
a commit still pending after the apply timeout withdrawn (the working page,
now the active set, committed over it), and the active set read back.  It
is the pushed set: the push succeeded (the result says what went wrong on
the way); it is the set before: the push failed, and says so; it cannot be
read: the error says the outcome is unknown.
"""

from __future__ import annotations

import logging
import math
import struct
import time
import zlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import SimpleNamespace
from typing import TYPE_CHECKING, Any, TypeVar

import can

from dbc import PERIOD_S, XCP_MASTER_ID, XCP_SLAVE_ID
from firmware_model import calibration as calib
from firmware_model.params import CAL_BASE_ADDR, CAL_SIZE, PARAMS, Params, pack_image, unpack_image
from firmware_model.xcp_slave import (
    MAX_DOWNLOAD,
    MAX_UPLOAD,
    SESSION_IDLE_TICKS,
    SET_CAL_PAGE_XCP,
    SET_REQUEST_STORE_CAL,
    STATUS_ADDR,
    Cmd,
    Err,
    compute_key,
)
from host.base.errors import DeviceError, InputError
from host.gains.lock import MasterLock
from host.gains.rules import explain
from host.gains.units import merged

if TYPE_CHECKING:  # pyxcp is imported with the first session (_open)
    from pyxcp.master import Master

R = TypeVar("R")

log = logging.getLogger(__name__)

DEFAULT_TIMEOUT_S = 0.5
"""pyxcp response timeout per command (s); pyxcp retries a timed-out command twice."""
DEFAULT_APPLY_TIMEOUT_S = 1.0
"""How long a real-time push waits for the firmware tick that applies a commit (s)."""
POLL_PERIOD_S = 0.002
"""Pause between status polls while waiting for the tick on a real-time bench (s)."""
DRAIN_MAX_FRAMES = 100_000
"""Bound on the frames dropped from the bus's queue before a session (a busy bus)."""
SETTLE_ATTEMPTS = 3
"""Fresh sessions :meth:`GainsClient.settle` tries before it calls the outcome unknown."""
QUIET_MAX_TIMEOUTS = 5
"""Longest wait for a quiet bus before a fresh session, in response timeouts
(:meth:`GainsClient.reconnect`)."""
IN_SESSION_QUIET_MAX_S = SESSION_IDLE_TICKS * PERIOD_S / 2
"""Longest quiet wait inside a session (after its CONNECT): half the time after which the
slave ends a session without commands (1 s)."""


def _error_name(code: int | None) -> str:
    """``ERR_OUT_OF_RANGE`` for 0x22: the slave's own error table names the code."""
    try:
        return f"ERR_{Err(code).name}" if code is not None else "?"
    except ValueError:
        return f"0x{code:02X}"


class XcpCommError(DeviceError):
    """The XCP conversation failed: timeout, negative response, lost session."""

    def __init__(self, message: str, error_code: int | None = None) -> None:
        super().__init__(message)
        self.error_code = error_code


class VerifyError(DeviceError):
    """Read-back after a write or a commit differs from what was sent."""


class StoreError(DeviceError):
    """The firmware answered a store request but did not write its NVM image."""


class GainsRejected(InputError):
    """The firmware refused a commit; the message names the parameter and the rule."""

    def __init__(self, message: str, param: str, rule: calib.Rule) -> None:
        super().__init__(message)
        self.param = param
        self.rule = rule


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
    store_state: calib.StoreState = calib.StoreState.NONE
    stores: int = 0

    @classmethod
    def parse(cls, data: bytes) -> CommitStatus:
        state, rule, index, faults, applied, requests, store, stores = struct.unpack(
            "<BBBBHHBB", data
        )
        return cls(
            calib.CommitState(state),
            calib.Rule(rule),
            index,
            faults,
            applied,
            requests,
            calib.StoreState(store),
            stores,
        )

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
            "General": {
                "seed_n_key_function": seed_n_key,
                "connect_retries": 1,
            },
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
    policy : pyxcp frame acquisition policy, optional
        Handed to pyxcp's ``Master`` (a DAQ processor: :mod:`host.gains.daq`).

    ``commit``: ``(before, target)`` once a commit has been requested in this
    session (the answer may have been lost), for :meth:`settle`.
    """

    def __init__(
        self,
        bus: can.BusABC,
        *,
        timeout: float = DEFAULT_TIMEOUT_S,
        key: Callable[[bytes], bytes] = compute_key,
        policy: Any = None,
    ) -> None:
        self.bus = bus
        self._timeout = timeout
        self._key = key
        self._policy = policy
        self._master: Any = None  # created in __enter__, once the bus is this session's
        self._open = False
        self._lock = MasterLock(bus)
        self.commit: tuple[Params, Params] | None = None

    # -- plumbing -------------------------------------------------------------
    @property
    def master(self) -> Master:
        """pyxcp's ``Master`` of the open session."""
        return self._master

    def call(self, what: str, fn: Callable[..., R], *args: object) -> R:
        """Call a pyxcp service of this session; its failures as :class:`XcpCommError`."""
        return self._xcp(what, fn, *args)

    def _xcp(self, what: str, fn: Callable[..., Any], *args: Any) -> Any:
        """Call a pyxcp service; translate its many failure types into XcpCommError."""
        from construct import ConstructError
        from pyxcp.master.errorhandler import SystemExit as XcpExit
        from pyxcp.master.errorhandler import UnrecoverableError
        from pyxcp.types import XcpResponseError, XcpTimeoutError

        try:
            return fn(*args)
        except XcpTimeoutError as exc:
            raise XcpCommError(f"{what}: no response from the firmware (XCP timeout)") from exc
        except (XcpExit, XcpResponseError) as exc:
            code = _error_code(exc)
            name = _error_name(code)
            raise XcpCommError(f"{what}: firmware answered {name}", code) from exc
        except UnrecoverableError as exc:
            raise XcpCommError(f"{what}: no response from the firmware after retries") from exc
        except NotImplementedError as exc:  # pyxcp's pre-action for ERR_ACCESS_LOCKED
            raise XcpCommError(
                f"{what}: firmware answered ERR_ACCESS_LOCKED", Err.ACCESS_LOCKED
            ) from exc
        except ConstructError as exc:  # an answer that does not parse as this command's
            raise XcpCommError(
                f"{what}: an answer that is not this command's (a late one, after a timeout)"
            ) from exc

    def __enter__(self) -> GainsClient:
        from pyxcp.master import Master

        self._lock.acquire()
        try:
            # pyxcp's listener starts reading the bus when the master is built: drop what
            # the bus queued before (another session's answers) first
            self._drain()
            self._master = Master(
                "can",
                config=_pyxcp_config(self._timeout, self._key),
                transport_layer_interface=self.bus,
                policy=self._policy,
            )
            # pyxcp 0.29's error handler looks its settings up one level too deep
            # (master.config is already the General section): it finds none, keeps the
            # error matrix's retry counts (what we want; the General default, -1, would
            # retry forever) and prints a rich dump of the last frames on stdout at every
            # timeout (what we do not).  Give it the one setting to find.
            self._master.config.general = SimpleNamespace(diagnostics_on_failure=False)
            self._master.__enter__()
        except BaseException:
            self._lock.release()
            raise
        try:
            self._connect()
        except BaseException:
            self._close()
            raise
        return self

    def _drain(self) -> None:
        """Drop what the bus queued before the session: another master's answers among them.

        The filters go first: an earlier pyxcp session leaves its own on the bus,
        and ``recv(timeout=0)`` returns None at the first frame a filter rejects.
        """
        self.bus.set_filters(None)
        for _ in range(DRAIN_MAX_FRAMES):
            if self.bus.recv(timeout=0) is None:
                return

    def _connect(self, *, quiet: int = 0) -> None:
        """CONNECT, then unlock CAL/PAG if the slave locked it (``quiet`` > 0: first wait for
        the answers to a retried CONNECT, :meth:`_quiet` with that patience)."""
        try:
            self._xcp("CONNECT", self._master.connect)
        except XcpCommError as exc:
            if exc.error_code is None:
                raise XcpCommError(
                    "CONNECT: no response from the firmware (XCP timeout): it is not on this "
                    "bus, or it is in session with another master"
                ) from exc
            raise
        self._open = True
        if quiet:
            self._quiet(quiet, limit_s=IN_SESSION_QUIET_MAX_S)
        status = self._xcp("GET_STATUS", self._master.getStatus)
        if status.resourceProtectionStatus.calpag:
            self._xcp("unlock CAL/PAG", self._master.cond_unlock, "calpag")

    def reconnect(self, patience: int = 1) -> None:
        """End the session as well as it goes and open a fresh one (the lock is kept).

        The old session's answers still on their way (late ones, after a timeout) are
        waited for until the slave has been quiet for ``patience`` timeouts, and dropped, so that
        none is taken for the new session's; so are the answers to a CONNECT that pyxcp
        retried, before the new session's first command.  A slave stalled past its
        master's timeout (measured: a loaded machine's) put every later answer one out
        of step, and the read-back of a withdrawn commit failed on ERR_ACCESS_LOCKED.
        """
        if self._open:
            self._disconnect()
        self._quiet(patience)
        self._connect(quiet=patience)

    def _clear_answers(self) -> None:
        """Drop the answers pyxcp's listener queued and no command has taken."""
        transport = self._master.transport
        with transport.resQueue_condition:
            transport.resQueue.clear()

    def _quiet(self, patience: int = 1, *, limit_s: float = math.inf) -> None:
        """Drop answers as they come until none has come for ``patience`` response timeouts
        (in all at most :data:`QUIET_MAX_TIMEOUTS` more, and at most ``limit_s``)."""
        transport = self._master.transport
        window = min(patience * self._timeout, limit_s)
        now = time.monotonic()
        deadline = now + min(window + QUIET_MAX_TIMEOUTS * self._timeout, limit_s)
        quiet_at = now + window
        with transport.resQueue_condition:
            while True:
                now = time.monotonic()
                if transport.resQueue:
                    transport.resQueue.clear()
                    quiet_at = now + window
                end = min(quiet_at, deadline)
                if now >= end:
                    return
                transport.resQueue_condition.wait(timeout=end - now)

    def _disconnect(self) -> bool:
        """DISCONNECT as one frame, its answer awaited up to the timeout but never retried;
        True if it came (False: it may still come, and be taken for the next CONNECT's).

        pyxcp's own disconnect retries a lost answer with SYNCH, which a slave
        that did disconnect never answers: measured to hang for good.  Sent
        raw, a lost DISCONNECT costs one timeout: the slave ends an idle
        session by itself (:data:`firmware_model.xcp_slave.SESSION_IDLE_TICKS`).
        The answer is awaited so that it cannot arrive after the next CONNECT
        and be taken for its answer, which puts every later answer one out of
        step (measured with a slave whose answer came 5 ms late).
        """
        self._open = False
        self._clear_answers()
        try:
            self.bus.send(
                can.Message(
                    arbitration_id=XCP_MASTER_ID,
                    data=bytes([Cmd.DISCONNECT]),  # as pyxcp sends it: no padding
                    is_extended_id=False,
                )
            )
        except can.CanError as e:
            log.debug("disconnect failed: %s", e)
            return True  # nothing was sent: no answer is on its way
        transport = self._master.transport
        deadline = time.monotonic() + self._timeout
        with transport.resQueue_condition:
            while not transport.resQueue:
                left = deadline - time.monotonic()
                if left <= 0:
                    log.debug("no answer to DISCONNECT within %g s", self._timeout)
                    break
                transport.resQueue_condition.wait(timeout=left)
            answered = bool(transport.resQueue)
            transport.resQueue.clear()
        return answered

    def __exit__(self, *exc: object) -> None:
        self._close()

    def _close(self) -> None:
        try:
            if self._open and not self._disconnect():
                self._quiet()  # its late answer is not left for the next session's CONNECT
        finally:
            self._open = False
            try:
                self._master.close()
                # pyxcp's CAN transport close() signals its listener thread but does not
                # join it; a listener left reading the caller's bus would swallow the next
                # session's first response (measured: a 1-timeout stall per session).
                listener = getattr(self._master.transport, "listener", None)
                if listener is not None and listener.is_alive():
                    listener.join(timeout=1.0)
            finally:
                self._lock.release()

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
        """The calibration image of page 0 (active) or 1 (working), checked by its checksum.

        After a lost answer pyxcp resynchronises and repeats the command; an
        answer that comes after its timeout is then taken for the next command's,
        and every read after it is one answer out of step, silently (measured
        with 5 ms timeouts on a loaded machine).  The page's BUILD_CHECKSUM
        (the slave's CRC-32 of it) is compared with what was read: a page read
        out of step is a VerifyError, never a set.
        """
        return self._checked_page(page)[0]

    def _checked_page(self, page: int) -> tuple[bytes, int]:
        self._select_page(page)
        try:
            data = self.read(CAL_BASE_ADDR, CAL_SIZE)
            self._xcp("SET_MTA", self._master.setMta, CAL_BASE_ADDR)
            res = self._xcp("BUILD_CHECKSUM", self._master.buildChecksum, CAL_SIZE)
        finally:
            if page != calib.PAGE_WORKING:
                self._select_page(calib.PAGE_WORKING)
        crc = int(res.checksum)
        if crc != zlib.crc32(data):
            raise VerifyError(
                f"page {page} read back does not match its BUILD_CHECKSUM 0x{crc:08X} "
                "(answers out of step after a timeout)"
            )
        return data, crc

    def read_active(self) -> Params:
        return unpack_image(self.read_page(calib.PAGE_ACTIVE))

    def read_working(self) -> Params:
        return unpack_image(self.read_page(calib.PAGE_WORKING))

    def status(self) -> CommitStatus:
        data = self.read(STATUS_ADDR, calib.STATUS_SIZE)
        try:
            return CommitStatus.parse(data)
        except ValueError:  # not a status block: an answer out of step (see read_page)
            raise XcpCommError(f"status block read back garbled: {data.hex()}") from None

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
        return self._checked_page(page)[1]

    def request_commit(self, target: Params) -> None:
        """COPY_CAL_PAGE working -> active; GainsRejected with the firmware's reason."""
        try:
            self._xcp("COPY_CAL_PAGE", self._master.copyCalPage, 0, 1, 0, 0)
        except XcpCommError as exc:
            if exc.error_code != Err.OUT_OF_RANGE:
                raise
            st = self.status()
            rej = st.rejection
            if rej is None:
                raise
            raise GainsRejected(
                f"firmware rejected the set: {explain(target, rej)}", rej.param, rej.rule
            ) from None

    def wait_applied(
        self, before: CommitStatus, *, timeout: float = DEFAULT_APPLY_TIMEOUT_S
    ) -> CommitStatus:
        """Poll the status block until the applied counter moves past ``before``'s.

        For a firmware on its own timer; gives up after ``timeout`` seconds
        of wall clock (VerifyError).
        """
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

    def stage(self, changes: Mapping[str, int] | Params) -> StagedCommit:
        """Write the changed set and request its commit (step 1 of the module docstring)."""
        before = self.read_active()
        target = changes if isinstance(changes, Params) else merged(before, changes)
        written = self.write_working(target)
        status = self.status()
        self.commit = (before, target)
        try:
            self.request_commit(target)
        except GainsRejected:
            self.commit = None  # refused: the firmware changed nothing
            raise
        return StagedCommit(before, target, tuple(written), status)

    def confirm(self, staged: StagedCommit) -> PushResult:
        """After the applying tick: the commit was applied and the active set is the staged one."""
        status = self.status()
        if status.applied == staged.status.applied:
            raise VerifyError("the firmware tick did not apply the pending commit")
        after = self.read_active()
        if after != staged.target:
            raise VerifyError("active set read back after the commit differs from the set pushed")
        return PushResult(staged.before, after, staged.written, status)

    def settle(self, error: Exception, *, apply_timeout: float = 0.0) -> PushResult:
        """The outcome of a push that failed after its commit was requested (module docstring).

        Returns the result if the pushed set is active; raises the error (with
        what was verified) if the set before it is; raises XcpCommError if the
        active set cannot be read.  ``apply_timeout``: how long a pending
        commit may still take to apply before it is withdrawn (0: at once).
        """
        assert self.commit is not None
        before, target = self.commit
        deadline = time.monotonic() + apply_timeout
        last: Exception = error
        for attempt in range(SETTLE_ATTEMPTS):
            try:
                self.reconnect(patience=attempt + 1)  # a slower slave each time
                status = self.status()
                while status.state == calib.CommitState.PENDING:
                    if time.monotonic() >= deadline:
                        self._withdraw()
                        break
                    time.sleep(POLL_PERIOD_S)
                    status = self.status()
                after = self.read_active()
            except (XcpCommError, VerifyError) as exc:
                last = exc
                continue
            self.commit = None
            if after == target:
                written = tuple(
                    p.name for p in PARAMS if getattr(before, p.name) != getattr(target, p.name)
                )
                return PushResult(before, after, written, status, note=f"after: {error}")
            if after == before:
                raise type(error)(f"{error}; the set was not applied (verified)") from error
            raise VerifyError(
                f"{error}; the active set read back is neither the one before nor the one "
                "pushed: another tool changed it"
            ) from error
        raise XcpCommError(
            f"{error}; the outcome is unknown (read-back failed: {last}): "
            "check with `pneubench gains get`"
        ) from error

    def _withdraw(self) -> None:
        """Replace a pending commit no tick took by the active set itself (a no-op commit).

        A fresh session's working page is the active page, so committing it
        makes the pending set the one already running.
        """
        self._xcp("COPY_CAL_PAGE (withdraw)", self._master.copyCalPage, 0, 1, 0, 0)

    def store(self, *, timeout: float = DEFAULT_APPLY_TIMEOUT_S) -> CommitStatus:
        """SET_REQUEST STORE_CAL_REQ; wait for the request to end; check that it stored.

        Raises StoreError when the firmware has no NVM to write or the write
        failed (the active set is unchanged either way).
        """
        before = self.status()
        self._xcp("SET_REQUEST", self._master.setRequest, SET_REQUEST_STORE_CAL, 0)
        deadline = time.monotonic() + timeout
        while self._xcp("GET_STATUS", self._master.getStatus).sessionStatus.storeCalRequest:
            if time.monotonic() >= deadline:
                raise XcpCommError(f"NVM store not finished after {timeout:g} s")
            time.sleep(POLL_PERIOD_S)
        st = self.status()
        if st.store_state == calib.StoreState.STORED and st.stores != before.stores:
            return st
        if st.store_state == calib.StoreState.NO_NVM:
            raise StoreError(
                "the firmware has no NVM image to write (start it with --nvm FILE)"
                ": the set is active but not stored"
            )
        raise StoreError(
            f"the firmware did not store the set (store state "
            f"{st.store_state.name}): the set is active but not stored"
        )


@dataclass(frozen=True, slots=True)
class StagedCommit:
    """A set written to the working page and accepted by the firmware, pending its next tick."""

    before: Params
    target: Params
    written: tuple[str, ...]
    status: CommitStatus
    """The status block read just before the commit request."""


@dataclass(frozen=True, slots=True)
class PushResult:
    """What a push changed."""

    before: Params
    after: Params
    written: tuple[str, ...]
    status: CommitStatus
    note: str = ""
    """What went wrong on the way to a push that succeeded (read back after the error)."""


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
        Makes the firmware tick once (a test's stand-in for its timer).
        Without it the push polls until a real-time firmware has applied
        the commit.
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
        try:
            staged = client.stage(changes)
            if tick is not None:
                tick()
            else:
                client.wait_applied(staged.status, timeout=apply_timeout)
            result = client.confirm(staged)
        except (XcpCommError, VerifyError) as exc:
            if client.commit is None:
                raise  # no commit was requested: nothing changed
            if tick is not None:
                tick()  # the tick that takes a commit still pending (a no-op otherwise)
            result = client.settle(exc, apply_timeout=0.0 if tick is not None else apply_timeout)
        client.commit = None
        if store:
            client.store(timeout=apply_timeout)
    return result


def read_active(bus: can.BusABC, *, timeout: float = DEFAULT_TIMEOUT_S) -> Params:
    """The firmware's active set."""
    with GainsClient(bus, timeout=timeout) as client:
        return client.read_active()
