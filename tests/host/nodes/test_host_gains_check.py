"""The host warns when the firmware's active set is not the scenario's starting set, also for
a scenario without [gains] (it starts from the table's defaults)."""

from __future__ import annotations

import time

import can
import pytest

from firmware_model.calibration import Calibration
from firmware_model.params import Params
from firmware_model.xcp_slave import XcpSlave
from host.nodes import host as host_node
from host.nodes.host import HostProgram
from host.nodes.realtime import GridClock
from host.nodes.xcp_adapter import XcpAdapter
from host.scenarios.scenario import load

Q16 = 1 << 16


def _program(
    channel: str, scenario: str = "paper-tracking", epoch: float = 0.0, **kw: object
) -> HostProgram:
    bus = can.Bus(interface="virtual", channel=channel)
    return HostProgram(
        bus, load(scenario), GridClock(-0.003), epoch=epoch,
        bus_kwargs={"interface": "virtual", "channel": channel}, **kw,
    )  # fmt: skip


def test_three_gains_changed_over_xcp_are_named_against_the_defaults(capsys) -> None:  # noqa: ANN001
    changed = Params(
        **{**Params().as_dict(), "ilc_m0_q16": 50 * Q16, "ilc_m1_q16": 50 * Q16,
           "pid_kp_q16": 120 * Q16}
    )  # fmt: skip
    slave_bus = can.Bus(interface="virtual", channel="gains-check-1")
    adapter = XcpAdapter(XcpSlave(Calibration(changed)), slave_bus)
    adapter.start()
    program = _program("gains-check-1")
    try:
        program._check_firmware_gains()
    finally:
        adapter.stop()
        program.bus.shutdown()
    assert program.firmware_gains == {
        "checked": True,
        "match": False,
        "differs": ["ilc_m0_q16", "ilc_m1_q16", "pid_kp_q16"],
    }
    assert "does not run paper-tracking's starting gains" in capsys.readouterr().err


@pytest.mark.parametrize(("flag", "runs"), [(True, 1), (False, 0)])
def test_the_check_runs_for_a_scenario_without_gains_unless_turned_off(
    monkeypatch: pytest.MonkeyPatch, flag: bool, runs: int
) -> None:
    called: list[int] = []
    monkeypatch.setattr(host_node.NodeLoop, "run", lambda self, granted=None: {})
    monkeypatch.setattr(HostProgram, "_check_firmware_gains", lambda self: called.append(1))
    program = _program(f"gains-check-gate-{flag}", epoch=time.time() + 60, check_gains=flag)
    try:
        assert not program.scenario.gains  # paper-tracking has no [gains] block
        program.run()
    finally:
        program.bus.shutdown()
    assert len(called) == runs


def test_the_check_never_runs_beside_the_experiment(monkeypatch: pytest.MonkeyPatch) -> None:
    """With less lead before the epoch than the read needs, the host says it did not check
    rather than read over XCP beside its 100 Hz loop."""
    called: list[int] = []
    monkeypatch.setattr(host_node.NodeLoop, "run", lambda self, granted=None: {})
    monkeypatch.setattr(HostProgram, "_check_firmware_gains", lambda self: called.append(1))
    program = _program("gains-check-late", epoch=time.time() + 0.5)
    try:
        program.run()
    finally:
        program.bus.shutdown()
    assert called == [] and program.firmware_gains is not None
    assert program.firmware_gains["checked"] is False and "--epoch" in program.firmware_gains["why"]
