"""A lock-step DAQ rig: one firmware, its XCP slave on a bus, pyxcp's DAQ master measuring it.

The firmware (the model, or the C twin beside the model: :class:`helpers.c_twin.NodeTwin`
checks their state equal after every tick) ticks on random traffic with faults, commits
and timing figures; its slave answers on an in-process bus; after every tick its DAQ
events send their DTOs (:class:`host.nodes.xcp_adapter.DaqEvents`); a
:class:`host.gains.daq.DaqMaster` on another connection decodes them with pyxcp.
:meth:`DaqRig.measure` returns what pyxcp decoded and the model's own state at every
event occurrence.  Used by tests/host/gains/test_daq_pyxcp.py and benchmarks/daq.py.
"""

from __future__ import annotations

import itertools
import random
import struct
from collections.abc import Sequence
from typing import Any

import can

from dbc import PERIOD_S
from firmware_model import daq
from firmware_model import measurements as meas
from firmware_model.measurements import MeasDef
from firmware_model.xcp_slave import XcpSlave
from host.gains.daq import DaqMaster, ListResult
from host.nodes.xcp_adapter import DaqEvents, XcpAdapter
from tests.helpers.c_twin import NodeTwin, RandomBench, need_c, random_valid_params

_channels = itertools.count()


class DaqRig:
    """One firmware in lock-step, its slave on a bus, a DAQ master on another connection."""

    def __init__(self, implementation: str, seed: int) -> None:
        rng = random.Random(seed)
        self.rng = rng
        self.twin = NodeTwin(random_valid_params(rng), timing=False)  # a timing window per 1 s
        self.bench = RandomBench(rng, fault_rate=0.03)
        if implementation == "model":
            node: Any = self.twin.py
            slave: Any = XcpSlave(self.twin.py_cal, ticks=lambda: node.ticks)
            sample = meas.sample
        else:
            fc = need_c()
            node = self.twin.c
            slave = fc.CXcpSlave(self.twin.c_cal, ticks=lambda: node.ticks)
            sample = fc.CFirmwareNode.measurement_image
        channel = f"daq-rig-{next(_channels)}"
        opts = {"interface": "inprocess", "channel": channel, "preserve_timestamps": True}
        self.adapter = XcpAdapter(slave, can.Bus(**opts))
        self.adapter.start()
        self.events = DaqEvents(self.adapter, node, sample)
        self.master_bus = can.Bus(**opts)
        self.k = 0

    def close(self) -> None:
        self.adapter.stop()
        self.master_bus.shutdown()

    def state(self) -> dict[str, int]:
        """The model's own value of every measurable variable now."""
        py = self.twin.py
        out = {m.name: meas._getter(m.source)(py) for m in meas.NODE_MEASUREMENTS}
        status = self.twin.py_cal.status_image()
        for m in meas.STATUS_MEASUREMENTS:
            out[m.name] = struct.unpack_from(m.fmt, status, m.offset)[0]
        return out

    def measure(
        self, variables: Sequence[MeasDef], ticks: int, *, prescaler: int = 1
    ) -> tuple[list[ListResult], dict[int, list[dict[str, int]]]]:
        """Measure for ``ticks`` ticks; the results and, per event, the state at each of its
        occurrences."""
        expected: dict[int, list[dict[str, int]]] = {e.number: [] for e in daq.EVENTS}
        with DaqMaster(self.master_bus, variables, prescaler=prescaler, timeout=2.0) as master:
            sent_before = self.adapter.dtos_sent
            master.start()
            for _ in range(ticks):
                reports = self.twin.py.timing_reports
                self.bench.maybe_commit(self.twin)
                self.twin.note_timing(self.rng.randint(-500, 20_000), self.rng.randint(0, 9000))
                self.twin.tick(self.bench.frames())
                now = self.state()
                expected[daq.EVENT_CONTROL].append(now)
                if self.twin.py.timing_reports != reports:
                    expected[daq.EVENT_TIMING].append(now)
                self.events.after_tick(stamp=self.k * PERIOD_S)
                self.k += 1
                if self.k % 100 == 0:
                    master.keepalive(force=True)
            sent = self.adapter.dtos_sent - sent_before
            assert master.wait_for(sent, 20.0), f"{master.frames} of {sent} DTOs decoded"
            master.stop()
        return master.results(), expected
