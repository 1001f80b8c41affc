"""Findings 1 and 2 of issue 12: frames the nodes must not take, in both nodes.

Each test reproduces a probe of the issue (the plant moved by extended-id
frames; the alive-counter holes) and states the rule that closes it: every
node drops extended-id, remote, CAN FD and error frames and counts them by
kind; the alive counter is checked as docs/firmware.md ("E2E and
validation") says, the same way in the plant (dbc.e2e.Receiver) and in the
firmware (firmware_model.e2e.Receiver).
"""

from __future__ import annotations

import can
import pytest

import dbc
from dbc import e2e
from firmware_model import codec
from firmware_model import e2e as fw_e2e
from firmware_model.hal import CanFrame, MemoryDriver
from firmware_model.node import STATE_READY, STATE_RUN, STATE_SAFE, FirmwareNode
from host.nodes.hal import PythonCanDriver
from sim_bridge.node import BridgeNode
from sim_bridge.params import PlantParams
from sim_bridge.plant import PERIOD_S, Plant


# ---------------------------------------------------------------- the plant
def command(volts_mv: int, counter: int) -> bytes:
    data = bytearray(4)
    data[2:4] = volts_mv.to_bytes(2, "little", signed=True)
    e2e.protect(dbc.VALVE_COMMAND_ID, data, counter)
    return bytes(data)


KINDS = {
    "extended": {"is_extended_id": True},
    "remote": {"is_remote_frame": True, "is_extended_id": False},
    "fd": {"is_fd": True, "is_extended_id": False},
    "error": {"is_error_frame": True, "is_extended_id": False},
}


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_plant_drops_and_counts_frames_that_are_not_classic_data_frames(buses, kind) -> None:
    """Probe: 30 extended-id 0x110 frames at +6 V moved a live plant 0.100 -> 0.142 m."""
    plant_bus, fw_bus = buses
    node = BridgeNode(plant_bus, Plant(PlantParams(orientation="horizontal")))
    for k in range(30):
        msg = can.Message(arbitration_id=dbc.VALVE_COMMAND_ID, data=command(6000, k), **KINDS[kind])
        if kind == "remote":
            msg = can.Message(arbitration_id=dbc.VALVE_COMMAND_ID, dlc=4, **KINDS[kind])
        fw_bus.send(msg)
        node.tick(k * PERIOD_S)
    assert node.commands_used == 0 and node.voltage_v == 0.0
    assert node.dropped == {kind: 30}
    assert not node.rejected


def test_firmware_driver_drops_and_counts_fd_frames_too() -> None:
    """Probe: the firmware's driver dropped extended, RTR and error frames, not FD ones."""
    bus = can.Bus(interface="virtual", channel="hostile-fw", preserve_timestamps=True)
    try:
        drv = PythonCanDriver(bus)
        for kind, flags in KINDS.items():
            assert drv.frame(can.Message(arbitration_id=0x100, data=bytes(8), **flags)) is None
            assert drv.dropped[kind] == 1
        assert drv.frame(can.Message(arbitration_id=0x100, data=bytes(8), is_extended_id=False))
    finally:
        bus.shutdown()


def test_plant_uses_a_counter_only_when_it_moves_forward(buses) -> None:
    """Probe: counters 5, 6, 5, 4, 6 were all used (only an immediate repeat was refused)."""
    plant_bus, fw_bus = buses
    node = BridgeNode(plant_bus, Plant(PlantParams(orientation="horizontal")))
    used = []
    for k, (counter, mv) in enumerate([(5, 1000), (6, 2000), (5, 3000), (4, 4000), (6, 5000)]):
        fw_bus.send(
            can.Message(
                arbitration_id=dbc.VALVE_COMMAND_ID, data=command(mv, counter), is_extended_id=False
            )
        )
        node.tick(k * PERIOD_S)
        used.append(node.voltage_v)
    # the third period without a usable command is the valve timeout: 0 V
    assert used == [1.0, 2.0, 2.0, 2.0, 0.0]
    assert node.commands_used == 2 and node.rejected == {"counter": 3} and node.timeouts == 1


# ---------------------------------------------------------------- the firmware
@pytest.fixture(params=["model", "c"])
def firmware(request: pytest.FixtureRequest) -> type:
    """The node class: the model's, and the C firmware's (firmware_c/, the same rule in C)."""
    if request.param == "model":
        return FirmwareNode
    from tests.helpers.c_twin import need_c

    return need_c().CFirmwareNode


class Link:
    """A firmware node fed frame by frame: SETPOINT and PLANT_FEEDBACK with E2E."""

    def __init__(self, firmware: type = FirmwareNode) -> None:
        self.drv = MemoryDriver()
        self.node = firmware(self.drv)
        self.c_fb = 0
        self.c_sp = 0
        self.sent_sp: list[CanFrame] = []

    def fb(self, pos_um: int = 50_000) -> CanFrame:
        self.c_fb = (self.c_fb + 1) & 0xF
        b = bytearray(
            codec.plant_feedback_pack(codec.PlantFeedback(0, 0, 0, 0, pos_um + 1000, 5000, 5000))
        )
        fw_e2e.protect(codec.PLANT_FEEDBACK_FRAME_ID, b, self.c_fb)
        return CanFrame(codec.PLANT_FEEDBACK_FRAME_ID, bytes(b))

    def sp(self, sp_um: int, enable: int = 1) -> CanFrame:
        self.c_sp = (self.c_sp + 1) & 0xF
        b = bytearray(codec.setpoint_pack(codec.Setpoint(0, 0, enable, 0, 0, sp_um + 1000)))
        fw_e2e.protect(codec.SETPOINT_FRAME_ID, b, self.c_sp)
        frame = CanFrame(codec.SETPOINT_FRAME_ID, bytes(b))
        self.sent_sp.append(frame)
        return frame

    def tick(self, *frames: CanFrame) -> None:
        self.drv.rx.extend(frames)
        self.node.tick()


def test_a_replayed_pair_of_setpoints_is_never_used(firmware) -> None:
    """Probe: a rejected frame became the reference, so a replayed pair got its second through."""
    link = Link(firmware)
    for _ in range(5):
        link.tick(link.sp(100_000), link.fb())
    old_pair = link.sent_sp[-2:]  # setpoint 0.10 m, counters 4 and 5
    for _ in range(4):
        link.tick(link.sp(150_000), link.fb())  # counters 6..9
    assert link.node.sp_um == 150_000
    link.tick(*old_pair, link.fb())  # the replay replaces this period's setpoint
    assert link.node.sp_um == 150_000
    link.tick(link.sp(150_000), link.fb())
    assert link.node.sp_um == 150_000
    assert link.node.rejections_by_reason["counter"] == 2


@pytest.mark.parametrize("replay_first", [True, False])
def test_a_frame_sixteen_counts_old_beside_the_fresh_one_is_never_used(
    firmware, replay_first
) -> None:
    """Probe: a setpoint frame 16 frames old was accepted (its counter wraps onto the fresh one)."""
    link = Link(firmware)
    for _ in range(3):
        link.tick(link.sp(100_000), link.fb())
    old = link.sent_sp[-1]  # 0.10 m
    for _ in range(15):
        link.tick(link.sp(150_000), link.fb())
    fresh = link.sp(150_000)  # 16 frames after `old`: the same counter
    assert fresh.data[1] & 0xF == old.data[1] & 0xF
    link.tick(*((old, fresh) if replay_first else (fresh, old)), link.fb())
    assert link.node.sp_um == 150_000
    for _ in range(3):
        link.tick(link.sp(150_000), link.fb())
        assert link.node.sp_um == 150_000


def test_ten_feedback_frames_in_one_period_count_as_one_period_towards_leaving_safe(
    firmware,
) -> None:
    """Probe: ten feedback frames in one tick took SAFE to READY (the rule counted frames)."""
    link = Link(firmware)
    link.tick(link.sp(50_000), link.fb())
    link.tick(link.sp(50_000), link.fb())
    assert link.node.state == STATE_RUN
    for _ in range(3):
        link.tick(link.sp(50_000))
    assert link.node.state == STATE_SAFE
    link.tick(link.sp(50_000, enable=0), *(link.fb() for _ in range(10)))
    link.tick(link.sp(50_000, enable=0), link.fb())
    assert link.node.state == STATE_SAFE
    for _ in range(20):
        link.tick(link.sp(50_000, enable=0), link.fb())
    assert link.node.state == STATE_READY
