"""A firmware node on an in-memory driver, driven frame by frame, and frames that it must refuse."""

from __future__ import annotations

from firmware_model import codec, e2e
from firmware_model.hal import CanFrame, MemoryDriver
from firmware_model.node import (
    REJ_COUNTER,
    REJ_CRC,
    REJ_LENGTH,
    REJ_RANGE,
    FirmwareNode,
)
from firmware_model.params import Params


class Bench:
    """Lock-step harness: host SETPOINT, plant PLANT_FEEDBACK, then the node ticks."""

    def __init__(self, params: Params | None = None) -> None:
        self.drv = MemoryDriver()
        self.node = FirmwareNode(self.drv, params)
        self.cf = 0
        self.cs = 0
        self.pos_um = 50_000

    def fb_frame(
        self, pos_um: int | None = None, counter: int | None = None, pressure: int = 5000
    ) -> CanFrame:
        if counter is None:
            self.cf = (self.cf + 1) & 0xF
            counter = self.cf
        pos = self.pos_um if pos_um is None else pos_um
        b = bytearray(
            codec.plant_feedback_pack(
                codec.PlantFeedback(0, counter, 0, 0, pos + 1000, pressure, pressure)
            )
        )
        e2e.protect(codec.PLANT_FEEDBACK_FRAME_ID, b, counter)
        return CanFrame(codec.PLANT_FEEDBACK_FRAME_ID, bytes(b))

    def sp_frame(
        self, sp_um: int = 50_000, enable: int = 1, select: int = 0, trial: int = 0
    ) -> CanFrame:
        self.cs = (self.cs + 1) & 0xF
        b = bytearray(
            codec.setpoint_pack(codec.Setpoint(0, self.cs, enable, trial, select, sp_um + 1000))
        )
        e2e.protect(codec.SETPOINT_FRAME_ID, b, self.cs)
        return CanFrame(codec.SETPOINT_FRAME_ID, bytes(b))

    def tick(self, *frames: CanFrame) -> None:
        self.drv.rx.extend(frames)
        self.node.tick()

    def run(self, n: int, **sp) -> None:  # noqa: ANN003
        for _ in range(n):
            self.tick(self.sp_frame(**sp), self.fb_frame())

    def valve_mv(self) -> int:
        return codec.valve_command_unpack(self.drv.tx[-2].data).valve_voltage

    def status(self) -> codec.ControllerStatus:
        return codec.controller_status_unpack(self.drv.tx[-1].data)


def bad_frames(b: Bench) -> dict[int, CanFrame]:
    good = b.fb_frame()
    flipped = bytearray(good.data)
    flipped[4] ^= 0x01
    b.cf = (b.cf - 1) & 0xF  # rewind so the next good frame keeps the sequence
    return {
        REJ_LENGTH: CanFrame(good.can_id, good.data[:7]),
        REJ_CRC: CanFrame(good.can_id, bytes(flipped)),
        REJ_COUNTER: b.fb_frame(counter=b.cf),  # repeats the last counter
        REJ_RANGE: b.fb_frame(pos_um=203_000, counter=(b.cf + 1) & 0xF),
    }
