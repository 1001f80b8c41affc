"""The sim_bridge node: bad valve commands are counted and ignored; silence means 0 V."""

from __future__ import annotations

import can
import pytest

import dbc
from firmware_model import e2e
from sim_bridge.node import VALVE_TIMEOUT_PERIODS, BridgeNode
from sim_bridge.params import PlantParams
from sim_bridge.plant import PERIOD_S, Plant


def command(volts_mv: int, counter: int) -> bytearray:
    data = bytearray(4)
    data[2:4] = volts_mv.to_bytes(2, "little", signed=True)
    e2e.protect(dbc.VALVE_COMMAND_ID, data, counter)
    return data


def send(bus: can.BusABC, data: bytes, can_id: int = dbc.VALVE_COMMAND_ID) -> None:
    bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))


def feedback(bus: can.BusABC) -> dict:
    msg = bus.recv(timeout=0)
    assert msg is not None and msg.arbitration_id == dbc.PLANT_FEEDBACK_ID
    assert e2e.check(dbc.PLANT_FEEDBACK_ID, bytes(msg.data))
    return dbc.load().decode_message(msg.arbitration_id, msg.data)


def node_on(bus: can.BusABC) -> BridgeNode:
    return BridgeNode(bus, Plant(PlantParams(orientation="horizontal")))


def test_valid_command_is_held_and_feedback_is_protected(buses) -> None:
    plant_bus, fw_bus = buses
    node = node_on(plant_bus)
    node.tick(0.0)
    assert feedback(fw_bus)["ValveTimeout"] == 1  # nothing received yet: 0 V, flagged
    send(fw_bus, command(6000, 1))
    node.tick(PERIOD_S)
    fb = feedback(fw_bus)
    assert node.voltage_v == 6.0 and node.commands_used == 1
    assert fb["ValveTimeout"] == 0 and fb["AliveCounter"] == 1


@pytest.mark.parametrize(
    ("data", "reason"),
    [
        (bytes(command(1000, 1))[:3], "length"),
        (bytes([0x00]) + bytes(command(1000, 1))[1:], "crc"),
        (bytes(command(12001, 1)), "range"),
    ],
)
def test_bad_command_is_counted_and_never_used(buses, data: bytes, reason: str) -> None:
    plant_bus, fw_bus = buses
    node = node_on(plant_bus)
    send(fw_bus, command(2000, 0))
    node.tick(0.0)
    send(fw_bus, data)
    node.tick(PERIOD_S)
    assert node.rejected == {reason: 1}
    assert node.voltage_v == 2.0


def test_a_repeated_counter_is_rejected(buses) -> None:
    plant_bus, fw_bus = buses
    node = node_on(plant_bus)
    send(fw_bus, command(2000, 5))
    node.tick(0.0)
    send(fw_bus, command(2000, 5))  # a duplicate
    send(fw_bus, command(-3000, 5))  # another payload under the same counter
    node.tick(PERIOD_S)
    assert node.rejected == {"counter": 2} and node.voltage_v == 2.0


def test_two_payloads_under_one_counter_in_one_period_are_both_refused(buses) -> None:
    plant_bus, fw_bus = buses
    node = node_on(plant_bus)
    send(fw_bus, command(2000, 5))
    send(fw_bus, command(-3000, 5))  # one of the two is not genuine: neither is used
    node.tick(0.0)
    assert node.rejected == {"counter": 2} and node.commands_used == 0


def test_other_ids_are_ignored(buses) -> None:
    plant_bus, fw_bus = buses
    node = node_on(plant_bus)
    send(fw_bus, bytes(8), can_id=dbc.XCP_MASTER_ID)
    node.tick(0.0)
    assert not node.rejected and node.commands_used == 0


def test_silence_for_three_periods_applies_zero_volts_and_flags_it(buses) -> None:
    plant_bus, fw_bus = buses
    node = node_on(plant_bus)
    send(fw_bus, command(8000, 1))
    node.tick(0.0)
    feedback(fw_bus)
    for k in range(1, VALVE_TIMEOUT_PERIODS):
        node.tick(k * PERIOD_S)
        assert feedback(fw_bus)["ValveTimeout"] == 0
        assert node.voltage_v == 8.0  # held (zero-order hold) while not yet timed out
    node.tick(VALVE_TIMEOUT_PERIODS * PERIOD_S)
    assert feedback(fw_bus)["ValveTimeout"] == 1
    assert node.voltage_v == 0.0 and node.timeouts == 1
    # after the timeout the first command only re-establishes the counter reference
    send(fw_bus, command(-1000, 5))
    node.tick((VALVE_TIMEOUT_PERIODS + 1) * PERIOD_S)
    assert feedback(fw_bus)["ValveTimeout"] == 1 and node.rejected == {"counter": 1}
    send(fw_bus, command(-1000, 6))
    node.tick((VALVE_TIMEOUT_PERIODS + 2) * PERIOD_S)
    assert feedback(fw_bus)["ValveTimeout"] == 0 and node.voltage_v == -1.0
