"""CAN traces: writing them in the standard formats and reading them back.

The format is chosen by the file suffix through python-can's own writers
and readers: ``.blf`` (default), ``.asc``, ``.log`` (candump -L, readable by
``cantools decode``), ``.csv``, ``.trc``, and ``.mf4`` where asammdf is
installed (``pip install 'pneubench[mf4]'``).

A :class:`Record` is what the analysis needs of one frame: timestamp,
identifier and data.  In lock-step runs the timestamps are simulated time.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import NamedTuple

import can

SUFFIXES = (".blf", ".asc", ".log", ".csv", ".trc", ".mf4")
DEFAULT_TRACE = "trace.blf"
BLF_CONTAINER_BYTES = 4096
"""Small BLF containers: python-can flushes one when it is full, so a killed writer loses
at most the unflushed one, about a hundred frames (the default 128 KiB container holds
about 2,450)."""


class Record(NamedTuple):
    t_s: float
    can_id: int
    data: bytes


class TraceError(ValueError):
    """A trace that cannot be written or read; one line naming the file."""


def check_trace_path(path: Path) -> None:
    """Reject an unsupported suffix before anything is written."""
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise TraceError(
            f"{path}: unsupported trace format {suffix or '(none)'!r}; "
            f"use one of {', '.join(SUFFIXES)}"
        )
    if suffix == ".mf4" and importlib.util.find_spec("asammdf") is None:
        raise TraceError(f"{path}: MF4 needs asammdf: pip install 'pneubench[mf4]'")


def open_writer(path: Path) -> can.io.generic.MessageWriter:
    check_trace_path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    kwargs: dict[str, object] = {}
    if path.suffix.lower() == ".blf":
        kwargs["max_container_size"] = BLF_CONTAINER_BYTES
    return can.Logger(path, **kwargs)  # type: ignore[arg-type]


def to_message(rec: Record, *, is_rx: bool = True) -> can.Message:
    return can.Message(
        timestamp=rec.t_s,
        arbitration_id=rec.can_id,
        data=rec.data,
        is_extended_id=rec.can_id > 0x7FF,
        is_rx=is_rx,
        channel=0,
    )


def read(path: Path) -> list[Record]:
    """All frames of a trace file, in file order."""
    path = Path(path)
    if not path.is_file():
        raise TraceError(f"{path}: no such trace file")
    check_trace_path(path)
    try:
        with can.LogReader(path) as reader:
            return list(_records(reader))
    except TraceError:
        raise
    except Exception as exc:  # python-can's readers raise many kinds on corrupt input
        raise TraceError(f"{path}: cannot read trace: {type(exc).__name__}: {exc}") from None


def _records(messages: Iterable[can.Message]) -> Iterator[Record]:
    for msg in messages:
        if msg.is_error_frame or msg.is_remote_frame:
            continue
        yield Record(float(msg.timestamp), int(msg.arbitration_id), bytes(msg.data))
