"""The in-process bench's recorder: every frame of the bus, stamped per tick, kept and traced.

The host node's own bus connection sees every other node's frames; the
recorder takes them once per tick and keeps a :class:`~host.analysis.trace.Record` of
each, and of the host's own SETPOINT and experiment frames, for the metrics;
with a trace writer (:func:`host.analysis.trace.open_record_writer`) it also writes
them to the trace.
"""

from __future__ import annotations

import can

from host.analysis.trace import Record, RecordWriter


class FrameRecorder:
    """Records frames into :attr:`records` and, unless ``writer`` is None, the trace.

    ``late_frames`` counts expected frame ids that had not arrived by the end
    of their tick (real time: a frame that slipped into the next period).
    """

    def __init__(
        self,
        bus: can.BusABC,
        writer: RecordWriter | None,
        *,
        arrival_ids: frozenset[int] = frozenset(),
        epoch_s: float = 0.0,
    ) -> None:
        self.bus = bus
        self.writer = writer
        self.arrival_ids = arrival_ids
        """Frames stamped on their arrival by whoever put them on this bus (a link from a
        device on its own clock, in real time): recorded at ``epoch_s`` + that stamp."""
        self.epoch_s = epoch_s
        self.records: list[Record] = []
        self.late_frames = 0
        self._write = writer.write if writer is not None else None

    def own(self, msgs: list[can.Message], t_s: float) -> None:
        """Record the frames this node sent itself (its bus does not echo them back).

        On a connection through the fault layer (:class:`~host.interfaces.faulty.FaultyBus`
        with ``keep_sent``) the frames recorded are those that reached the bus, whatever
        ``msgs`` says was sent: a frame a fault dropped is not logged as delivered.
        """
        take_sent = getattr(self.bus, "take_sent", None)
        delivered = take_sent() if take_sent is not None else None
        if delivered is not None:
            msgs = delivered
        for msg in msgs:
            rec = Record(t_s, msg.arbitration_id, bytes(msg.data))
            self.records.append(rec)
            if self._write is not None:
                self._write(rec, False)

    def collect(self, t_s: float, *, expect: tuple[int, ...] = ()) -> None:
        """Record the frames received since the last call, stamped ``t_s``."""
        recv = self.bus.recv
        append = self.records.append
        write = self._write
        seen: set[int] = set()
        arrival = self.arrival_ids
        while (msg := recv(timeout=0)) is not None:
            if msg.is_error_frame:
                continue
            can_id = msg.arbitration_id
            seen.add(can_id)
            t = self.epoch_s + msg.timestamp if arrival and can_id in arrival else t_s
            rec = Record(t, can_id, bytes(msg.data))
            append(rec)
            if write is not None:
                write(rec, True)
        if expect:
            self.late_frames += sum(1 for i in expect if i not in seen)
