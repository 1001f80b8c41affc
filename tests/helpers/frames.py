"""Bench frames built by hand: E2E-protected, at given positions and setpoints."""

from __future__ import annotations

import dbc
from dbc import e2e
from host.analysis.metrics import PERIOD_S
from host.analysis.trace import Record


def protected(frame_id: int, data: bytes) -> bytes:
    """``data`` with its E2E CRC in byte 0, as the sending node would have put it."""
    out = bytearray(data)
    e2e.protect(dbc.e2e_data_id(frame_id), out, out[1] & 0x0F)
    return bytes(out)


def frames_of(
    reference: list[float], position: list[float], drop: set[int] = frozenset()
) -> list[Record]:
    db = dbc.load()
    sp = db.get_message_by_frame_id(dbc.SETPOINT_ID)
    fb = db.get_message_by_frame_id(dbc.PLANT_FEEDBACK_ID)
    vc = db.get_message_by_frame_id(dbc.VALVE_COMMAND_ID)
    out = []
    for k, (r, y) in enumerate(zip(reference, position, strict=True)):
        t = k * PERIOD_S
        c = k & 0xF
        out.append(
            Record(
                t,
                dbc.SETPOINT_ID,
                sp.encode(
                    {
                        "Crc": 0,
                        "AliveCounter": c,
                        "Enable": 1,
                        "TrialStart": 0,
                        "ControllerSelect": 1,
                        "PositionSetpoint": r,
                    }
                ),
            )
        )
        if k not in drop:
            out.append(
                Record(
                    t,
                    dbc.PLANT_FEEDBACK_ID,
                    fb.encode(
                        {
                            "Crc": 0,
                            "AliveCounter": c,
                            "ValveTimeout": 0,
                            "HardStopContact": 0,
                            "ExperimentMismatch": 0,
                            "RodPosition": y,
                            "PressureA": 1e5,
                            "PressureB": 1e5,
                        }
                    ),
                )
            )
        out.append(
            Record(
                t,
                dbc.VALVE_COMMAND_ID,
                vc.encode(
                    {"Crc": 0, "AliveCounter": c, "ExcitationApplied": 0, "ValveVoltage": 0.0}
                ),
            )
        )
    return [Record(r.t_s, r.can_id, protected(r.can_id, r.data)) for r in out]
