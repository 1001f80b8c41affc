"""pyxcp's own DAQ master (DaqList, its DAQ processor) measuring both firmwares in lock-step.

A rig ticks a firmware (the model, or the C twin beside the model: tests/helpers/c_twin.py
checks their state equal after every tick) on random traffic with faults, commits and
timing figures; its XCP slave answers on an in-process bus; after every tick the
firmware's DAQ events send their DTOs (host.nodes.xcp_adapter.DaqEvents), and a
host.gains.daq.DaqMaster decodes them with pyxcp.  Every decoded value must be, bit for
bit, the model's own internal state at that tick.
"""

from __future__ import annotations

import itertools
import random
import struct
from collections.abc import Sequence
from typing import Any

import can
import pytest
from helpers.c_twin import NodeTwin, RandomBench, need_c, random_valid_params

from dbc import PERIOD_S
from firmware_model import daq
from firmware_model import measurements as meas
from firmware_model.measurements import MEASUREMENTS, MeasDef
from firmware_model.xcp_slave import XcpSlave
from host.gains.daq import DaqMaster, DaqRefused, ListResult, event_of, parse_names
from host.nodes.xcp_adapter import DaqEvents, XcpAdapter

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


@pytest.fixture(params=["model", pytest.param("c", marks=pytest.mark.c)])
def implementation(request: pytest.FixtureRequest) -> str:
    return request.param


def chunks(rows: Sequence[MeasDef], budget: int = 48) -> list[list[MeasDef]]:
    """The variables in groups whose DTOs fit one event occurrence (<= 48 bytes each)."""
    out: list[list[MeasDef]] = [[]]
    for m in rows:
        if sum(x.size for x in out[-1]) + m.size > budget:
            out.append([])
        out[-1].append(m)
    return out


def check(results: list[ListResult], expected: dict[int, list[dict[str, int]]], prescaler: int):
    for lst in results:
        want = expected[lst.event][::prescaler]
        assert len(lst.samples) == len(want), lst.name
        step_ns = round(daq.EVENTS[lst.event].period_s * prescaler * 1e9)
        for i, (sample, state) in enumerate(zip(lst.samples, want, strict=True)):
            if lst.event == daq.EVENT_CONTROL:
                assert sample.fw_ns == i * step_ns  # the firmware's clock: one tick per sample
            got = dict(zip((m.name for m in lst.variables), sample.values, strict=True))
            assert got == {m.name: state[m.name] for m in lst.variables}, f"{lst.name} {i}"


def test_pyxcp_decodes_the_firmwares_state_at_every_tick(implementation: str) -> None:
    rig = DaqRig(implementation, seed=7)
    try:
        rows = parse_names("law_output,ilc_memory,pid_integrator,node_state,xcp_commits_applied")
        results, expected = rig.measure(rows, 300)
    finally:
        rig.close()
    check(results, expected, 1)


def test_a_prescaler_measures_every_nth_tick(implementation: str) -> None:
    rig = DaqRig(implementation, seed=11)
    try:
        results, expected = rig.measure(parse_names("error,valve_command,fault_flags"), 200,
                                        prescaler=7)  # fmt: skip
    finally:
        rig.close()
    check(results, expected, 7)
    assert len(results[0].samples) == 29  # ceil(200 / 7)


@pytest.mark.slow
def test_every_a2l_measurement_bit_for_bit_for_10k_ticks(implementation: str) -> None:
    """Every MEASUREMENT of the A2L (the table's rows), read by pyxcp for 10^4 ticks each."""
    rig = DaqRig(implementation, seed=2026)
    try:
        for group in chunks(MEASUREMENTS):
            results, expected = rig.measure(group, 10_000)
            check(results, expected, 1)
            measured = {m.name for lst in results for m in lst.variables}
            assert measured == {m.name for m in group}
            timing = [lst for lst in results if lst.event == daq.EVENT_TIMING]
            assert all(len(lst.samples) == 100 for lst in timing)  # one per 1 s window
    finally:
        rig.close()


def test_lists_beyond_an_events_period_are_refused_with_the_reason(implementation: str) -> None:
    rig = DaqRig(implementation, seed=3)
    control = [m for m in MEASUREMENTS if event_of(m) == daq.EVENT_CONTROL]
    try:
        with pytest.raises(DaqRefused, match=r"ERR_DAQ_CONFIG.*DTOs at each ctrl10ms event.*at "
                           r"most 16 per event occurrence"):  # fmt: skip
            rig.measure(control, 1)
    finally:
        rig.close()
