"""Calibration pages: the active set the controller runs on and the working page XCP writes.

The firmware keeps two copies of the calibration image laid out by
:mod:`firmware_model.params`:

* page 0, the **active** page: what the control step reads.  XCP may read
  it but never writes it.
* page 1, the **working** page: the host writes it freely over XCP; the
  controller never looks at it.

A commit (XCP ``COPY_CAL_PAGE`` from page 1 to page 0) validates the whole
working page at once.  A valid set becomes *pending*; the node swaps it in
with :meth:`Calibration.take_commit` at the start of its next 100 Hz tick,
so no control step ever runs on a mixed set.  A rejected set changes
nothing but the status and fault bit 3.

Validation, in this order, reporting the first failure:

1. every parameter inside its ``[min_raw, max_raw]`` from the table;
2. eq. 52, ``rho(I - MP) < 1`` for the ILC of eq. 58 with
   ``M = [[m0, 0], [m1, m0]]`` and the nominal ``P = [[P1, 0], [P2, P1]]``
   of eq. 55 (``P1 = 9.95e-5``, ``P2 = 0.99 P1``): the eigenvalue is
   ``1 - m0 P1``, and eq. 57 keeps it in ``[0, 1)``: ``0 < m0 <= 1/P1``
   (10050 V/m; beyond it the eigenvalue turns negative and the trial error
   alternates in sign, which ``|1 - m0 P1| < 1`` alone would allow up to
   ``2/P1``);
3. eq. 52, ``sigma((I - MP) / 2) < 1`` with sigma the largest singular
   value (the definition under eq. 43; eq. 57 prints a Frobenius norm,
   which is larger, see docs/modelling.md).  For the lower-triangular
   ``I - MP = [[a, 0], [-b, a]]`` with ``a = 1 - m0 P1`` and
   ``b = m0 P2 + m1 P1`` the largest singular value is
   ``(|b| + sqrt(4 a^2 + b^2)) / 2``, so the condition is exactly
   ``a^2 < 4 - 2 |b|``;
4. the saturation bound of the text after eq. 56: a gain times the full
   stroke must not exceed the valve saturation,
   ``|m0|, |m1| <= u_max / 0.2 m`` (60 V/m for 12 V).

The learning ILC's convergence condition at DC (``-f <= Lp / C(1) < 2 - f``,
:func:`firmware_model.controllers.learning_dc_ok`) is deliberately not a
commit rule: eq. 58's gains are also the learning ILC's feedback, and a set
tuned for ControllerSelect 0 must not be refused for the sake of a learning
gain it does not use.  The learning ILC checks it itself whenever its
coefficients are derived, and does not learn while it fails; the host warns.

Every test is exact integer arithmetic on the raw values.

Thread safety: the XCP adapter thread calls the write / commit side, the
control tick calls :meth:`take_commit` and :meth:`fault_flags`; one lock
guards all state.

Pure: standard library only, integers only, no I/O, no clock.
"""

from __future__ import annotations

import struct
import threading
from dataclasses import dataclass
from enum import IntEnum

from firmware_model import codec
from firmware_model.params import (
    CAL_SIZE,
    PADDING_OFFSETS,
    PARAM_BY_NAME,
    PARAMS,
    Q16_ONE,
    Params,
    default_params,
    pack_image,
    range_error,
    unpack_image,
)

P_DEN = 1_000_000_000
"""Denominator of the nominal plant samples below (1e-9 resolution)."""
P1_NUM = 99_500
"""Eq. 55: P1 = 9.95e-5 m/V, first Markov parameter of 0.01/(s+1) at T = 0.01 s."""
P2_NUM = 98_505
"""Eq. 55: P2 = 0.99 * P1 = 9.8505e-5 m/V."""
STROKE_UM = 200_000
"""Maximum rod displacement used for the saturation bound (0.2 m, text after eq. 56)."""

FAULT_NVM = codec.FAULT_NVM_DEFAULTS
"""CONTROLLER_STATUS.FaultFlags bit 2: NVM image missing or corrupt, defaults in use."""
FAULT_COMMIT_REJECTED = codec.FAULT_CAL_REJECTED
"""CONTROLLER_STATUS.FaultFlags bit 3: the last calibration commit was rejected."""

PAGE_ACTIVE = 0
PAGE_WORKING = 1

NO_PARAM = 0xFF
"""Parameter index reported when no parameter is concerned."""


class Rule(IntEnum):
    """Which validation rule a rejected set broke (the status byte the host reads)."""

    NONE = 0
    RANGE = 1
    RHO = 2
    SIGMA = 3
    SATURATION = 4


RULE_TEXT: dict[Rule, str] = {
    Rule.NONE: "no rule broken",
    Rule.RANGE: "outside the table's [min, max]",
    Rule.RHO: "eqs. 52/57: rho(I - MP) = 1 - m0*P1 in [0, 1) violated (needs 0 < m0*P1 <= 1)",
    Rule.SIGMA: "eq. 52: sigma((I - MP)/2) < 1 violated",
    Rule.SATURATION: "saturation bound |gain| * 0.2 m <= u_max violated",
}


class CommitState(IntEnum):
    """State of the last commit request, as reported in the status block."""

    IDLE = 0
    PENDING = 1
    APPLIED = 2
    REJECTED = 3


@dataclass(frozen=True, slots=True)
class Rejection:
    """Why a parameter set was refused: the parameter and the rule."""

    param: str
    rule: Rule

    @property
    def param_index(self) -> int:
        return next(i for i, p in enumerate(PARAMS) if p.name == self.param)

    def __str__(self) -> str:
        return f"{self.param}: {RULE_TEXT[self.rule]}"


def _rho_ok(m0_raw: int) -> bool:
    """0 < m0 P1 <= 1, i.e. the eigenvalue 1 - m0 P1 in [0, 1) (eq. 57; m0 = m0_raw / 2^16)."""
    return m0_raw > 0 and m0_raw * P1_NUM <= Q16_ONE * P_DEN


def _sigma_ok(m0_raw: int, m1_raw: int) -> bool:
    """a^2 < 4 - 2|b| scaled by D = 2^16 * 1e9: a_n^2 < 4 D^2 - 2 |b_n| D."""
    d = Q16_ONE * P_DEN
    a_n = d - m0_raw * P1_NUM
    b_n = m0_raw * P2_NUM + m1_raw * P1_NUM
    return a_n * a_n < 4 * d * d - 2 * abs(b_n) * d


def _saturation_ok(gain_raw: int, u_max_mv: int) -> bool:
    """|gain| [V/m] * STROKE [m] <= u_max [V], i.e. |g| * STROKE_UM <= u_max_mv * 2^16 * 1000."""
    return abs(gain_raw) * STROKE_UM <= u_max_mv * Q16_ONE * 1000


def validate(values: Params) -> Rejection | None:
    """Check a whole parameter set; the first broken rule, or None if it may be used."""
    name = range_error(values)
    if name is not None:
        return Rejection(name, Rule.RANGE)
    m0 = values.ilc_m0_q16
    m1 = values.ilc_m1_q16
    if not _rho_ok(m0):
        return Rejection("ilc_m0_q16", Rule.RHO)
    if not _sigma_ok(m0, m1):
        return Rejection("ilc_m1_q16", Rule.SIGMA)
    u_max = values.u_max_mv
    for gain in ("ilc_m0_q16", "ilc_m1_q16"):
        if not _saturation_ok(getattr(values, gain), u_max):
            return Rejection(gain, Rule.SATURATION)
    return None


class StoreState(IntEnum):
    """What became of the last NVM store request (XCP SET_REQUEST STORE_CAL_REQ)."""

    NONE = 0
    STORING = 1
    STORED = 2
    NO_NVM = 3
    """The firmware has no NVM to write (a bench firmware started without an image file)."""
    FAILED = 4


STATUS_SIZE = 10
"""Bytes of :meth:`Calibration.status_image`."""


class Calibration:
    """Active and working calibration pages with an all-or-nothing commit.

    Parameters
    ----------
    active : Params, optional
        The set the controller starts on (defaults if omitted).  It must
        pass :func:`validate`; :mod:`firmware_model.nvm` guarantees that
        for a loaded image.
    fault_flags : int
        Initial fault bits, e.g. :data:`FAULT_NVM` from the NVM load.
    """

    def __init__(self, active: Params | None = None, *, fault_flags: int = 0) -> None:
        values = active if active is not None else default_params()
        bad = validate(values)
        if bad is not None:
            raise ValueError(f"initial calibration set invalid: {bad}")
        self._lock = threading.Lock()
        self._active_img = bytes(pack_image(values))
        self._working = bytearray(self._active_img)
        self._pending_img: bytes | None = None
        self._faults = fault_flags & 0xFF
        self._state = CommitState.IDLE
        self._last: Rejection | None = None
        self._applied = 0
        self._requests = 0
        self._store_requested = False
        self._store_state = StoreState.NONE
        self._stores = 0

    # ---- the node's side -------------------------------------------------
    def take_commit(self) -> Params | None:
        """Swap a pending set in; call once at the start of a control tick.

        Returns the new active set, or None when nothing is pending.
        """
        with self._lock:
            if self._pending_img is None:
                return None
            self._active_img = self._pending_img
            self._pending_img = None
            self._state = CommitState.APPLIED
            self._applied = (self._applied + 1) & 0xFFFF
            img = self._active_img
        return unpack_image(img)

    def fault_flags(self) -> int:
        """Fault bits this module owns (bit 2 NVM, bit 3 commit rejected)."""
        with self._lock:
            return self._faults

    def active(self) -> Params:
        """The set the controller currently runs on."""
        with self._lock:
            img = self._active_img
        return unpack_image(img)

    # ---- the XCP side ----------------------------------------------------
    def read(self, page: int, offset: int, length: int) -> bytes:
        """Bytes ``[offset, offset+length)`` of a page (caller checks bounds)."""
        with self._lock:
            src = self._active_img if page == PAGE_ACTIVE else self._working
            return bytes(src[offset : offset + length])

    def write_working(self, offset: int, data: bytes) -> None:
        """Absolute write into the working page (caller checks bounds and padding).

        The struct's padding (:data:`~firmware_model.params.PADDING_OFFSETS`)
        stays zero: a write that touches it raises IndexError, nothing written.
        """
        if offset < 0 or offset + len(data) > CAL_SIZE:
            raise IndexError("write outside the calibration image")
        if touches_padding(offset, len(data)):
            raise IndexError("write into the calibration struct's padding")
        with self._lock:
            self._working[offset : offset + len(data)] = data

    def reset_working(self) -> None:
        """Working page := active page (session start, COPY_CAL_PAGE 0 -> 1)."""
        with self._lock:
            self._working[:] = self._active_img

    def request_commit(self) -> Rejection | None:
        """Validate the working page; if valid, make it pending for the next tick.

        A rejection changes neither the active set nor an earlier pending
        set; it sets fault bit 3 until the next accepted request.  Repeating
        a request (a retried COPY_CAL_PAGE) is harmless: the same set is
        made pending again.
        """
        with self._lock:
            img = bytes(self._working)
            self._requests = (self._requests + 1) & 0xFFFF
            bad = validate(unpack_image(img))
            if bad is not None:
                self._state = CommitState.REJECTED
                self._last = bad
                self._faults |= FAULT_COMMIT_REJECTED
                return bad
            self._pending_img = img
            self._state = CommitState.PENDING
            self._last = None
            self._faults &= ~FAULT_COMMIT_REJECTED
            return None

    def request_store(self) -> None:
        """Ask for the active set to be written to NVM (XCP SET_REQUEST STORE_CAL_REQ).

        The request stays pending (GET_STATUS shows STORE_CAL_REQ) until the
        NVM side reports :meth:`store_done` or :meth:`store_failed`; the
        status block then says which.
        """
        with self._lock:
            self._store_requested = True
            self._store_state = StoreState.STORING

    def store_requested(self) -> bool:
        with self._lock:
            return self._store_requested

    def take_store(self) -> Params | None:
        """The active set to store, if a store was requested (it stays pending until the NVM
        side says :meth:`store_done` or :meth:`store_failed`)."""
        with self._lock:
            if not self._store_requested:
                return None
            img = self._active_img
        return unpack_image(img)

    def store_done(self) -> None:
        """The NVM image was written: clear fault bit 2 and the request."""
        with self._lock:
            self._faults &= ~FAULT_NVM
            self._store_requested = False
            self._store_state = StoreState.STORED
            self._stores = (self._stores + 1) & 0xFF

    def store_failed(self, state: StoreState) -> None:
        """The store did not happen (``StoreState.NO_NVM`` or ``FAILED``): end the request."""
        with self._lock:
            self._store_requested = False
            self._store_state = state

    def status_image(self) -> bytes:
        """The read-only status block the host reads to explain a commit.

        Layout (little-endian): state u8, rule u8, parameter index u8
        (0xFF: none), fault flags u8, commits applied u16, commit requests
        u16 (both wrap at 2^16), NVM store state u8 (:class:`StoreState`),
        NVM stores done u8 (wraps at 256).
        """
        with self._lock:
            last = self._last
            rule = last.rule if last is not None else Rule.NONE
            index = last.param_index if last is not None else NO_PARAM
            return struct.pack(
                "<BBBBHHBB",
                self._state,
                rule,
                index,
                self._faults,
                self._applied,
                self._requests,
                self._store_state,
                self._stores,
            )


def touches_padding(offset: int, length: int) -> bool:
    """Whether bytes ``[offset, offset+length)`` of the image include struct padding."""
    return any(o in PADDING_OFFSETS for o in range(offset, offset + length))


def param_index(name: str) -> int:
    """Row index of a parameter in the table (what the status block reports)."""
    if name not in PARAM_BY_NAME:
        raise KeyError(name)
    return next(i for i, p in enumerate(PARAMS) if p.name == name)
