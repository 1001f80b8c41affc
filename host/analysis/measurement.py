"""A run's XCP DAQ measurement: kept as raw samples, written to and read from MF4, summed up.

:class:`Measurement` holds one :class:`Group` per DAQ list (one per event):
the samples' times on the trace's time base (seconds after ``epoch_s``, the
Unix time of tick 0, where the trace's own timestamps count from), the
firmware's DAQ clock, and one :class:`Channel` of raw integers per variable
with its table scaling (:mod:`firmware_model.measurements`).

MF4 (``measurements.mf4`` beside the trace, through asammdf, the ``[mf4]``
extra): one channel group per list, named after its event; each variable a
channel of its raw integers with a linear conversion to its unit (asammdf
gives physical values, ``raw=True`` the integers), the list's time as the
master channel, a ``daq_clock`` channel (s); the header's start time is tick 0.

:meth:`Measurement.summary` is metrics.json's ``measurement``: the DAQ's
frames per second and its share of the bus at the configured bitrate (and
the whole bus's load, from the trace), the DTOs the firmware sent against
those decoded, the samples missing (gaps in the firmware's clock), each
variable's range, and the metrics that need a measured variable (the time
the PID's integrator sat at its clamp).
"""

from __future__ import annotations

import datetime
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any
from xml.etree import ElementTree

from firmware_model import daq as slave_daq
from firmware_model.measurements import MEAS_BY_NAME
from firmware_model.params import Params
from host.analysis.metrics_types import MeasurementSummary
from host.analysis.trace import Record
from host.base.errors import InputError, UnavailableError
from host.gains.daq import DaqSample, ListResult
from host.gains.journal import Journal, journal_path, read_journal

MF4_NAME = "measurements.mf4"
"""The measurement's file name beside the trace."""
CLOCK_CHANNEL = "daq_clock"
DEFAULT_BITRATE = 500_000
"""Bit rate the bus load is figured at when the bus options name none (the A2L's BAUDRATE)."""
_NUMPY_TYPES = {"uint8": "uint8", "int16": "int16", "uint16": "uint16", "int32": "int32",
                "uint32": "uint32"}  # fmt: skip


def frame_bits(data_bytes: int, *, stuffing: bool = True) -> int:
    """Bits on the wire of a classic CAN data frame with an 11-bit id and ``data_bytes`` bytes.

    47 + 8 n bits without stuffing (SOF, id, RTR, IDE, r0, DLC, data, CRC and its
    delimiter, ACK, EOF, the 3-bit intermission); ``stuffing``: the worst case
    adds one bit per 4 of the 34 + 8 n stuffed bits (SOF to CRC): 135 bits at 8 bytes.
    """
    bits = 47 + 8 * data_bytes
    if stuffing:
        bits += (34 + 8 * data_bytes - 1) // 4
    return bits


@dataclass
class Channel:
    """One measured variable: raw integers and the table's scaling."""

    name: str
    ctype: str
    unit: str
    scale_num: int
    scale_den: int
    description: str
    raw: list[int] = field(default_factory=list)

    @property
    def scale(self) -> float:
        return self.scale_num / self.scale_den

    def physical(self) -> list[float]:
        s = self.scale
        return [v * s for v in self.raw]


@dataclass
class Group:
    """One DAQ list's samples."""

    name: str
    event: int
    prescaler: int
    t_s: list[float]
    """Sample times, s after the measurement's epoch (its DTO's arrival on the bus)."""
    clock_s: list[float]
    """The firmware's DAQ clock at each sample, s from the list's first sample."""
    channels: list[Channel]
    dto_bytes: list[int] = field(default_factory=list)
    """Length of each of the list's DTOs (its ODT layout; empty when read back from MF4)."""

    @property
    def period_s(self) -> float:
        return slave_daq.EVENTS[self.event].period_s * self.prescaler

    def missing(self) -> int:
        """Samples missing between the first and the last: gaps in the firmware's clock."""
        if not self.clock_s:
            return 0
        step = self.period_s
        gaps = 0
        for a, b in zip(self.clock_s, self.clock_s[1:], strict=False):
            gaps += max(round((b - a) / step) - 1, 0)
        return gaps


@dataclass
class Measurement:
    """A run's DAQ measurement (see the module docstring)."""

    epoch_s: float
    groups: list[Group]
    dtos_sent: int | None = None
    """DTOs the firmware's slave sent (None: not known to this process)."""
    dtos_received: int | None = None
    """DTOs pyxcp's processor decoded."""
    send_errors: int = 0
    duration_s: float | None = None
    calibration: dict[str, int] | None = None
    """The raw parameter set the firmware ran on (the MF4 header's comment keeps it)."""
    journal: Path | None = None
    """The journal the master kept of these samples (:mod:`host.gains.journal`): removed once
    the MF4 beside it is written whole."""
    recovered: str | None = None
    """Set when the samples come from the journal of a master that did not finish (killed):
    what was recovered, in one line (a problem: the measurement is cut)."""

    @classmethod
    def from_journal(cls, path: Path) -> Measurement:
        """The measurement a master's journal holds (every sample it wrote before it stopped).

        A journal without its end record is a master that was killed or crashed: the
        measurement is :attr:`recovered` (a problem, with how far it goes).
        """
        journal = read_journal(path)
        lists = [
            ListResult(
                name=lst.name,
                event=lst.event,
                prescaler=lst.prescaler,
                variables=list(lst.variables),
                odts=len(lst.dto_bytes),
                dto_bytes=list(lst.dto_bytes),
                samples=[DaqSample(rx, fw, values) for rx, fw, values in samples],
            )
            for lst, samples in zip(journal.lists, journal.samples, strict=True)
        ]
        end = journal.end or {}
        measured = cls.from_lists(
            lists,
            epoch_s=journal.epoch_s,
            dtos_sent=_count(end.get("dtos_sent")),
            dtos_received=_count(end.get("dtos_received")) or 0,
            duration_s=None,
            calibration=journal.calibration,
        )
        if not journal.complete:
            measured.dtos_received = None
        measured.journal = Path(path)
        measured.recovered = _recovery_note(journal, measured)
        return measured

    @classmethod
    def from_lists(
        cls,
        lists: Sequence[ListResult],
        *,
        epoch_s: float,
        dtos_sent: int | None,
        dtos_received: int,
        send_errors: int = 0,
        duration_s: float | None = None,
        calibration: dict[str, int] | None = None,
    ) -> Measurement:
        """What a :class:`~host.gains.daq.DaqMaster` measured, on the trace's time base.

        The DTOs' bus timestamps are Unix times (the lock-step bench stamps them with
        its tick's trace time); sample times are seconds after ``epoch_s``, rounded to
        the microsecond.
        """
        groups = []
        for lst in lists:
            t = [round(s.rx_ns / 1e9 - epoch_s, 6) for s in lst.samples]
            clock = [round(s.fw_ns / 1e9, 6) for s in lst.samples]
            channels = []
            for i, m in enumerate(lst.variables):
                channels.append(
                    Channel(
                        m.name,
                        m.ctype,
                        m.unit,
                        m.scale_num,
                        m.scale_den,
                        m.description,
                        [s.values[i] for s in lst.samples],
                    )
                )
            groups.append(Group(lst.name, lst.event, lst.prescaler, t, clock, channels,
                                list(lst.dto_bytes)))  # fmt: skip
        return cls(epoch_s, groups, dtos_sent, dtos_received, send_errors, duration_s, calibration)

    def channel(self, name: str) -> tuple[list[float], Channel]:
        """The sample times and the channel of a variable; KeyError if not measured."""
        for g in self.groups:
            for ch in g.channels:
                if ch.name == name:
                    return g.t_s, ch
        raise KeyError(name)

    @property
    def names(self) -> list[str]:
        return [ch.name for g in self.groups for ch in g.channels]

    # ------------------------------------------------------------------ MF4
    def write_mf4(self, path: Path) -> Path:
        """Write the measurement as MF4 (asammdf); UnavailableError without the extra."""
        asammdf, np = _asammdf()
        mdf = asammdf.MDF(version="4.10")
        for g in self.groups:
            t = np.asarray(g.t_s, dtype=np.float64)
            signals = [
                asammdf.Signal(
                    samples=np.asarray(ch.raw, dtype=_NUMPY_TYPES[ch.ctype]),
                    timestamps=t,
                    name=ch.name,
                    unit=ch.unit,
                    conversion={"a": ch.scale, "b": 0.0},
                    comment=ch.description,
                )
                for ch in g.channels
            ]
            signals.append(
                asammdf.Signal(
                    samples=np.asarray(g.clock_s, dtype=np.float64),
                    timestamps=t,
                    name=CLOCK_CHANNEL,
                    unit="s",
                    comment="the firmware's DAQ clock (10 ms ticks), s from the first sample",
                )
            )
            mdf.append(
                signals,
                acq_name=g.name,
                comment=f"XCP DAQ list on event {g.event} ({slave_daq.EVENTS[g.event].name}); "
                f"prescaler {g.prescaler}; DTO bytes {' '.join(map(str, g.dto_bytes))}",
            )
        mdf.header.start_time = datetime.datetime.fromtimestamp(self.epoch_s, tz=datetime.UTC)
        mdf.header.comment = json.dumps(
            {"source": "pneubench XCP DAQ", "calibration": self.calibration}, sort_keys=True
        )
        path.parent.mkdir(parents=True, exist_ok=True)
        partial = path.with_name(f"{path.stem}.partial{path.suffix}")  # asammdf keeps .mf4
        mdf.save(partial, overwrite=True)
        mdf.close()
        partial.replace(path)
        if self.journal is not None and self.journal.resolve() == journal_path(path).resolve():
            self.journal.unlink(missing_ok=True)  # the file now holds every sample it held
            self.journal = None
        return path

    @classmethod
    def read_mf4(cls, path: Path) -> Measurement:
        """A measurement written by :meth:`write_mf4` (raw values, times, groups)."""
        asammdf, _ = _asammdf()
        try:
            mdf = asammdf.MDF(str(path))
        except Exception as exc:  # asammdf raises many kinds for a file that is not MF4
            raise InputError(f"{path}: not a readable MF4 measurement ({exc})") from None
        try:
            epoch = mdf.header.start_time.timestamp()
            calibration = _header_calibration(mdf.header.comment)
            groups = []
            for index, grp in enumerate(mdf.groups):
                name = grp.channel_group.acq_name or f"group{index}"
                event = next((e.number for e in slave_daq.EVENTS if e.short_name == name), 0)
                chans: list[Channel] = []
                t: list[float] = []
                clock: list[float] = []
                for ch in grp.channels:
                    if ch.name != CLOCK_CHANNEL and ch.name not in MEAS_BY_NAME:
                        continue  # the master channel
                    sig = mdf.get(ch.name, group=index, raw=True)
                    if ch.name == CLOCK_CHANNEL:
                        clock = [float(v) for v in sig.samples]
                        t = [float(v) for v in sig.timestamps]
                        continue
                    m = MEAS_BY_NAME[ch.name]
                    t = [float(v) for v in sig.timestamps]
                    chans.append(
                        Channel(
                            m.name,
                            m.ctype,
                            m.unit,
                            m.scale_num,
                            m.scale_den,
                            m.description,
                            [int(v) for v in sig.samples],
                        )  # fmt: skip
                    )
                prescaler, dto_bytes = _layout(grp)
                groups.append(Group(name, event, prescaler, t, clock, chans, dto_bytes))
        finally:
            mdf.close()
        return cls(epoch, groups, calibration=calibration)

    # ------------------------------------------------------------------ metrics
    def summary(
        self,
        *,
        bitrate: int = DEFAULT_BITRATE,
        params: Params | None = None,
        records: Sequence[Record] | None = None,
    ) -> MeasurementSummary:
        """metrics.json's ``measurement`` (see the module docstring).

        ``params``: the set the firmware ran on (default: :attr:`calibration`).
        """
        if params is None and self.calibration is not None:
            params = Params(**self.calibration)
        duration = self.duration_s or max((g.t_s[-1] for g in self.groups if g.t_s), default=0.0)
        configured_fps = 0.0
        configured_bits = 0.0
        for g in self.groups:
            rate = 1.0 / g.period_s
            configured_fps += len(g.dto_bytes) * rate
            configured_bits += sum(frame_bits(n) for n in g.dto_bytes) * rate
        received = self.dtos_received
        measured_fps = received / duration if received is not None and duration > 0 else None
        lost = (
            max(self.dtos_sent - self.dtos_received, 0)
            if self.dtos_sent is not None and self.dtos_received is not None
            else None
        )
        out: MeasurementSummary = {
            "file": MF4_NAME,
            "variables": self.names,
            "lists": [
                {
                    "name": g.name,
                    "event": g.event,
                    "prescaler": g.prescaler,
                    "dtos_per_sample": len(g.dto_bytes) or None,
                    "samples": len(g.t_s),
                    "samples_missing": g.missing(),
                }
                for g in self.groups
            ],
            "dtos_sent": self.dtos_sent,
            "dtos_received": received,
            "dtos_lost": lost,
            "dto_send_errors": self.send_errors,
            "bitrate": bitrate,
            "daq_frames_per_s": round(configured_fps, 3),
            "daq_frames_per_s_measured": round(measured_fps, 3) if measured_fps else None,
            "daq_bus_load_pct": round(100.0 * configured_bits / bitrate, 3),
            "bus_load_pct": _bus_load(records, bitrate) if records else None,
            "ranges": {
                ch.name: {
                    "unit": ch.unit,
                    "min": _phys(ch, min(ch.raw)) if ch.raw else None,
                    "max": _phys(ch, max(ch.raw)) if ch.raw else None,
                }
                for g in self.groups
                for ch in g.channels
            },
        }
        at_clamp = self._integrator_at_clamp(params)
        if at_clamp is not None:
            out["pid_integrator_at_clamp_s"] = at_clamp
        out["problems"] = self.problems()
        return out

    def _integrator_at_clamp(self, params: Params | None) -> float | None:
        """Time the PID's integrator sat at +-pid_i_limit (s); None if it was not measured."""
        if params is None:
            return None
        try:
            _, ch = self.channel("pid_integrator_uv")
        except KeyError:
            return None
        group = next(g for g in self.groups if ch in g.channels)
        limit = params.pid_i_limit_mv * 1000
        n = sum(1 for v in ch.raw if abs(v) >= limit)
        return round(n * group.period_s, 6)

    def problems(self) -> list[str]:
        """What was lost: DTOs the master never decoded, samples missing, sends refused."""
        out = []
        if self.recovered is not None:
            out.append(self.recovered)
        if not self.groups:
            out.append("no measurement was written (the DAQ master failed or was stopped)")
        if self.dtos_sent is not None and self.dtos_received is not None:
            if self.dtos_received < self.dtos_sent:
                out.append(
                    f"{self.dtos_sent - self.dtos_received} of {self.dtos_sent} DTOs sent "
                    "were not decoded"
                )
        for g in self.groups:
            if g.missing():
                out.append(f"DAQ list {g.name}: {g.missing()} samples missing")
            if not g.t_s:
                out.append(f"DAQ list {g.name}: no sample")
        if self.send_errors:
            out.append(f"{self.send_errors} DTOs refused by the bus")
        return out


def _count(value: object) -> int | None:
    return value if isinstance(value, int) and not isinstance(value, bool) else None


def _recovery_note(journal: Journal, measured: Measurement) -> str | None:
    """What a journal without its end holds, in one line (None for a finished one)."""
    if journal.complete:
        return None
    n = sum(len(s) for s in journal.samples)
    last = max((g.t_s[-1] for g in measured.groups if g.t_s), default=None)
    upto = f" up to {last:.3f} s" if last is not None else ""
    return (
        f"the DAQ master stopped without finishing (killed?): {n} samples{upto} recovered "
        f"from its journal {journal.path.name}"
    )


def _phys(ch: Channel, raw: int) -> float:
    x = Fraction(raw * ch.scale_num, ch.scale_den)
    return float(x)


def _header_calibration(comment: object) -> dict[str, int] | None:
    """The calibration :meth:`Measurement.write_mf4` put in the header's comment (MF4 XML)."""
    text = str(comment or "")
    if text.lstrip().startswith("<"):
        try:
            node = ElementTree.fromstring(text).find("TX")
        except ElementTree.ParseError:
            return None
        text = node.text or "" if node is not None else ""
    try:
        cal = json.loads(text).get("calibration")
    except (ValueError, AttributeError):
        return None
    if not isinstance(cal, dict):
        return None
    known = {k: int(v) for k, v in cal.items() if isinstance(v, int)}
    try:
        Params(**known)
    except KeyError:  # written for another parameter table
        return None
    return known


def _layout(grp: Any) -> tuple[int, list[int]]:
    """A channel group's prescaler and DTO sizes, from the comment :meth:`write_mf4` gave it."""
    comment = str(getattr(grp.channel_group, "comment", "") or "")
    prescaler = 1
    sizes: list[int] = []
    for part in comment.split(";"):
        key, _, value = part.strip().rpartition(" ") if "DTO" not in part else ("", "", "")
        if part.strip().startswith("prescaler ") and value.isdigit():
            prescaler = int(value)
        elif part.strip().startswith("DTO bytes"):
            sizes = [int(v) for v in part.strip()[len("DTO bytes") :].split() if v.isdigit()]
    return prescaler, sizes


def _bus_load(records: Sequence[Record], bitrate: int) -> float | None:
    """Every frame's bits over the trace's span at ``bitrate`` (worst-case stuffing), %."""
    if len(records) < 2:
        return None
    span = records[-1].t_s - records[0].t_s
    if span <= 0 or not math.isfinite(span):
        return None
    bits = sum(frame_bits(len(r.data)) for r in records)
    return round(100.0 * bits / (bitrate * span), 3)


def _asammdf() -> tuple[Any, Any]:
    try:
        # deferred: asammdf (the [mf4] extra) is optional and slow to import
        import asammdf
        import numpy as np
    except ImportError:
        raise UnavailableError(
            "the measurement is written as MF4, which needs asammdf: pip install 'pneubench[mf4]'"
        ) from None
    return asammdf, np
