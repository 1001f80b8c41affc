"""CAN traces: writing them in the standard formats and reading them back.

The format is chosen by the file suffix through python-can's own writers
and readers: ``.blf`` (default), ``.asc``, ``.log`` (candump -L, readable by
``cantools decode``), ``.csv``, ``.trc``, and ``.mf4`` where asammdf is
installed (``pip install asammdf``, or the ``mf4`` extra).

A :class:`Record` is what the analysis needs of one frame: timestamp,
identifier and data.  In lock-step runs the timestamps are simulated time.

Two writers: :func:`open_writer` (python-can's, fed ``can.Message`` objects:
the ``pneubench log`` process) and :func:`open_record_writer` (fed records:
the bench's recorder).  For BLF the latter is :class:`BlfRecordWriter`,
python-can's BLF writer with the per-frame work cut to one ``struct.pack``
and each full container flushed to the operating system; its files are byte
for byte those of python-can's writer.
"""

from __future__ import annotations

import importlib.util
import logging
import os
import struct
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import NamedTuple, Protocol

import can
from can.io import blf

from host.base.errors import InputError, StorageError

SUFFIXES = (".blf", ".asc", ".log", ".csv", ".trc", ".mf4")
FORMATS = {
    ".blf": "BLF (Vector binary logging)",
    ".asc": "ASC (Vector ASCII)",
    ".log": "candump -L log",
    ".csv": "python-can CSV",
    ".trc": "PCAN-View TRC",
    ".mf4": "ASAM MDF 4",
}
"""What each suffix's file must be (python-can reads it by its suffix)."""
DEFAULT_TRACE = "trace.blf"
BLF_CONTAINER_BYTES = 4096
"""Small BLF containers: python-can flushes one when it is full, so a killed writer loses
at most the unflushed one, about a hundred frames (the default 128 KiB container holds
about 2,450)."""


class Record(NamedTuple):
    t_s: float
    can_id: int
    data: bytes


class RecordWriter(Protocol):
    """Writes records to a trace file (:func:`open_record_writer`)."""

    def write(self, rec: Record, is_rx: bool = True) -> None:
        """Append one frame; ``is_rx`` False for a frame the recording node sent itself."""
        ...

    def stop(self) -> None:
        """Write everything still held and close the file."""
        ...


class TraceError(InputError):
    """A trace that cannot be written or read; one line naming the file."""


class TraceWriteError(StorageError):
    """The trace file could not be written (a full disk, a file system gone): one line naming
    it and why; ``frames_written`` frames are known to be in the file (None: not known)."""

    def __init__(self, path: Path, why: str, frames_written: int | None) -> None:
        super().__init__(f"{path}: cannot write the trace: {why}")
        self.path = path
        self.why = why
        self.frames_written = frames_written


def _why(exc: OSError) -> str:
    return exc.strerror or str(exc)


def check_trace_path(path: Path) -> None:
    """Reject an unsupported suffix before anything is written."""
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise TraceError(
            f"{path}: unsupported trace format {suffix or '(none)'!r}; "
            f"use one of {', '.join(SUFFIXES)}"
        )
    if suffix == ".mf4" and importlib.util.find_spec("asammdf") is None:
        raise TraceError(
            f"{path}: MF4 needs asammdf: pip install asammdf (or the mf4 extra: "
            "pip install '.[mf4]' in a pneubench checkout, 'pneubench[mf4]' from an index)"
        )


def open_writer(path: Path, *, final: Path | None = None) -> can.io.generic.MessageWriter:
    """python-can's writer for ``path``'s suffix; ``final``: the name the file will have
    once renamed (a .trc header records its file's name: the final one, not the partial)."""
    check_trace_path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    kwargs: dict[str, object] = {}
    if path.suffix.lower() == ".blf":
        kwargs["max_container_size"] = BLF_CONTAINER_BYTES
    writer = can.Logger(path, **kwargs)
    if final is not None and isinstance(writer, can.TRCWriter):  # its header names its file
        writer.filepath = os.path.abspath(final)
    return writer


def open_record_writer(path: Path, *, final: Path | None = None) -> RecordWriter:
    """A writer of records to ``path``, in the format its suffix names (``final``: see
    :func:`open_writer`)."""
    check_trace_path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".blf":
        return BlfRecordWriter(path)
    try:
        writer = open_writer(path, final=final)
    except OSError as exc:
        raise TraceWriteError(path, _why(exc), 0) from None
    return _MessageRecordWriter(writer, path)


class _MessageRecordWriter:
    """Records through a python-can writer, one ``can.Message`` each (the text formats).

    A failed write raises :class:`TraceWriteError` (how many frames reached the file is
    not known: the writer buffers); ``stop`` after one closes the file without retrying.
    """

    def __init__(self, writer: can.Listener, path: Path) -> None:
        self._writer = writer
        self._path = path
        self._failed = False

    def write(self, rec: Record, is_rx: bool = True) -> None:
        try:
            self._writer.on_message_received(to_message(rec, is_rx=is_rx))
        except OSError as exc:
            self._failed = True
            raise TraceWriteError(self._path, _why(exc), None) from None

    def stop(self) -> None:
        try:
            self._writer.stop()
        except OSError as exc:
            if not self._failed:
                self._failed = True
                raise TraceWriteError(self._path, _why(exc), None) from None


_CAN_OBJECT = struct.Struct(
    "<" + "".join(s.format.lstrip("<") for s in (
        blf.OBJ_HEADER_BASE_STRUCT, blf.OBJ_HEADER_V1_STRUCT, blf.CAN_MSG_STRUCT))
)  # fmt: skip
"""One CAN_MESSAGE object as python-can's BLF writer lays it out: base header, v1 header,
message (48 bytes, a multiple of 4: no padding)."""
_HEADER_SIZE = blf.OBJ_HEADER_BASE_STRUCT.size + blf.OBJ_HEADER_V1_STRUCT.size
_CHANNEL = 1
"""The BLF channel of every frame: python-can's writer numbers from 1, and records carry
channel 0 (:func:`to_message`)."""


class BlfRecordWriter(blf.BLFWriter):
    """python-can's BLF writer fed records: one ``struct.pack`` per frame, the same bytes.

    The file is byte for byte that of ``blf.BLFWriter.on_message_received(
    to_message(rec))`` (tests/host/analysis/test_trace.py compares them): each record becomes
    one 48-byte CAN_MESSAGE object, nanosecond timestamps from the first
    frame's millisecond, containers of :data:`BLF_CONTAINER_BYTES`
    uncompressed bytes, zlib's default level.  What the per-frame path saves
    is python-can's ``Message`` and its generic field handling.

    A full container is compressed and written at once, and the file flushed
    to the operating system: a SIGKILL loses only the container being filled
    (at most 86 frames, 85 whole and one split), where python-can's writer
    also loses the compressed containers its file buffer holds.  (Compressing
    on a thread of its own measured no faster here: the handoffs of the GIL
    cost what the thread saved, and more on a loaded machine.)

    A write the file system refuses (a full disk) raises :class:`TraceWriteError`
    with ``frames_written``, the frames whole in the file's flushed containers; the
    file is then closed as it is (its header still the placeholder: readers take the
    containers up to the failed one).
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.frames_written = 0
        """Frames whole in the containers flushed to the operating system so far."""
        self._failed = False
        try:
            super().__init__(path, max_container_size=BLF_CONTAINER_BYTES)
        except OSError as exc:
            raise TraceWriteError(self.path, _why(exc), 0) from None

    def write(self, rec: Record, is_rx: bool = True) -> None:
        t = rec.t_s
        start = self.start_timestamp
        if start is None:  # python-can's rule: the first frame's time, to the millisecond
            start = self.start_timestamp = int(t * 1000) / 1000
        self.stop_timestamp = t
        ns = int((t - start) * 1e9)
        can_id = rec.can_id
        self._buffer.append(
            _CAN_OBJECT.pack(
                b"LOBJ", _HEADER_SIZE, 1, _CAN_OBJECT.size, blf.CAN_MESSAGE,
                blf.TIME_ONE_NANS, 0, 0, ns if ns > 0 else 0,
                _CHANNEL, 0 if is_rx else blf.DIR, len(rec.data),
                can_id | blf.CAN_MSG_EXT if can_id > 0x7FF else can_id, rec.data,
            )
        )  # fmt: skip
        self._buffer_size += _CAN_OBJECT.size
        self.object_count += 1
        if self._buffer_size >= self.max_container_size:
            self._flush()

    def _flush(self) -> None:
        """python-can's ``_flush``, and the file flushed to the operating system."""
        if self._failed:
            return
        try:
            super()._flush()
            if not self.file.closed:
                self.file.flush()
        except OSError as exc:
            self._failed = True
            raise TraceWriteError(self.path, _why(exc), self.frames_written) from None
        split = -(-self._buffer_size // _CAN_OBJECT.size)  # objects (partly) left in the tail
        self.frames_written = self.object_count - split

    def stop(self) -> None:
        """python-can's ``stop``; after a failed write, the file closed as it is."""
        if self._failed:
            try:
                self.file.close()  # the buffered bytes of the failed write may fail again
            except OSError:
                pass
            return
        try:
            super().stop()
        except TraceWriteError:
            raise
        except OSError as exc:
            self._failed = True
            try:
                self.file.close()
            except OSError:
                pass
            raise TraceWriteError(self.path, _why(exc), self.frames_written) from None
        self.frames_written = self.object_count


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
    if not path.exists():
        raise TraceError(f"{path}: no such trace file")
    if not path.is_file():  # a FIFO would block the read, a device never end it
        raise TraceError(f"{path}: not a regular file (a directory, FIFO or device): not a trace")
    check_trace_path(path)
    quiet = logging.getLogger("can")  # its readers log each bad line; one error says it all
    level = quiet.level
    quiet.setLevel(logging.CRITICAL)
    try:
        with can.LogReader(path) as reader:
            return list(_records(reader))
    except TraceError:
        raise
    except Exception as exc:  # python-can's readers raise many kinds on corrupt input
        what = FORMATS.get(path.suffix.lower(), path.suffix)
        raise TraceError(
            f"{path}: not a {what} trace that python-can can read ({type(exc).__name__}: {exc}); "
            f"is it a trace? (the suffix picks the format: {', '.join(SUFFIXES)})"
        ) from None
    finally:
        quiet.setLevel(level)


def _records(messages: Iterable[can.Message]) -> Iterator[Record]:
    for msg in messages:
        if msg.is_error_frame or msg.is_remote_frame:
            continue
        yield Record(float(msg.timestamp), int(msg.arbitration_id), bytes(msg.data))
