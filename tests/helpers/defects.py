"""Firmwares with a defect, for showing that the bench tests catch them.

Each is the model (:class:`firmware_model.node.FirmwareNode`) changed in one place, as a
firmware team's bug would change its build; a bench file names one with
``[device] node = "tests/helpers/defects.py:NAME"`` (tests/host/benchtest/test_benchtest_suite.py).

- :class:`SlowSafeNode`: the feedback timeout ten times longer than its calibration says
  (a wrong constant): SAFE after 30 periods instead of 3;
- :class:`NoCrcNode`: the E2E receivers' CRC check disabled (a frame's CRC byte is never
  compared): frames with a bad CRC are used.
"""

from __future__ import annotations

from firmware_model import e2e
from firmware_model.node import FirmwareNode
from firmware_model.params import Params, default_params

TIMEOUT_FACTOR = 10


def _slow(params: Params) -> Params:
    values = params.as_dict()
    values["fb_timeout_periods"] = params.fb_timeout_periods * TIMEOUT_FACTOR
    return Params(**values)


class SlowSafeNode(FirmwareNode):
    """The model, but it waits ten times ``fb_timeout_periods`` before SAFE."""

    def __init__(self, driver, params=None, calibration=None):  # type: ignore[no-untyped-def]
        super().__init__(driver, _slow(params or default_params()), calibration)

    def apply_params(self, params: Params) -> None:
        super().apply_params(_slow(params))


class _NoCrcReceiver(e2e.Receiver):
    """A receiver that never looks at the CRC byte (it puts the right one in first)."""

    __slots__ = ()

    def period(self, frames, new_period=True):  # type: ignore[no-untyped-def]
        fixed = [
            bytes([e2e.crc8(self.data_id, f)]) + f[1:] if len(f) == self.length else f
            for f in frames
        ]
        return super().period(fixed, new_period)


class NoCrcNode(FirmwareNode):
    """The model with the CRC check of every received message disabled."""

    def reset(self) -> None:
        super().reset()
        for name in ("_rx_fb", "_rx_sp", "_rx_exc"):
            rx = getattr(self, name)
            setattr(self, name, _NoCrcReceiver(rx.data_id, rx.length))
