"""A run's frames as arrays: the form the metrics are computed on.

:class:`FrameTable` holds, per frame in recording order, its timestamp, identifier,
data length and data bytes (zero-padded to the longest frame, at least 8).  A runner
that records :class:`~host.analysis.trace.Record` objects is turned into one by
:meth:`FrameTable.from_records`; the kernel engine, which writes its frames into
arrays, hands them over as they are (:meth:`FrameTable.of`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from host.analysis.trace import Record


@dataclass(frozen=True)
class FrameTable:
    """Frames in recording order (each array one entry per frame)."""

    t_s: np.ndarray
    """Timestamps (s), float64."""
    can_id: np.ndarray
    """Identifiers, int64."""
    length: np.ndarray
    """Data lengths (bytes), int64."""
    data: np.ndarray
    """The data bytes, uint8, shape (n, width), width >= 8, zero past each length."""

    @classmethod
    def of(
        cls, t_s: np.ndarray, can_id: np.ndarray, length: np.ndarray, data: np.ndarray
    ) -> FrameTable:
        """A table of arrays as given (converted to the field types; ``data`` (n, >= 8) bytes)."""
        return cls(
            np.ascontiguousarray(t_s, np.float64),
            np.ascontiguousarray(can_id, np.int64),
            np.ascontiguousarray(length, np.int64),
            np.ascontiguousarray(data, np.uint8),
        )

    @classmethod
    def from_records(cls, records: Sequence[Record]) -> FrameTable:
        n = len(records)
        t = np.fromiter((r.t_s for r in records), np.float64, n)
        ids = np.fromiter((r.can_id for r in records), np.int64, n)
        lens = np.fromiter((len(r.data) for r in records), np.int64, n)
        width = max(8, int(lens.max()) if n else 8)
        raw = b"".join(bytes(r.data).ljust(width, b"\0") for r in records)
        return cls(t, ids, lens, np.frombuffer(raw, np.uint8).reshape(n, width))

    def __len__(self) -> int:
        return len(self.t_s)

    def take(self, index: np.ndarray) -> FrameTable:
        """The frames at ``index`` (a boolean mask or indices), in order."""
        return FrameTable(self.t_s[index], self.can_id[index], self.length[index], self.data[index])

    def words(self) -> np.ndarray:
        """Each frame's first 8 bytes as a little-endian uint64 (what column unpackers read)."""
        first = self.data if self.data.shape[1] == 8 else np.ascontiguousarray(self.data[:, :8])
        return first.view("<u8").reshape(-1)

    def payload(self, i: int) -> bytes:
        """Frame ``i``'s data."""
        return bytes(self.data[i, : int(self.length[i])])

    def records(self) -> list[Record]:
        """The frames as records."""
        return [Record(t, i, self.payload(k)) for k, (t, i) in enumerate(zip(
            self.t_s.tolist(), self.can_id.tolist(), strict=True))]  # fmt: skip


Frames = Sequence[Record] | FrameTable
"""A run's frames in either form: records in recording order, or their table."""


def as_table(frames: Frames) -> FrameTable:
    """``frames`` as a :class:`FrameTable` (records converted, a table as it is)."""
    return frames if isinstance(frames, FrameTable) else FrameTable.from_records(frames)
