"""pyxcp's own DAQ master (DaqList, its DAQ processor) measuring both firmwares in lock-step.

A rig (tests/helpers/daq_rig.py) ticks a firmware on random traffic, its slave answers on
an in-process bus, its DAQ events send their DTOs after every tick, and a
host.gains.daq.DaqMaster decodes them with pyxcp.  Every decoded value must be, bit for
bit, the model's own internal state at that tick.
"""

from __future__ import annotations

from collections.abc import Sequence

import pytest

from firmware_model import daq
from firmware_model.measurements import MEASUREMENTS, MeasDef
from host.gains.daq import DaqRefused, ListResult, event_of, parse_names
from tests.helpers.daq_rig import DaqRig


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
