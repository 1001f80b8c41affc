"""Put the firmware's XCP slave on a python-can bus, and keep its NVM image in a file.

On a bus connection of its own (:meth:`XcpAdapter.start`: filtered on
XCP_MASTER, read by a :class:`can.Notifier` with the adapter's
:class:`~can.Listener`) the adapter answers every command frame at once with an
XCP_SLAVE frame, as an MCU answers XCP from its CAN receive interrupt: it
never waits for a control tick.  A node process that shares one connection
with the firmware hands it each frame instead (:meth:`XcpAdapter.serve_one`).
The node's tick only swaps a validated commit in
(:meth:`Calibration.take_commit`).

After each command the adapter performs a pending NVM store
(XCP ``SET_REQUEST`` STORE_CAL_REQ): the active set is encoded by
:mod:`firmware_model.nvm` and written atomically (:func:`host.base.jsonfile.write_bytes`:
temporary file in the same folder, fsync, rename), so a crash leaves the
old or the new image, never half of one.

Typical use by the bench::

    cal = load_calibration(nvm_path)   # defaults + fault bit 2 if missing/corrupt
    adapter = XcpAdapter(XcpSlave(cal), can.Bus(...), nvm_path=nvm_path)
    adapter.start()                    # the node calls cal.take_commit() every tick
    ...
    adapter.stop()
"""

from __future__ import annotations

import logging
import os
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar, overload

import can

from dbc import XCP_MASTER_ID, XCP_SLAVE_ID, frame_kind
from firmware_model import nvm
from firmware_model.calibration import Calibration, StoreState
from firmware_model.daq import EVENT_CONTROL, EVENT_TIMING
from firmware_model.xcp_slave import XcpSlave
from host.base.errors import InputError
from host.base.jsonfile import FileTooLarge, read_bounded, write_bytes

log = logging.getLogger(__name__)

RECV_POLL_S = 0.05
"""How long the Notifier's ``recv`` blocks before it checks for a stop (s)."""


def read_nvm(
    path: str | os.PathLike[str], *, decode: Callable[[bytes | None], nvm.NvmLoad] = nvm.decode
) -> nvm.NvmLoad:
    """Read and decode an NVM file; a missing or unreadable file counts as missing.

    Only a regular file is read (a FIFO or a directory is unreadable, it
    never blocks the boot), and never more than one byte past an image's
    size (a huge file is a corrupt image, not a MemoryError).  ``decode``:
    the firmware's decoder (the model's, or the C firmware's,
    :func:`firmware_c.binding.nvm_decode`).
    """
    path = Path(path)
    try:
        data = read_bounded(path, nvm.IMAGE_SIZE)
    except FileNotFoundError:
        return decode(None)
    except FileTooLarge:
        return decode(b"\0" * (nvm.IMAGE_SIZE + 1))  # the length rule says why
    except (OSError, InputError) as exc:  # unreadable, or not a regular file
        load = decode(None)
        return nvm.NvmLoad(load.params, load.fault_flags, f"NVM image unreadable: {exc}")
    return decode(data)


def write_nvm_atomic(path: str | os.PathLike[str], data: bytes) -> None:
    """Write an NVM image atomically (same-folder temporary file, fsync, rename)."""
    write_bytes(Path(path), data)


C = TypeVar("C")


@overload
def load_calibration(
    nvm_path: str | os.PathLike[str] | None,
    *,
    decode: Callable[[bytes | None], nvm.NvmLoad] = ...,
) -> Calibration: ...


@overload
def load_calibration(
    nvm_path: str | os.PathLike[str] | None,
    *,
    decode: Callable[[bytes | None], nvm.NvmLoad] = ...,
    calibration: Callable[..., C],
) -> C: ...


def load_calibration(
    nvm_path: str | os.PathLike[str] | None,
    *,
    decode: Callable[[bytes | None], nvm.NvmLoad] = nvm.decode,
    calibration: Callable[..., object] = Calibration,
) -> object:
    """The calibration a firmware starts with: the NVM set, or defaults plus fault bit 2.

    ``decode`` and ``calibration``: the firmware's own NVM decoder and pages (the
    model's by default; :func:`host.bench.firmware.get` passes the C's).
    """
    if nvm_path is None:
        return calibration()
    load = read_nvm(nvm_path, decode=decode)
    if not load.ok:
        log.warning("%s: %s; defaults in use", nvm_path, load.reason)
    return calibration(load.params, fault_flags=load.fault_flags)


class _Listener(can.Listener):
    """The adapter as a Notifier sees it (python-can's Listener interface)."""

    def __init__(self, adapter: XcpAdapter) -> None:
        self.adapter = adapter

    def on_message_received(self, msg: can.Message) -> None:
        self.adapter.serve_one(msg)

    def on_error(self, exc: Exception) -> None:
        """A transport hiccup (receive or send) must not kill the slave: counted, logged."""
        self.adapter.errors += 1
        log.warning("XCP adapter: %s", exc)


class XcpAdapter:
    """Serve an :class:`XcpSlave` on a bus: as a Notifier's listener, or frame by frame.

    Parameters
    ----------
    slave : XcpSlave
        The protocol logic (and through it the calibration pages).
    bus : can.BusABC
        A bus connection the adapter owns from now on (it sets the receive
        filter and shuts it down on :meth:`stop`).
    nvm_path : path, optional
        Where STORE_CAL_REQ writes the NVM image; without it a store
        request is acknowledged but nothing is written (logged).
    master_id, slave_id : int
        CAN identifiers, by default the DBC's XCP_MASTER / XCP_SLAVE.
    encode : callable, optional
        The firmware's NVM encoder (the model's by default; the C firmware's is
        :func:`firmware_c.binding.nvm_encode`).
    filter_bus : bool
        Set a receive filter on ``bus`` (its own connection).  False when the
        bus is shared with the node, which then calls :meth:`serve_one` for
        every frame itself instead of :meth:`start`.  (python-can-remote's
        bus ignores filters; :meth:`serve_one` checks the id itself.)
    """

    def __init__(
        self,
        slave: XcpSlave,
        bus: can.BusABC,
        *,
        nvm_path: str | os.PathLike[str] | None = None,
        master_id: int = XCP_MASTER_ID,
        slave_id: int = XCP_SLAVE_ID,
        encode: Callable[[Any], bytes] = nvm.encode,
        filter_bus: bool = True,
    ) -> None:
        self.slave = slave
        self.encode = encode
        self.bus = bus
        self.nvm_path = Path(nvm_path) if nvm_path is not None else None
        self.master_id = master_id
        self.slave_id = slave_id
        self.frames_in = 0
        self.frames_out = 0
        self.dtos_sent = 0
        self.dto_errors = 0
        self.store_errors = 0
        self.errors = 0
        self._notifier: can.Notifier | None = None
        self._lock = threading.Lock()  # the slave's commands and its DAQ events, one at a time
        if filter_bus:
            bus.set_filters([{"can_id": master_id, "can_mask": 0x7FF, "extended": False}])

    @property
    def calibration(self) -> Calibration:
        return self.slave.calibration

    def start(self) -> None:
        """Answer from a :class:`can.Notifier` thread on the adapter's own bus."""
        if self._notifier is not None:
            raise RuntimeError("XCP adapter already started")
        self._notifier = can.Notifier(self.bus, [_Listener(self)], timeout=RECV_POLL_S)

    def stop(self) -> None:
        """Stop the Notifier (if started) and shut the bus down (idempotent)."""
        if self._notifier is not None:
            self._notifier.stop()
            self._notifier = None
        self.bus.shutdown()

    def __enter__(self) -> XcpAdapter:
        if self._notifier is None:
            self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def serve_one(self, msg: can.Message) -> bytes | None:
        """Answer one received frame (the thread's body; usable without a thread)."""
        if msg.arbitration_id != self.master_id or frame_kind(msg) is not None:
            return None
        self.frames_in += 1
        with self._lock:
            response = self.slave.handle(bytes(msg.data))
            if response is not None:
                self.bus.send(
                    can.Message(arbitration_id=self.slave_id, is_extended_id=False, data=response)
                )
                self.frames_out += 1
        self._maybe_store()
        return response

    def daq_event(
        self,
        event: int,
        sample: Callable[[], bytes],
        timestamp: int,
        *,
        stamp: float | None = None,
    ) -> int:
        """Send the DTOs of DAQ event ``event`` (``XcpSlave.daq_event``); how many were sent.

        ``stamp``: the frames' timestamp (lock-step: the tick's simulated time, so
        that a DAQ master reads the measurement on the trace's time base); None:
        the bus's own.  A DTO the bus refuses is counted in ``dto_errors``, never
        retried (a real slave's DTO queue drops it the same way).
        """
        with self._lock:
            dtos = self.slave.daq_event(event, sample, timestamp)
            for data in dtos:
                msg = can.Message(arbitration_id=self.slave_id, is_extended_id=False, data=data)
                if stamp is not None:
                    msg.timestamp = stamp
                try:
                    self.bus.send(msg)
                except can.CanError:
                    self.dto_errors += 1
                    continue
                self.dtos_sent += 1
        return len(dtos)

    def _maybe_store(self) -> None:
        values = self.calibration.take_store()
        if values is None:
            return
        if self.nvm_path is None:
            log.warning("STORE_CAL_REQ received but no NVM file configured; nothing written")
            self.calibration.store_failed(StoreState.NO_NVM)
            return
        try:
            write_nvm_atomic(self.nvm_path, self.encode(values))
        except OSError as exc:
            self.store_errors += 1
            log.error("NVM store to %s failed: %s", self.nvm_path, exc)
            self.calibration.store_failed(StoreState.FAILED)
            return
        self.calibration.store_done()


class DaqEvents:
    """The firmware's DAQ events, run after each control tick, as its task's end runs them.

    Each tick ends with the control task's event; a tick that closed a task
    timing window (it sent CONTROLLER_TIMING: the node's ``timing_reports``
    moved) also ends the timing task's.  Each event's DTOs go out through the
    adapter, stamped with the DAQ clock at the task's start (the node's tick
    counter before this tick).
    """

    def __init__(self, adapter: XcpAdapter, node: Any, sample: Callable[[Any], bytes]) -> None:
        self.adapter = adapter
        self.node = node
        self._sample = sample
        self._reports = node.timing_reports

    def after_tick(self, *, stamp: float | None = None) -> int:
        """Run the events of the tick just ended; the DTOs sent."""
        node = self.node
        take = lambda: self._sample(node)  # noqa: E731 - sampled only when a list is due
        clock = (node.ticks - 1) & 0xFFFF_FFFF
        n = self.adapter.daq_event(EVENT_CONTROL, take, clock, stamp=stamp)
        reports = node.timing_reports
        if reports != self._reports:
            self._reports = reports
            n += self.adapter.daq_event(EVENT_TIMING, take, clock, stamp=stamp)
        return n
