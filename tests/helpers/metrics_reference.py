"""The metrics' decoding as it was, frame by frame over records: the reference for the arrays.

host.analysis.metrics decodes a run's frames as arrays (host.analysis.frames.FrameTable);
this is the record-by-record decoding it replaced, kept unchanged as a twin for the tests
(tests/host/analysis/test_metrics.py holds the two equal on drawn traces: corrupt, late, foreign,
duplicated and out-of-window frames).
"""

# ruff: noqa: E501

from __future__ import annotations

import math
import statistics

import numpy as np

import dbc
from dbc import PERIOD_S, e2e
from dbc.codec import codec
from dbc.experiment import ExperimentListener
from host.analysis.metrics import Series
from host.analysis.trace import Record
from host.base.errors import InputError
from host.scenarios.scenario import MAX_DURATION_S


def _median(values: list[float]) -> float:
    return statistics.median(values)


def experiment_window(records: list[Record]) -> tuple[float, int | None]:
    """Time of tick 0 and the number of ticks (None if the trace does not say).

    With EXPERIMENT frames: their tick numbers give the grid (the median of
    ``t - k * 10 ms``), and tick 0 is anchored on the plant's samples (the
    median of PLANT_FEEDBACK's offset from that grid), so every frame of a
    period lands in its tick when the nodes run at different phases (the
    host's frames a few ms before the sample, a timer-driven firmware's
    command a few ms after) and one late frame cannot move the grid.
    Without them (a trace from before they existed, or a foreign one): the
    plant's samples alone, counted from the first frame.
    """
    if not records:
        raise InputError("the trace holds no frames")
    exp = codec(dbc.EXPERIMENT_ID)
    ticks = [
        (r.t_s, exp.decode_raw(r.data)["ExperimentTick"])
        for r in records
        if r.can_id == dbc.EXPERIMENT_ID and len(r.data) == exp.length
    ]
    fb = [r.t_s for r in records if r.can_id == dbc.PLANT_FEEDBACK_ID]
    if ticks:
        grid = _median([t - k * PERIOD_S for t, k in ticks])
        n = max(k for _, k in ticks) + 1
    else:
        t_min = min(r.t_s for r in records)
        grid = fb[0] - PERIOD_S * round((fb[0] - t_min) / PERIOD_S) if fb else t_min
        n = None
    if fb:
        offsets = [t - grid - round((t - grid) / PERIOD_S) * PERIOD_S for t in fb]
        grid += _median(offsets)
    return grid, n


def window(records: list[Record], t0: float, n: int | None) -> list[Record]:
    """The frames of ticks ``0 .. n-1`` (all from tick 0 on if ``n`` is None)."""
    hi = math.inf if n is None else n
    return [r for r in records if 0 <= round((r.t_s - t0) / PERIOD_S) < hi]


def check_timestamps(records: list[Record]) -> None:
    """ValueError (one line) unless every timestamp is finite and the frames span at most
    :data:`host.scenarios.scenario.MAX_DURATION_S`: the series hold one sample per tick of the span."""

    t_min = t_max = None
    for i, r in enumerate(records):
        if not math.isfinite(r.t_s):
            raise InputError(f"frame {i} of the trace has timestamp {r.t_s}: not a time")
        if t_min is None or r.t_s < t_min:
            t_min = r.t_s
        if t_max is None or r.t_s > t_max:
            t_max = r.t_s
    if t_min is not None and t_max is not None and t_max - t_min > MAX_DURATION_S + 1.0:
        raise InputError(
            f"the trace's timestamps span {t_max - t_min:.6g} s ({t_min:.6g} to {t_max:.6g}); "
            f"at most {MAX_DURATION_S:g} s of frames are analysed"
        )


def _window(grid: list[Record], t0: float | None, n: int | None) -> tuple[float, int]:
    """``(t0, n)``: from :func:`experiment_window` unless given, ``n`` at least 1."""
    if t0 is None:
        t0, found = experiment_window(grid)
        n = found if n is None else n
    if n is None:
        n = max(round((r.t_s - t0) / PERIOD_S) for r in grid) + 1
    return t0, max(n, 1)


def _unpackers() -> tuple[dict, tuple]:
    """The periodic frames' codecs, and the signal unpackers of SETPOINT, PLANT_FEEDBACK,
    VALVE_COMMAND, CONTROLLER_STATUS and EXPERIMENT (in that order) :func:`decode` uses."""
    codecs = {i: codec(i) for i in dbc.PERIODIC_IDS}
    return codecs, (
        codecs[dbc.SETPOINT_ID].unpacker(
            ("PositionSetpoint", "Enable", "ControllerSelect", "TrialStart")
        ),
        codecs[dbc.PLANT_FEEDBACK_ID].unpacker(
            ("RodPosition", "ValveTimeout", "ExperimentMismatch")
        ),
        codecs[dbc.VALVE_COMMAND_ID].unpacker(("ValveVoltage",)),
        codecs[dbc.CONTROLLER_STATUS_ID].unpacker(
            ("TrackingError", "NodeState", "FaultFlags", "RejectedFrames")
        ),
        codecs[dbc.EXPERIMENT_ID].unpacker(("PayloadMass",)),
    )


def decode(records: list[Record], *, t0: float | None = None, n: int | None = None) -> Series:
    """Per-tick series from the frames; ticks indexed by ``round((t - t0) / 10 ms)``.

    ``t0`` and ``n`` come from :func:`experiment_window` unless given;
    frames outside ticks ``0 .. n-1`` are not decoded, nor are frames whose
    E2E CRC does not check (``Series.corrupt``; a receiving node would refuse
    them too).
    """
    if not records:
        raise InputError("the trace holds no frames")
    check_timestamps(records)
    given = records
    records, corrupt = _checked(records)
    grid = records or given  # every frame corrupt: the ticks are still the frames' ticks
    t0, n = _window(grid, t0, n)
    codecs, (setpoint, feedback, volts, status, experiment) = _unpackers()
    sp, pos, valve, err, state, flags, payload, enable, rejected, vtimeout, mismatch = (
        [math.nan] * n for _ in range(11)
    )
    present = {i: [False] * n for i in dbc.PERIODIC_IDS}
    listener = ExperimentListener(keep=None)
    controller: int | None = None
    trial_starts: list[int] = []
    for rec in records:
        k = round((rec.t_s - t0) / PERIOD_S)
        if not 0 <= k < n:
            continue
        if rec.can_id == dbc.EXPERIMENT_INFO_ID:
            listener.take(rec.can_id, rec.data)
            continue
        c = codecs.get(rec.can_id)
        if c is None or len(rec.data) != c.length:
            continue
        present[rec.can_id][k] = True
        data = rec.data
        if rec.can_id == dbc.SETPOINT_ID:
            r, en, select, trial_start = setpoint(data)
            sp[k] = float(r)
            enable[k] = float(en)
            if controller is None and en:
                controller = int(select)
            if trial_start:
                trial_starts.append(k)
        elif rec.can_id == dbc.PLANT_FEEDBACK_ID:
            y, timeout, mism = feedback(data)
            pos[k] = float(y)
            vtimeout[k] = float(timeout)
            mismatch[k] = float(mism)
        elif rec.can_id == dbc.VALVE_COMMAND_ID:
            valve[k] = float(volts(data)[0])
        elif rec.can_id == dbc.CONTROLLER_STATUS_ID:
            e, st, fl, rej = status(data)
            err[k] = float(e)
            state[k] = float(st)
            flags[k] = float(fl)
            rejected[k] = float(rej)
        elif rec.can_id == dbc.EXPERIMENT_ID:
            payload[k] = float(experiment(data)[0])
    return Series(
        [round(k * PERIOD_S, 9) for k in range(n)],
        sp,
        pos,
        valve,
        err,
        state,
        flags,
        trial_starts,
        controller,
        t0=t0,
        payload_kg=payload,
        enable=enable,
        rejected_frames=rejected,
        valve_timeout=vtimeout,
        experiment_mismatch=mismatch,
        present=present,
        experiment=listener,
        lost=lost_by_id(records),
        corrupt=corrupt,
        malformed=_malformed(records),
    )


def _malformed(records: list[Record]) -> dict[int, list[tuple[float, int]]]:
    """(time, length) per periodic id of the frames whose length is not the DBC's."""
    lengths = {i: dbc.frame_length(i) for i in dbc.PERIODIC_IDS}
    out: dict[int, list[tuple[float, int]]] = {}
    for rec in records:
        length = lengths.get(rec.can_id)
        if length is not None and len(rec.data) != length:
            out.setdefault(rec.can_id, []).append((rec.t_s, len(rec.data)))
    return out


def _checked(records: list[Record]) -> tuple[list[Record], dict[int, list[float]]]:
    """The records without the periodic frames whose E2E CRC fails, and those frames' times."""
    lengths = {i: dbc.frame_length(i) for i in dbc.PERIODIC_IDS}
    per_id: dict[int, list[int]] = {i: [] for i in dbc.PERIODIC_IDS}
    for index, rec in enumerate(records):
        length = lengths.get(rec.can_id)
        if length is not None and len(rec.data) == length:
            per_id[rec.can_id].append(index)
    bad: list[int] = []
    for frame_id, indices in per_id.items():
        ok = e2e.check_many(dbc.e2e_data_id(frame_id), [records[i].data for i in indices])
        bad += [indices[j] for j in np.flatnonzero(~ok)]
    if not bad:
        return records, {}
    corrupt: dict[int, list[float]] = {}
    for i in sorted(bad):
        corrupt.setdefault(records[i].can_id, []).append(records[i].t_s)
    dropped = set(bad)
    return [r for i, r in enumerate(records) if i not in dropped], corrupt


def lost_by_id(records: list[Record]) -> dict[int, list[tuple[float, int]]]:
    """Per periodic frame id, (time, frames missing just before it) of every gap.

    From the E2E alive counters of the frames of the DBC's length (a malformed frame's
    byte 1 is no counter), with the timestamps resolving 16-frame wraps:
    between two frames of an id, ``(counter - previous - 1) mod 16`` were lost,
    plus the multiple of 16 that brings the count nearest the periods the time
    gap spans.  Each id's frames are taken as arrays (numpy rounds half to
    even, as ``round`` does, so the counts are those of the frame-by-frame rule).
    """
    per_id: dict[int, tuple[list[int], list[float], list[int]]] = {
        i: ([], [], []) for i in dbc.PERIODIC_IDS
    }
    lengths = {i: dbc.frame_length(i) for i in dbc.PERIODIC_IDS}
    for index, rec in enumerate(records):
        lists = per_id.get(rec.can_id)
        if lists is not None and len(rec.data) == lengths[rec.can_id]:
            lists[0].append(index)
            lists[1].append(rec.t_s)
            lists[2].append(rec.data[1] & 0x0F)
    found: list[tuple[int, int, list[tuple[float, int]]]] = []
    for can_id, (indices, ts, cs) in per_id.items():
        if len(ts) < 2:
            continue
        t = np.asarray(ts, dtype=np.float64)
        c = np.asarray(cs, dtype=np.int64)
        gap_c = (c[1:] - c[:-1] - 1) % 16  # lost frames, modulo 16
        by_time = np.maximum(np.round((t[1:] - t[:-1]) / PERIOD_S) - 1, 0)
        # the count congruent to the counter gap that is nearest the time gap
        wraps = np.maximum(np.round((by_time - gap_c) / 16), 0)
        lost = gap_c + 16 * wraps.astype(np.int64)
        (at,) = np.nonzero(lost)
        if at.size:
            first = indices[1 + int(at[0])]  # the record that showed this id's first gap
            pairs = zip(t[1:][at].tolist(), lost[at].tolist(), strict=True)
            found.append((first, can_id, list(pairs)))
    # ids in the order their first gaps appear in the records (as frame by frame)
    return {can_id: gaps for _, can_id, gaps in sorted(found)}
