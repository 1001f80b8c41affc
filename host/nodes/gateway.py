"""A firmware behind a CAN link of its own (an MCU behind an slcan adapter): the frames both
ways between it and the bench's bus, and the lock-step wait for its answer.

:class:`Gateway` forwards frames between two python-can buses, each direction
in a thread of its own, in order: the bench's frames to the device, the device's
to the bench (the device link is point to point, as an slcan adapter is, so the
bench's nodes, its recorder and its XCP master all reach the device through it).
Towards the device it passes only the ids of :data:`DEVICE_ACCEPTS`, the firmware's
acceptance filter, as an MCU's CAN controller or an adapter's filter would: the link
is the slow part of such a bench (the emulated board's UART takes about 1 ms a frame,
a 115200-baud slcan line 2 ms), and the host's EXPERIMENT and once-a-second
EXPERIMENT_INFO frames, which only the plant and the bench's programs read, had queued
on it ahead of the next PLANT_FEEDBACK.  What it held back is counted (``filtered``).

:class:`ExternalFirmware` is the lock-step bench's firmware node for such a
device: its :meth:`~ExternalFirmware.tick` waits until the device has answered
the period's PLANT_FEEDBACK with its CONTROLLER_STATUS (the frame trigger: the
device ticks on the feedback's arrival), with a deadline, so the loop's next
period starts only after the device's last frame of this one is on the bench's
bus.  A device that sends CONTROLLER_TIMING runs on its own timer, not in
lock-step: refused in one line.

:func:`frame_trigger_refusal` says which faults such a device cannot be tested
with: the frame trigger is its clock, so a fault may change a frame's contents
(a bad CRC, a frozen counter: the device ticks on it and refuses it) but not how
many PLANT_FEEDBACK frames reach it each period (a lost or held feedback stops
its clock; an extra one ticks it twice).
"""

from __future__ import annotations

import threading
import time
from collections import Counter
from typing import Any

import can

import dbc
from dbc.codec import codec
from dbc.enums import NodeState
from firmware_model.node import RECEIVED_IDS
from host.base.errors import DeviceError
from host.interfaces.faultspec import FaultSpec

POLL_S = 0.05
"""How often a forwarding thread looks at its stop flag while its bus is quiet."""
ANSWER_TIMEOUT_S = 5.0
"""Lock-step: the device must answer a period's feedback this soon."""
DEVICE_ACCEPTS = RECEIVED_IDS | {dbc.XCP_MASTER_ID}
"""The ids a firmware takes from the bus: its node's frames and its XCP slave's master."""


IN_PLACE_FAULTS = frozenset(
    {"bitflip", "freeze-counter", "skip-counter", "bad-crc", "out-of-range"}
)
"""Faults that change a received frame's contents, never whether it arrives."""
UNSEEN_MALFORMED = frozenset({"extended", "fd", "remote", "error"})
"""Malformed frames a classic controller never delivers (the board's slcan HAL drops them,
the gateway does not forward error frames): the device never ticks on them."""


def frame_trigger_refusal(faults: tuple[FaultSpec, ...] | list[FaultSpec]) -> str | None:
    """Why a device ticked by each arriving PLANT_FEEDBACK (the frame trigger) cannot run
    with ``faults`` in lock-step, or None if every fault keeps one feedback a period."""
    fb = dbc.PLANT_FEEDBACK_ID
    for f in faults:
        on_feedback = f.ids is None or fb in f.ids
        if f.node == "plant" and f.side == "tx" and on_feedback:
            why = "withholds the plant's feedback"
        elif f.node == "firmware" and f.side == "rx" and on_feedback:
            if f.name in IN_PLACE_FAULTS or (f.name == "flood" and f.ids is None):
                continue
            if f.name == "malformed" and f.kind in UNSEEN_MALFORMED:
                continue
            why = "changes how many feedback frames reach the device"
        elif f.node == "firmware" and f.name == "send-fail":
            why = "breaks the device's link (a send that raises ends the gateway)"
        else:
            continue
        return (
            f"the fault {f.describe()} {why}: a device ticked by each feedback frame (the "
            "frame trigger) would stop or tick twice, not time out as on its own timer"
        )
    return None


class Gateway:
    """Frames both ways between ``bench`` and ``device`` (see the module docstring).

    ``accepts``: the ids passed to the device (None: every id).  ``on_device_frame`` sees
    every frame from the device after it was put on the bench's bus (in the device
    thread).  A link error ends both directions; :attr:`error` says it.
    """

    def __init__(
        self,
        bench: can.BusABC,
        device: can.BusABC,
        *,
        name: str = "device",
        accepts: frozenset[int] | None = DEVICE_ACCEPTS,
        on_device_frame: Any = None,
    ) -> None:
        self.bench = bench
        self.device = device
        self.name = name
        self.accepts = accepts
        self.on_device_frame = on_device_frame
        self.to_device = 0
        self.from_device = 0
        self.filtered = 0
        self.error: str | None = None
        self._stop = threading.Event()
        self._threads = [
            threading.Thread(
                target=self._run, args=(bench, device, True), daemon=True, name=f"{name}-out"
            ),
            threading.Thread(
                target=self._run, args=(device, bench, False), daemon=True, name=f"{name}-in"
            ),
        ]

    def start(self) -> Gateway:
        for t in self._threads:
            t.start()
        return self

    def _run(self, src: can.BusABC, dst: can.BusABC, outbound: bool) -> None:
        while not self._stop.is_set():
            try:
                msg = src.recv(timeout=POLL_S)
                if msg is None or msg.is_error_frame:
                    continue
                if outbound and self.accepts is not None and msg.arbitration_id not in self.accepts:
                    self.filtered += 1
                    continue
                dst.send(msg)
            except (can.CanError, OSError, ValueError) as exc:
                if not self._stop.is_set():
                    side = "to" if outbound else "from"
                    self.error = f"the link {side} the {self.name} failed: {exc}"
                    self._stop.set()
                return
            if outbound:
                self.to_device += 1
            else:
                self.from_device += 1
                if self.on_device_frame is not None:
                    self.on_device_frame(msg)

    @property
    def running(self) -> bool:
        return not self._stop.is_set()

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            if t.is_alive() and t is not threading.current_thread():
                t.join(timeout=2.0)

    def figures(self) -> dict[str, object]:
        return {
            "to_device": self.to_device,
            "from_device": self.from_device,
            "filtered": self.filtered,
            "error": self.error,
        }


class ExternalFirmware:
    """The lock-step bench's firmware node for a device on its own link (see the module doc).

    Parameters
    ----------
    bench, device : can.BusABC
        The bench's bus (a connection of the firmware's own) and the device's link; neither
        is owned (the caller shuts them down).
    describe : str
        How errors name the device (``the firmware on socket://127.0.0.1:PORT``).
    answer_timeout_s : float > 0
        How long :meth:`tick` waits for the device's CONTROLLER_STATUS (s).
    """

    implementation = "external"

    def __init__(
        self,
        bench: can.BusABC,
        device: can.BusABC,
        *,
        describe: str,
        answer_timeout_s: float = ANSWER_TIMEOUT_S,
    ) -> None:
        self.describe = describe
        self.answer_timeout_s = answer_timeout_s
        self.ticks = 0
        self.statuses = 0
        self.timing_frames = 0
        self.last_status: dict[str, float] | None = None
        self.frames: Counter[int] = Counter()
        self.firmware_gains: dict[str, Any] | None = None
        """The active set checked against the scenario's before the run (None: not checked)."""
        self._cond = threading.Condition()
        self._status_codec = codec(dbc.CONTROLLER_STATUS_ID)
        self.gateway = Gateway(bench, device, name="firmware", on_device_frame=self._seen)

    def start(self) -> ExternalFirmware:
        self.gateway.start()
        return self

    def pause(self) -> None:
        """Stop forwarding (the device's link is the caller's until :meth:`resume`)."""
        self.gateway.stop()

    def resume(self) -> None:
        """Forward again, through a new gateway on the same two buses."""
        old = self.gateway
        if old.error is not None:
            raise DeviceError(old.error)
        self.gateway = Gateway(old.bench, old.device, name=old.name, on_device_frame=self._seen)
        self.gateway.to_device, self.gateway.from_device = old.to_device, old.from_device
        self.gateway.filtered = old.filtered
        self.gateway.start()

    def _seen(self, msg: can.Message) -> None:
        with self._cond:
            self.frames[msg.arbitration_id] += 1
            if msg.arbitration_id == dbc.CONTROLLER_STATUS_ID:
                self.statuses += 1
                if len(msg.data) == self._status_codec.length:
                    self.last_status = self._status_codec.decode(bytes(msg.data))
                self._cond.notify_all()
            elif msg.arbitration_id == dbc.CONTROLLER_TIMING_ID:
                self.timing_frames += 1
                self._cond.notify_all()

    def tick(self, k: int = 0, t: float = 0.0) -> None:
        """Wait for the device's CONTROLLER_STATUS of this period (it ticks on the feedback).

        The lock-step bench's node verb (:class:`~host.bench.lockstep.LockstepNode`); the
        period is counted here, ``k`` and ``t`` are not needed."""
        want = self.ticks + 1
        deadline = time.monotonic() + self.answer_timeout_s
        with self._cond:
            while self.statuses < want:
                if self.timing_frames:
                    raise DeviceError(
                        f"{self.describe} sends CONTROLLER_TIMING: it runs on its own timer, not "
                        "in lock-step (start it with the frame trigger: pneubench firmware "
                        "--target qemu --trigger frame)"
                    )
                if not self.gateway.running:
                    raise DeviceError(self.gateway.error or f"the link to {self.describe} stopped")
                left = deadline - time.monotonic()
                if left <= 0:
                    raise DeviceError(
                        f"{self.describe} did not answer period {self.ticks} within "
                        f"{self.answer_timeout_s:g} s (no CONTROLLER_STATUS after the feedback)"
                    )
                self._cond.wait(min(left, POLL_S))
        self.ticks = want

    def stop(self) -> None:
        self.gateway.stop()

    def summary(self) -> dict[str, object]:
        """What its status frames said last, and the link's counters, for metrics.json."""
        st = self.last_status or {}
        state = int(st.get("NodeState", -1))
        return {
            "implementation": self.implementation,
            "link": self.describe,
            "state": NodeState(state).name if state in NodeState._value2member_map_ else None,
            "fault_flags": int(st.get("FaultFlags", 0)),
            "rejected_frames": int(st.get("RejectedFrames", 0)),
            "timeouts": int(st.get("TimeoutCount", 0)),
            "model_overruns": int(st.get("OverrunCount", 0)),
            "status_frames": self.statuses,
            "gateway": self.gateway.figures(),
            "firmware_gains": self.firmware_gains,
        }
