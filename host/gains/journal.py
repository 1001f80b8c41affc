"""A DAQ master's journal: each decoded sample on disk as it comes, so a killed master keeps them.

The MF4 file is written once, at the measurement's end (asammdf builds it in
memory).  A master killed before that (SIGKILL, a crash, a power-cut of the
machine's process) would lose the whole measurement; the journal is what
survives it.  :class:`JournalWriter` appends every sample pyxcp's DAQ
processor decodes to a plain text file beside the MF4 and hands its buffer to
the operating system at least every :data:`FLUSH_S` of wall time and every
:data:`FLUSH_SAMPLES` samples, whichever comes first: a killed master loses at
most the samples of its last 0.1 s.  A measurement that ends cleanly writes
its MF4 and deletes the journal; one that did not leaves it, and
:func:`read_journal` gives it back (``pneubench measure --recover`` and
``pneubench report``).

The file is JSON Lines (UTF-8), self-describing:

- line 1, the header: ``{"format": "pneubench-daq-journal", "version": 1,
  "epoch_s": ..., "calibration": {...}, "lists": [{"name", "event",
  "prescaler", "variables": [table names], "dto_bytes": [...]}]}``: the layout
  pyxcp set up, the Unix time of the trace's tick 0, the raw parameter set the
  firmware ran on;
- one line per sample: ``[list, rx_ns, fw_ns, raw, raw, ...]`` (the list's
  index, the bus timestamp of the DTO that completed it, the firmware's DAQ
  clock, the raw values in the header's variable order);
- on a clean end, ``{"end": {...}}`` (the master's own counts).

A last line cut by the kill is dropped; anything else that does not parse is
an :class:`~host.base.errors.InputError` naming the file and the line.
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO, TypedDict

from firmware_model.measurements import MEAS_BY_NAME, MeasDef
from host.base.errors import InputError, StorageError

FORMAT = "pneubench-daq-journal"
VERSION = 1
FLUSH_S = 0.1
"""Longest time (wall s) a decoded sample waits in the process before it is written."""
FLUSH_SAMPLES = 10
"""Most samples held before a write (0.1 s of the 10 ms event: a lock-step run goes faster
than the wall clock)."""
SUFFIX = ".journal.jsonl"


def journal_path(mf4: Path) -> Path:
    """The journal beside an MF4 file: ``measurements.mf4`` -> ``measurements.journal.jsonl``."""
    return mf4.with_name(mf4.stem + SUFFIX)


def mf4_path(journal: Path) -> Path:
    """The MF4 file a journal completes (the inverse of :func:`journal_path`)."""
    name = journal.name
    stem = name[: -len(SUFFIX)] if name.endswith(SUFFIX) else journal.stem
    return journal.with_name(stem + ".mf4")


class JournalListJson(TypedDict):
    """A DAQ list as the journal's header records it."""

    name: str
    event: int
    prescaler: int
    variables: list[str]
    dto_bytes: list[int]


@dataclass(frozen=True, slots=True)
class JournalList:
    """One DAQ list's layout, as the header keeps it."""

    name: str
    event: int
    prescaler: int
    variables: tuple[MeasDef, ...]
    dto_bytes: tuple[int, ...]

    def to_json(self) -> JournalListJson:
        return {
            "name": self.name,
            "event": self.event,
            "prescaler": self.prescaler,
            "variables": [m.name for m in self.variables],
            "dto_bytes": list(self.dto_bytes),
        }


@dataclass
class Journal:
    """What a journal holds (:func:`read_journal`)."""

    path: Path
    epoch_s: float
    calibration: dict[str, int] | None
    lists: list[JournalList]
    samples: list[list[tuple[int, int, tuple[int, ...]]]]
    """Per list: (rx_ns, fw_ns, raw values) in arrival order."""
    end: dict[str, Any] | None = None
    """The master's counts at a clean end; None: it stopped without finishing (killed)."""
    cut: bool = False
    """The last line was cut (the kill fell inside a write) and was dropped."""
    last_rx_ns: int | None = field(default=None)

    @property
    def complete(self) -> bool:
        return self.end is not None


class JournalWriter:
    """Appends a measurement's samples to its journal (see the module docstring).

    Thread-safe: pyxcp's receiving thread adds samples while the master's own thread
    opens and closes the file.
    """

    def __init__(
        self,
        path: Path,
        lists: Sequence[JournalList],
        *,
        epoch_s: float,
        calibration: dict[str, int] | None,
        clock: Any = time.monotonic,
    ) -> None:
        self.path = Path(path)
        self._clock = clock
        self._lock = threading.Lock()
        self._held: list[str] = []
        self._last_flush = clock()
        self.samples = 0
        self.failed: str | None = None
        """Why writing stopped (a full disk), None while it writes."""
        header = {
            "format": FORMAT,
            "version": VERSION,
            "epoch_s": epoch_s,
            "calibration": calibration,
            "lists": [lst.to_json() for lst in lists],
        }
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._file: TextIO | None = self.path.open("w", encoding="utf-8")
            self._file.write(json.dumps(header, sort_keys=True) + "\n")
            self._file.flush()
        except OSError as exc:
            raise StorageError(f"{self.path}: cannot write the DAQ journal: {exc}") from None

    def add(self, index: int, rx_ns: int, fw_ns: int, values: Sequence[int]) -> None:
        """One sample of list ``index``; written out when it is time (module docstring)."""
        line = json.dumps([index, rx_ns, fw_ns, *values], separators=(",", ":"))
        with self._lock:
            if self._file is None:
                return
            self._held.append(line)
            self.samples += 1
            now = self._clock()
            if len(self._held) >= FLUSH_SAMPLES or now - self._last_flush >= FLUSH_S:
                self._flush(now)

    def flush(self) -> None:
        """Write what is held now."""
        with self._lock:
            self._flush(self._clock())

    def _flush(self, now: float) -> None:
        self._last_flush = now
        if not self._held or self._file is None:
            return
        text = "\n".join(self._held) + "\n"
        self._held.clear()
        try:
            self._file.write(text)
            self._file.flush()  # to the operating system: a killed process's data is safe there
        except OSError as exc:
            self.failed = f"{self.path}: the DAQ journal could not be written: {exc}"
            self._close_file()

    def close(self, end: Mapping[str, object] | None = None) -> None:
        """Write what is held, the ``end`` record if given, and close (idempotent)."""
        with self._lock:
            self._flush(self._clock())
            if self._file is not None and end is not None:
                try:
                    self._file.write(json.dumps({"end": end}, sort_keys=True) + "\n")
                    self._file.flush()
                except OSError as exc:
                    self.failed = f"{self.path}: the DAQ journal could not be written: {exc}"
            self._close_file()

    def _close_file(self) -> None:
        f, self._file = self._file, None
        if f is not None:
            try:
                f.close()
            except OSError as exc:
                self.failed = (
                    self.failed or f"{self.path}: the DAQ journal could not be closed: {exc}"
                )


def read_journal(path: Path) -> Journal:
    """A journal as written (module docstring); InputError, one line, for anything else."""
    try:
        text = Path(path).read_bytes().decode("utf-8")
    except OSError as exc:
        raise InputError(f"{path}: cannot read the DAQ journal: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a DAQ journal (not UTF-8 text)") from None
    lines = text.split("\n")
    cut = lines[-1] != ""  # a file a kill cut inside a write: its last line has no newline
    lines = lines[:-1] if not cut else lines
    if not lines or not lines[0]:
        raise InputError(f"{path}: not a DAQ journal (empty)")
    header = _header(path, lines[0], last=len(lines) == 1 and cut)
    journal = Journal(path, header[0], header[1], header[2], [[] for _ in header[2]])
    for number, line in enumerate(lines[1:], start=2):
        last = number == len(lines)
        try:
            item = json.loads(line)
        except ValueError:
            if last and cut:
                journal.cut = True
                break
            raise InputError(f"{path}: line {number} is not JSON") from None
        if isinstance(item, dict) and set(item) == {"end"} and isinstance(item["end"], dict):
            journal.end = item["end"]
            continue
        _sample(path, number, item, journal)
    return journal


def _header(
    path: Path, line: str, *, last: bool
) -> tuple[float, dict[str, int] | None, list[JournalList]]:
    try:
        head = json.loads(line)
    except ValueError:
        why = "its header was cut" if last else "its first line is not JSON"
        raise InputError(f"{path}: not a DAQ journal ({why})") from None
    if not isinstance(head, dict) or head.get("format") != FORMAT:
        raise InputError(f"{path}: not a DAQ journal (no {FORMAT!r} header)")
    if head.get("version") != VERSION:
        raise InputError(
            f"{path}: DAQ journal version {head.get('version')!r}; this pneubench reads {VERSION}"
        )
    epoch = head.get("epoch_s")
    if isinstance(epoch, bool) or not isinstance(epoch, int | float) or not math.isfinite(epoch):
        raise InputError(f"{path}: the journal's epoch_s is not a finite number")
    calibration = head.get("calibration")
    if calibration is not None and not (
        isinstance(calibration, dict)
        and all(isinstance(v, int) and not isinstance(v, bool) for v in calibration.values())
    ):
        raise InputError(f"{path}: the journal's calibration is not a set of raw integers")
    lists = []
    for i, raw in enumerate(head.get("lists") or []):
        try:
            names = raw["variables"]
            variables = tuple(MEAS_BY_NAME[n] for n in names)
            lst = JournalList(
                str(raw["name"]),
                int(raw["event"]),
                int(raw["prescaler"]),
                variables,
                tuple(int(n) for n in raw["dto_bytes"]),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"{path}: the journal's list {i} is malformed ({exc})") from None
        lists.append(lst)
    if not lists:
        raise InputError(f"{path}: the journal's header names no DAQ list")
    return float(epoch), calibration, lists


def _sample(path: Path, number: int, item: object, journal: Journal) -> None:
    if (
        not isinstance(item, list)
        or len(item) < 3
        or not all(isinstance(v, int) and not isinstance(v, bool) for v in item)
    ):
        raise InputError(f"{path}: line {number} is not a sample ([list, rx_ns, fw_ns, values])")
    index, rx_ns, fw_ns, *values = item
    if not 0 <= index < len(journal.lists):
        raise InputError(f"{path}: line {number}: no DAQ list {index}")
    if len(values) != len(journal.lists[index].variables):
        raise InputError(
            f"{path}: line {number}: {len(values)} values for list "
            f"{journal.lists[index].name}'s {len(journal.lists[index].variables)} variables"
        )
    journal.samples[index].append((rx_ns, fw_ns, tuple(values)))
    journal.last_rx_ns = rx_ns
