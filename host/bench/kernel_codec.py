"""The kernel loop's frame codec, generated from the DBC when this module is imported.

:data:`CODEC` names each function the loop calls, the frame, the direction
and the node's signals in the order the node passes them (the same tuples
:class:`~host.nodes.sender.HostSender` and :class:`~sim_bridge.node.BridgeNode`
hand to :meth:`dbc.codec.FrameCodec.packer`); :func:`source` is the code
:meth:`dbc.codec.FrameCodec.array_packer_source` and
:meth:`~dbc.codec.FrameCodec.array_unpacker_source` generate for them, and
the module defines those functions (plain Python, which numba compiles).

A module of its own, importable by name, because numba's cache of the loop
names the module of every function it was compiled from and imports it when
it loads the cache.
"""

from __future__ import annotations

import dbc
from dbc.codec import codec
from host.nodes.sender import EXPERIMENT_SIGNALS, SETPOINT_SIGNALS, STATUS_SIGNALS
from sim_bridge.node import COMMAND_SIGNALS, FEEDBACK_SIGNALS

PAYLOAD_SIGNALS = ("PayloadMass",)
"""What the bridge's experiment listener reads of EXPERIMENT."""

CODEC: dict[str, tuple[int, str, tuple[str, ...]]] = {
    "pack_setpoint": (dbc.SETPOINT_ID, "pack", SETPOINT_SIGNALS),
    "pack_experiment": (dbc.EXPERIMENT_ID, "pack", EXPERIMENT_SIGNALS),
    "pack_feedback": (dbc.PLANT_FEEDBACK_ID, "pack", FEEDBACK_SIGNALS),
    "unpack_payload": (dbc.EXPERIMENT_ID, "unpack", PAYLOAD_SIGNALS),
    "unpack_volts": (dbc.VALVE_COMMAND_ID, "unpack", COMMAND_SIGNALS),
    "unpack_state": (dbc.CONTROLLER_STATUS_ID, "unpack", STATUS_SIGNALS),
}
"""The loop's codec: name -> (frame, direction, the node's signals in its order)."""


def source() -> str:
    """The code of :data:`CODEC`'s functions, generated from the DBC's layouts."""
    parts = []
    for name, (frame_id, kind, names) in CODEC.items():
        c = codec(frame_id)
        make = c.array_packer_source if kind == "pack" else c.array_unpacker_source
        parts.append(make(name, names))
    return "\n\n".join(parts) + "\n"


exec(compile(source(), f"<{__name__}: generated from {dbc.DBC_PATH.name}>", "exec"), globals())  # noqa: S102
