"""Run metrics, computed from the CAN trace alone.

``pneubench run`` and ``pneubench report`` both call :func:`compute` on the
frames of the run, so the two agree by construction.  Definitions (also in
docs/results.md):

- The signals are sampled per 100 Hz tick ``k`` (``t_k = k * 10 ms``):
  setpoint ``r_k`` from SETPOINT, position ``y_k`` from PLANT_FEEDBACK,
  valve voltage ``u_k`` from VALVE_COMMAND; error ``e_k = r_k - y_k``.
- A *step* is a setpoint jump of at least :data:`STEP_MIN_M` between two
  ticks; it lasts until the setpoint next changes (or the run ends).  For a
  step from ``r0`` to ``r1`` (``d = r1 - r0``):
  - rise time: from the first sample past ``r0 + 0.1 d`` to the first
    sample past ``r0 + 0.9 d`` (10-90 %);
  - overshoot: the largest excursion beyond ``r1`` in the direction of the
    step, in % of ``|d|``;
  - settling time: from the step to the last exit from the band
    ``r1 +- 2 % |d|`` (the end of the last sample outside it); none if the
    step ends outside the band;
  - settled within +-2 mm: the position enters ``r1 +- 2 mm`` and stays
    there for the rest of the step, for at least :data:`DWELL_S` (or half
    the step if it is shorter).
- ``ise_m2s``: the integral of the sampled squared error over the whole
  run, ``sum(e_k^2) * 10 ms`` (the paper's "Error" of Tables 2 and 3).
- ``max_abs_error_m``: the largest ``|e_k|`` over the second half of every
  step, settled or not (a step that never settles shows its full error).
- ``tracking_within_2mm``: every step settled within +-2 mm as above.  (The
  run's ``within_2mm`` also needs the control uninterrupted: no SAFE entry,
  no FAULT, no silent node; :mod:`host.analysis.events` decides that.)
- A run without steps (a hold, ramps, sines) is judged on the whole run:
  ``tracking_within_2mm`` means ``|e_k| <= 2 mm`` at every tick and
  ``max_abs_error_m`` is the largest ``|e_k|``.
- ``trials``: where SETPOINT.TrialStart marks trials of a repetitive
  reference, the ISE, RMS error (over the trial's samples) and largest error
  of each trial (the learning curve).
- ``valve_at_limit_s``: time the valve command sat at the DBC's limit (+-12 V,
  within 0.5 mV): how long the controller was saturated.
- ``frames_lost``: per cyclic message, gaps in the E2E alive counter between
  consecutive frames, with the timestamps resolving 16-frame wraps; a frame
  whose E2E CRC fails is not decoded and counts as lost.

The experiment's ticks: when the host's EXPERIMENT frames are in the trace
(every run since they exist), tick ``k`` is the period of EXPERIMENT tick
``k``; frames before tick 0 (a live bench's pre-roll) and after the last
tick are not the experiment's and are left out (:func:`experiment_window`).
Times are seconds from tick 0.
"""

from __future__ import annotations

import itertools
import math
import statistics
from dataclasses import dataclass, field
from typing import Any

import numpy as np

import dbc
from dbc import PERIOD_S, e2e
from dbc.codec import codec
from dbc.enums import controller_name
from dbc.experiment import ExperimentListener
from host.analysis.trace import Record
from host.errors import InputError
from host.scenario import MAX_DURATION_S

__all__ = [
    "BAND_2MM_M",
    "DWELL_S",
    "PERIOD_S",
    "STEP_MIN_M",
    "Series",
    "compute",
    "decode",
    "experiment_window",
    "lost_by_id",
    "tick_origin",
    "window",
]

STEP_MIN_M = 0.005
BAND_2MM_M = 0.002
DWELL_S = 1.0


@dataclass
class Series:
    """Per-tick signals decoded from a trace (NaN where a tick had no frame).

    ``t_s`` is seconds from tick 0; ``t0`` the trace's own time of tick 0.
    ``present`` holds, per periodic frame id, whether tick k had that frame.
    ``experiment`` is what the EXPERIMENT_INFO frames said (or an empty listener).
    ``lost`` is :func:`lost_by_id` of the decoded frames (counted once, for the
    metrics and the events both).  ``corrupt`` holds, per periodic frame id,
    the times of the frames whose E2E CRC did not check: they are not decoded
    (their ticks have no sample) and count as lost.
    """

    t_s: list[float]
    setpoint_m: list[float]
    position_m: list[float]
    valve_v: list[float]
    tracking_error_m: list[float]
    state: list[float]
    fault_flags: list[float]
    trial_starts: list[int]
    controller: int | None
    t0: float = 0.0
    payload_kg: list[float] = field(default_factory=list)
    enable: list[float] = field(default_factory=list)
    rejected_frames: list[float] = field(default_factory=list)
    valve_timeout: list[float] = field(default_factory=list)
    experiment_mismatch: list[float] = field(default_factory=list)
    present: dict[int, list[bool]] = field(default_factory=dict)
    experiment: ExperimentListener = field(default_factory=lambda: ExperimentListener(keep=None))
    lost: dict[int, list[tuple[float, int]]] = field(default_factory=dict)
    corrupt: dict[int, list[float]] = field(default_factory=dict)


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


def experiment_period_s(records: list[Record]) -> float | None:
    """The trace's period as its EXPERIMENT frames show it: the median time per tick between
    consecutive ones (s); None with fewer than two.

    10 ms for a lock-step or real-time trace; ``F`` times that for a run on a
    slowed clock (``run --processes --time-scale F``).
    """
    exp = codec(dbc.EXPERIMENT_ID)
    ticks = [
        (r.t_s, exp.decode_raw(r.data)["ExperimentTick"])
        for r in records
        if r.can_id == dbc.EXPERIMENT_ID and len(r.data) == exp.length
    ]
    steps = [(t1 - t0) / (k1 - k0) for (t0, k0), (t1, k1) in itertools.pairwise(ticks) if k1 > k0]
    return _median(steps) if steps else None


def rescaled(records: list[Record], time_scale: float) -> list[Record]:
    """The frames of a run on a clock ``time_scale`` times slower, in scenario time: every
    span from the first frame divided by ``time_scale`` (1: the records themselves)."""
    if time_scale == 1.0 or not records:
        return records
    t0 = records[0].t_s
    return [Record(t0 + (r.t_s - t0) / time_scale, r.can_id, r.data) for r in records]


def window(records: list[Record], t0: float, n: int | None) -> list[Record]:
    """The frames of ticks ``0 .. n-1`` (all from tick 0 on if ``n`` is None)."""
    hi = math.inf if n is None else n
    return [r for r in records if 0 <= round((r.t_s - t0) / PERIOD_S) < hi]


def clock_of(records: list[Record]) -> str:
    """``lockstep`` if every plant sample sits on the 10 ms grid to 1 us, else ``realtime``."""
    fb = [r.t_s for r in records if r.can_id == dbc.PLANT_FEEDBACK_ID]
    if not fb:
        return "realtime"
    t0 = fb[0]
    on_grid = all(abs((t - t0) - round((t - t0) / PERIOD_S) * PERIOD_S) < 1e-6 for t in fb)
    return "lockstep" if on_grid else "realtime"


def tick_origin(records: list[Record]) -> float:
    """Time of tick 0 (see :func:`experiment_window`)."""
    return experiment_window(records)[0]


def check_timestamps(records: list[Record]) -> None:
    """ValueError (one line) unless every timestamp is finite and the frames span at most
    :data:`host.scenario.MAX_DURATION_S`: the series hold one sample per tick of the span."""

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
    records, corrupt = _checked(records)
    if t0 is None:
        t0, found = experiment_window(records)
        n = found if n is None else n
    if n is None:
        n = max(round((r.t_s - t0) / PERIOD_S) for r in records) + 1
    n = max(n, 1)
    codecs = {i: codec(i) for i in dbc.PERIODIC_IDS}
    setpoint = codecs[dbc.SETPOINT_ID].unpacker(
        ("PositionSetpoint", "Enable", "ControllerSelect", "TrialStart")
    )
    feedback = codecs[dbc.PLANT_FEEDBACK_ID].unpacker(
        ("RodPosition", "ValveTimeout", "ExperimentMismatch")
    )
    volts = codecs[dbc.VALVE_COMMAND_ID].unpacker(("ValveVoltage",))
    status = codecs[dbc.CONTROLLER_STATUS_ID].unpacker(
        ("TrackingError", "NodeState", "FaultFlags", "RejectedFrames")
    )
    experiment = codecs[dbc.EXPERIMENT_ID].unpacker(("PayloadMass",))
    nan = math.nan
    sp, pos, valve, err, state, flags, payload, enable, rejected, vtimeout, mismatch = (
        [nan] * n for _ in range(11)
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
    )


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

    From the E2E alive counters, with the timestamps resolving 16-frame wraps:
    between two frames of an id, ``(counter - previous - 1) mod 16`` were lost,
    plus the multiple of 16 that brings the count nearest the periods the time
    gap spans.  Each id's frames are taken as arrays (numpy rounds half to
    even, as ``round`` does, so the counts are those of the frame-by-frame rule).
    """
    per_id: dict[int, tuple[list[int], list[float], list[int]]] = {
        i: ([], [], []) for i in dbc.PERIODIC_IDS
    }
    for index, rec in enumerate(records):
        lists = per_id.get(rec.can_id)
        if lists is not None and len(rec.data) >= 2:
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


def _total(lost: dict[int, list[tuple[float, int]]]) -> int:
    return sum(n for gaps in lost.values() for _, n in gaps)


def _steps(sp: list[float]) -> list[tuple[int, int, float, float]]:
    """(start tick, end tick exclusive, from, to) of each setpoint step."""
    changes = [
        k
        for k in range(1, len(sp))
        if not (math.isnan(sp[k]) or math.isnan(sp[k - 1])) and sp[k] != sp[k - 1]
    ]
    steps = []
    for i, k in enumerate(changes):
        if abs(sp[k] - sp[k - 1]) < STEP_MIN_M:
            continue
        end = changes[i + 1] if i + 1 < len(changes) else len(sp)
        steps.append((k, end, sp[k - 1], sp[k]))
    return steps


def _step_metrics(y: list[float], start: int, end: int, r0: float, r1: float) -> dict[str, Any]:
    d = r1 - r0
    sgn = 1.0 if d > 0 else -1.0
    window = [(k, y[k]) for k in range(start, end) if not math.isnan(y[k])]
    t10 = next((k for k, v in window if sgn * (v - r0) >= 0.1 * abs(d)), None)
    t90 = next((k for k, v in window if sgn * (v - r0) >= 0.9 * abs(d)), None)
    rise = (t90 - t10) * PERIOD_S if t10 is not None and t90 is not None else None
    peak = max((sgn * (v - r1) for _, v in window), default=0.0)
    overshoot = max(peak, 0.0) / abs(d) * 100.0

    def settle(band: float) -> int | None:
        """Tick after the last sample outside the band; None if it ends outside."""
        if not window or abs(window[-1][1] - r1) > band:
            return None
        outside = [k for k, v in window if abs(v - r1) > band]
        return outside[-1] + 1 if outside else start

    k2pct = settle(0.02 * abs(d))
    k2mm = settle(BAND_2MM_M)
    dwell_needed = min(DWELL_S, 0.5 * (end - start) * PERIOD_S)
    within = k2mm is not None and (end - k2mm) * PERIOD_S >= dwell_needed - 1e-9
    half = start + (end - start) // 2
    second_half = [abs(r1 - v) for k, v in window if k >= half]
    return {
        "t_s": round(start * PERIOD_S, 6),
        "from_m": round(r0, 6),
        "to_m": round(r1, 6),
        "rise_time_s": _r(rise),
        "overshoot_pct": _r(overshoot, 3),
        "settling_time_s": _r((k2pct - start) * PERIOD_S) if k2pct is not None else None,
        "settled_2mm_s": _r((k2mm - start) * PERIOD_S) if k2mm is not None else None,
        "within_2mm": within,
        "max_abs_error_second_half_m": _r(max(second_half), 7) if second_half else None,
    }


def _trials(s: Series) -> list[dict[str, Any]]:
    """ISE, RMS and largest error of each trial marked by SETPOINT.TrialStart."""
    if len(s.trial_starts) < 2:
        return []
    bounds = [*s.trial_starts, len(s.t_s)]
    out = []
    for i, (a, b) in enumerate(zip(bounds, bounds[1:], strict=False)):
        e = [
            r - y
            for r, y in zip(s.setpoint_m[a:b], s.position_m[a:b], strict=True)
            if not (math.isnan(r) or math.isnan(y))
        ]
        if not e:
            continue
        out.append(
            {
                "trial": i,
                "t_s": round(a * PERIOD_S, 6),
                "ise_m2s": float(f"{sum(x * x for x in e) * PERIOD_S:.6g}"),
                "rms_error_m": float(f"{math.sqrt(sum(x * x for x in e) / len(e)):.6g}"),
                "max_abs_error_m": _r(max(abs(x) for x in e), 7),
            }
        )
    return out


def _controller(code: int | None) -> str | None:
    try:
        return controller_name(code) if code is not None else None
    except ValueError:  # a code the DBC does not name
        return None


def _r(x: float | None, nd: int = 4) -> float | None:
    return None if x is None else round(x, nd)


def compute(records: list[Record], series: Series | None = None) -> dict[str, Any]:
    """Every metric that the trace alone determines.

    ``series`` is ``decode(records)`` if the caller already has it (the
    plots need it too); it is decoded here otherwise.
    """
    s = decode(records) if series is None else series
    steps = [_step_metrics(s.position_m, *st) for st in _steps(s.setpoint_m)]
    ise = (
        sum(
            (r - y) ** 2
            for r, y in zip(s.setpoint_m, s.position_m, strict=True)
            if not (math.isnan(r) or math.isnan(y))
        )
        * PERIOD_S
    )
    first = steps[0] if steps else {}
    errors = [
        abs(r - y)
        for r, y in zip(s.setpoint_m, s.position_m, strict=True)
        if not (math.isnan(r) or math.isnan(y))
    ]
    if steps:
        halves = [
            st["max_abs_error_second_half_m"]
            for st in steps
            if st["max_abs_error_second_half_m"] is not None
        ]
        max_err = max(halves) if halves else None
        within = all(st["within_2mm"] for st in steps)
    else:
        max_err = _r(max(errors), 7) if errors else None
        within = bool(errors) and max(errors) <= BAND_2MM_M
    u_lim = codec(dbc.VALVE_COMMAND_ID).limits("ValveVoltage")[1] - 0.0005
    at_limit = sum(1 for u in s.valve_v if not math.isnan(u) and abs(u) >= u_lim) * PERIOD_S
    missing = {
        "setpoint": sum(math.isnan(v) for v in s.setpoint_m),
        "position": sum(math.isnan(v) for v in s.position_m),
        "valve": sum(math.isnan(v) for v in s.valve_v),
    }
    info = s.experiment
    return {
        "controller": _controller(s.controller),
        "experiment": (
            {"name": info.name, "hash": f"0x{info.hash:08X}" if info.hash is not None else None}
            if info.hash is not None or info.name is not None
            else None
        ),
        "sim_time_s": round(len(s.t_s) * PERIOD_S, 6),
        "rise_time_s": first.get("rise_time_s"),
        "overshoot_pct": first.get("overshoot_pct"),
        "settling_time_s": first.get("settling_time_s"),
        "ise_m2s": float(f"{ise:.6g}"),
        "max_abs_error_m": max_err,
        "tracking_within_2mm": within,
        "steps": steps,
        "trials": _trials(s),
        "valve_at_limit_s": round(at_limit, 6),
        "frames_logged": len(records),
        "frames_lost": _total(s.lost),
        "ticks_missing": missing,
    }
