"""Which firmware a bench runs: the Python model (the reference, the default) or its C twin.

One place chooses; the bench (:mod:`host.bench.lockstep`) and the firmware node process
(``pneubench firmware``) build the node, its calibration pages, the XCP slave
over them and the NVM codec through the :class:`Firmware` it returns, so the
two implementations run on the same bus with the same XCP calibration, NVM
and timing behaviour.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from firmware_model import measurements, nvm
from firmware_model.calibration import Calibration
from firmware_model.node import FirmwareNode
from firmware_model.xcp_slave import XcpSlave
from host.base.errors import UnavailableError, UsageError
from host.nodes.xcp_adapter import load_calibration

IMPLEMENTATIONS = ("python", "c")
"""``--firmware`` / ``--impl`` choices: firmware_model, or firmware_c through firmware_c.binding."""


@dataclass(frozen=True)
class Firmware:
    """The constructors of one implementation (the model's signatures)."""

    name: str
    node: Callable[..., Any]
    """``node(driver, params=..., calibration=...)``: FirmwareNode's."""
    calibration: Callable[..., Any]
    """``calibration(active=None, *, fault_flags=0)``: Calibration's."""
    load_calibration: Callable[[Any], Any]
    """``load_calibration(nvm_path)``: the pages a firmware boots with from its NVM image."""
    xcp_slave: Callable[..., Any]
    """``xcp_slave(calibration, *, locked=True, ticks=None, daq=True)``: XcpSlave's."""
    nvm_encode: Callable[[Any], bytes]
    """The NVM image of a parameter set, as a store writes it."""
    sample: Callable[[Any], bytes]
    """``sample(node)``: the node's measurement block, as the end of its control task
    writes it (what XCP DAQ reads, :mod:`firmware_model.measurements`)."""


def get(name: str) -> Firmware:
    """The implementation called ``name``; ValueError (one line) if unknown or not built here."""
    if name == "python":
        return Firmware(
            "python",
            FirmwareNode,
            Calibration,
            load_calibration,
            XcpSlave,
            nvm.encode,
            measurements.sample,
        )
    if name == "c":
        # deferred: loads the compiled extension, which only --firmware c needs
        from firmware_c import binding as firmware_c

        try:
            firmware_c.require()
        except firmware_c.CUnavailable as exc:
            raise UnavailableError(str(exc)) from None
        return Firmware(
            "c",
            firmware_c.CFirmwareNode,
            firmware_c.CCalibration,
            functools.partial(
                load_calibration, decode=firmware_c.nvm_decode, calibration=firmware_c.CCalibration
            ),
            firmware_c.CXcpSlave,
            firmware_c.nvm_encode,
            firmware_c.CFirmwareNode.measurement_image,
        )
    raise UsageError(f"unknown firmware {name!r}; one of {', '.join(IMPLEMENTATIONS)}")
