"""A firmware's XCP slave on a bus with a thread that applies commits as they come (no sleeps)."""

from __future__ import annotations

import threading

import can

from firmware_model.calibration import Calibration
from firmware_model.xcp_slave import XcpSlave
from host.nodes.xcp_adapter import XcpAdapter


class TickingFirmware:
    """Slave plus a firmware thread that ticks as soon as a commit is pending (no sleeps)."""

    def __init__(self, interface: str, channel: str) -> None:
        self.cal = Calibration()
        self._pending = threading.Event()
        self._stop = threading.Event()
        original = self.cal.request_commit

        def request_commit():  # noqa: ANN202
            res = original()
            self._pending.set()
            return res

        self.cal.request_commit = request_commit  # type: ignore[method-assign]
        self.adapter = XcpAdapter(XcpSlave(self.cal), can.Bus(interface=interface, channel=channel))
        self._thread = threading.Thread(target=self._run)

    def _run(self) -> None:
        while not self._stop.is_set():
            if self._pending.wait(0.05):
                self._pending.clear()
                self.cal.take_commit()

    def __enter__(self) -> TickingFirmware:
        self.adapter.start()
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        self.adapter.stop()
