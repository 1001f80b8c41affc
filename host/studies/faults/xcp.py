"""Calibration pushes through a lossy link: is the final set right, did any tick run on a mix?

:func:`pushes_under_loss` puts a firmware (its XCP slave on a virtual bus,
its control tick in a thread of its own, as an MCU's timer) beside a master
whose bus connection loses a share of the slave's responses (the fault
layer's ``drop`` on XCP_SLAVE), and pushes random changes one after
another with :func:`host.gains.push`.  It keeps, per push, what the command
said (success, failure, outcome unknown), and checks the truth:

- a push that reported success: its set is what the firmware runs;
- a push that reported failure: the set before it still is;
- every tick ran on one whole set, one that some push sent or the initial one
  (``mixed_ticks``, counted by the tick thread against the sets pushed).
"""

from __future__ import annotations

import random
import threading
import time
import uuid

import can

from firmware_model.calibration import Calibration
from firmware_model.hal import MemoryDriver
from firmware_model.node import FirmwareNode
from firmware_model.params import PARAM_BY_NAME, Params
from firmware_model.xcp_slave import XcpSlave
from host import gains
from host.interfaces.faultspec import parse
from host.interfaces.faulty import FaultyBus
from host.nodes.xcp_adapter import XcpAdapter

PUSHED = ("pid_kp_q16", "pid_ki_q16", "pid_kd_q16", "pid_tf_q16", "ilc_alpha_q16")
"""Parameters the pushes change (any value in range keeps the set valid)."""
TICK_S = 0.001
"""The firmware thread's tick: faster than the real 10 ms, so pushes wait less."""


class _Firmware:
    """The node ticking in a thread; each tick's set is checked against the sets pushed."""

    def __init__(self, cal: Calibration) -> None:
        self.node = FirmwareNode(MemoryDriver(), params=cal.active(), calibration=cal)
        self.allowed: list[dict[str, int]] = [cal.active().as_dict()]
        self.lock = threading.Lock()
        self.ticks = 0
        self.mixed_ticks = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name="firmware-tick")

    def allow(self, values: Params) -> None:
        with self.lock:
            self.allowed.append(values.as_dict())

    def _run(self) -> None:
        while not self._stop.wait(TICK_S):
            self.node.tick()
            now = self.node.params.as_dict()
            with self.lock:
                if now not in self.allowed[-3:] and now not in self.allowed:
                    self.mixed_ticks += 1
            self.ticks += 1

    def __enter__(self) -> _Firmware:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


def pushes_under_loss(
    n: int, *, loss: float = 0.1, seed: int = 0, timeout: float = 0.02
) -> dict[str, object]:
    """Push ``n`` random changes with ``loss`` of the responses lost; the outcomes, checked."""

    rng = random.Random(seed)
    channel = f"xcp-loss-{uuid.uuid4().hex[:8]}"
    cal = Calibration()
    adapter = XcpAdapter(XcpSlave(cal), can.Bus(interface="virtual", channel=channel))
    spec = parse(f"drop:p={loss},ids=0x7F1")
    master = FaultyBus(
        inner={"interface": "virtual", "channel": channel}, faults=[spec], seed=seed, node="xcp"
    )
    outcomes: dict[str, int] = {"applied": 0, "applied_after_error": 0, "not_applied": 0}
    untrue: list[str] = []
    unknown = 0
    expected = cal.active()
    t0 = time.monotonic()
    adapter.start()
    try:
        with _Firmware(cal) as fw:
            for i in range(n):
                changes = {}
                for name in rng.sample(PUSHED, 2):
                    p = PARAM_BY_NAME[name]
                    changes[name] = rng.randint(p.min_raw, p.max_raw)
                target = gains.merged(expected, changes)
                fw.allow(target)
                try:
                    result = gains.push(master, changes, timeout=timeout, apply_timeout=1.0)
                except (gains.XcpCommError, gains.VerifyError) as exc:
                    active = cal.active()
                    if "outcome is unknown" in str(exc):
                        unknown += 1
                        expected = active
                    elif active != expected:
                        untrue.append(f"push {i}: reported failure, but its set is active")
                    else:
                        outcomes["not_applied"] += 1
                    continue
                active = cal.active()
                if active != result.after or result.after != target:
                    untrue.append(f"push {i}: reported success, but the firmware runs another set")
                outcomes["applied_after_error" if result.note else "applied"] += 1
                expected = active
            final_ok = cal.active() == expected
            mixed, ticks = fw.mixed_ticks, fw.ticks
    finally:
        adapter.stop()
        master.shutdown()
    lost = sum(f.counts.get("dropped", 0) for f in master.faults)
    return {
        "pushes": n,
        "response_loss": loss,
        "responses_lost": lost,
        "outcomes": outcomes,
        "outcome_unknown": unknown,
        "untrue_reports": untrue,
        "final_set_right": final_ok,
        "ticks": ticks,
        "mixed_ticks": mixed,
        "wall_s": round(time.monotonic() - t0, 2),
    }
