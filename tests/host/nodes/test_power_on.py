"""A device that sends all along (an MCU on its own timer since boot) and the bench's nodes:
what they take at power-on, and what the device's link carries."""

from __future__ import annotations

import time

import can
import pytest

import dbc
from firmware_model import codec, e2e
from firmware_model.hal import CanFrame, MemoryDriver
from firmware_model.node import RECEIVED_IDS, FirmwareNode
from host.nodes.gateway import DEVICE_ACCEPTS, Gateway
from host.nodes.plant import PlantProgram
from host.nodes.realtime import GridClock
from sim_bridge.node import BridgeNode
from sim_bridge.params import PlantParams
from sim_bridge.plant import Plant
from tests.helpers.fakebus import T0, FakeBus, FakeTime


def _valve(counter: int, mv: int) -> can.Message:
    data = bytearray(codec.valve_command_pack(codec.ValveCommand(0, counter, mv)))
    e2e.protect(dbc.VALVE_COMMAND_ID, data, counter)
    return can.Message(arbitration_id=dbc.VALVE_COMMAND_ID, data=data, is_extended_id=False)


def test_the_plant_takes_no_command_that_queued_before_its_first_period() -> None:
    """22 commands of a firmware running since its boot were queued when the plant's loop
    began; in its first period it took them all, and its E2E receiver refused 22 stale
    counters (a clean run judged not clean).  Now they are counted and never used."""
    backlog = [(T0 - 0.3 + 0.01 * c, _valve(c & 0xF, 100 * c)) for c in range(22)]
    now = FakeTime(T0 + 0.0001)
    arrivals = [(T0 + 0.0045 + 0.01 * i, _valve((22 + i) & 0xF, 1500)) for i in range(4)]
    bus = FakeBus(now, backlog + arrivals)
    bridge = BridgeNode(bus, Plant(PlantParams()))  # type: ignore[arg-type]
    plant = PlantProgram(
        bus,  # type: ignore[arg-type]
        bridge,
        GridClock(0.0, wall=now, mono=now),
        epoch=T0,
        end_t=T0 + 0.05,
    )
    stats = plant.run()
    assert stats["frames_before_start"] == 22
    assert stats["rejected"] == {}, stats["rejected"]
    assert stats["commands_used"] == 4 and bridge.voltage_v == pytest.approx(1.5)


def test_the_firmwares_receive_set_is_what_its_node_takes() -> None:
    """Every id of the DBC: the node takes those of RECEIVED_IDS and ignores the rest, so that
    an acceptance filter of RECEIVED_IDS and the XCP master's id loses the firmware nothing."""
    db = dbc.load()
    ids = {m.frame_id for m in db.messages}
    assert RECEIVED_IDS < ids and dbc.XCP_MASTER_ID in ids
    for cid in sorted(ids):
        driver = MemoryDriver()
        driver.rx.append(CanFrame(cid, bytes(8)))
        node = FirmwareNode(driver)
        node.tick()
        taken = node.ignored_frames == 0
        assert taken == (cid in RECEIVED_IDS), hex(cid)
    assert DEVICE_ACCEPTS == RECEIVED_IDS | {dbc.XCP_MASTER_ID}


def test_the_gateway_passes_the_device_only_what_it_accepts() -> None:
    """Towards the device only the firmware's ids (its acceptance filter: the emulated
    board's UART takes about 1 ms a frame, and the host's EXPERIMENT frames, which the
    firmware never reads, had queued on it ahead of the feedback); the other way, all."""
    channel = f"power-on-{time.monotonic_ns()}"
    bench_side = can.Bus(interface="virtual", channel=channel + "-bench")
    bench_peer = can.Bus(interface="virtual", channel=channel + "-bench")
    device_side = can.Bus(interface="virtual", channel=channel + "-device")
    device_peer = can.Bus(interface="virtual", channel=channel + "-device")
    gw = Gateway(bench_side, device_side, name="firmware").start()
    try:
        db = dbc.load()
        ids = sorted(m.frame_id for m in db.messages)
        for cid in ids:
            bench_peer.send(can.Message(arbitration_id=cid, data=bytes(8), is_extended_id=False))
        device_peer.send(
            can.Message(
                arbitration_id=dbc.CONTROLLER_TIMING_ID, data=bytes(8), is_extended_id=False
            )
        )
        got = []
        deadline = time.monotonic() + 5.0
        while len(got) < len(DEVICE_ACCEPTS) and time.monotonic() < deadline:
            msg = device_peer.recv(0.1)
            if msg is not None:
                got.append(msg.arbitration_id)
        back = bench_peer.recv(5.0)
        deadline = time.monotonic() + 5.0
        while gw.to_device + gw.filtered < len(ids) and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        gw.stop()
        for bus in (bench_side, bench_peer, device_side, device_peer):
            bus.shutdown()
    assert got == [cid for cid in ids if cid in DEVICE_ACCEPTS]
    assert back is not None and back.arbitration_id == dbc.CONTROLLER_TIMING_ID
    figures = gw.figures()
    assert figures["to_device"] == len(DEVICE_ACCEPTS)
    assert figures["filtered"] == len(ids) - len(DEVICE_ACCEPTS)
    assert figures["from_device"] == 1 and figures["error"] is None
