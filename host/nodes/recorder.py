"""The in-process bench's recorder: every frame of the bus into the trace, stamped per tick.

The host node's own bus connection sees every other node's frames; the
recorder takes them once per tick and writes them, and the host's own
SETPOINT and experiment frames, to the trace writer, keeping a :class:`~host.trace.Record` of each
for the metrics.
"""

from __future__ import annotations

import can

from host.trace import Record, to_message


class FrameRecorder:
    """Records frames into ``writer`` (a python-can writer) and :attr:`records`.

    ``late_frames`` counts expected frame ids that had not arrived by the end
    of their tick (real time: a frame that slipped into the next period).
    """

    def __init__(self, bus: can.BusABC, writer: can.Listener) -> None:
        self.bus = bus
        self.writer = writer
        self.records: list[Record] = []
        self.late_frames = 0

    def own(self, msgs: list[can.Message], t_s: float) -> None:
        """Record the frames this node sent itself (its bus does not echo them back)."""
        for msg in msgs:
            self._log(Record(t_s, msg.arbitration_id, bytes(msg.data)), is_rx=False)

    def collect(self, t_s: float, *, expect: tuple[int, ...] = ()) -> None:
        """Record the frames received since the last call, stamped ``t_s``."""
        seen: set[int] = set()
        while True:
            msg = self.bus.recv(timeout=0)
            if msg is None:
                break
            if msg.is_error_frame:
                continue
            seen.add(msg.arbitration_id)
            self._log(Record(t_s, msg.arbitration_id, bytes(msg.data)), is_rx=True)
        self.late_frames += sum(1 for i in expect if i not in seen)

    def _log(self, rec: Record, *, is_rx: bool) -> None:
        self.records.append(rec)
        self.writer.on_message_received(to_message(rec, is_rx=is_rx))
