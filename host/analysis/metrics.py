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
  whose E2E CRC fails is not decoded and counts as lost, and a frame of a
  cyclic id whose length is not the DBC's (a malformed one, as a fault layer
  injects) is neither decoded nor counted: its byte 1 is no alive counter.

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

import numpy as np

import dbc
from dbc import PERIOD_S, e2e
from dbc.codec import codec
from dbc.enums import controller_name
from dbc.experiment import ExperimentListener
from host.analysis.frames import Frames, FrameTable, as_table
from host.analysis.metrics_types import Metrics, StepMetrics, TrialMetrics
from host.analysis.trace import Record
from host.base.errors import InputError
from host.scenarios.scenario import MAX_DURATION_S, STEP_MIN_M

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
    (their ticks have no sample) and count as lost.  ``malformed``: per periodic
    frame id, (time, length) of the frames whose length is not the DBC's.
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
    malformed: dict[int, list[tuple[float, int]]] = field(default_factory=dict)


def _median(values: list[float]) -> float:
    return statistics.median(values)


def experiment_window(records: Frames) -> tuple[float, int | None]:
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
    tab = as_table(records)
    if not len(tab):
        raise InputError("the trace holds no frames")
    exp = codec(dbc.EXPERIMENT_ID)
    is_exp = (tab.can_id == dbc.EXPERIMENT_ID) & (tab.length == exp.length)
    (tick_col,) = exp.column_unpacker(("ExperimentTick",))(tab.words()[is_exp])
    ticks = list(zip(tab.t_s[is_exp].tolist(), tick_col.tolist(), strict=True))
    fb = tab.t_s[tab.can_id == dbc.PLANT_FEEDBACK_ID].tolist()
    if ticks:
        grid = _median([t - k * PERIOD_S for t, k in ticks])
        n = max(k for _, k in ticks) + 1
    else:
        t_min = float(tab.t_s.min())
        grid = fb[0] - PERIOD_S * round((fb[0] - t_min) / PERIOD_S) if fb else t_min
        n = None
    if fb:
        offsets = [t - grid - round((t - grid) / PERIOD_S) * PERIOD_S for t in fb]
        grid += _median(offsets)
    return grid, n


def declared_ticks(records: Frames) -> int | None:
    """The experiment's length in periods as its EXPERIMENT_INFO frames announce it (None: the
    trace does not say, a trace from before the item existed or without INFO frames)."""
    tab = as_table(records)
    listener = ExperimentListener(keep=0)
    for i in np.flatnonzero(tab.can_id == dbc.EXPERIMENT_INFO_ID).tolist():
        listener.take(dbc.EXPERIMENT_INFO_ID, tab.payload(i))
        if listener.duration_ticks is not None:
            return listener.duration_ticks
    return None


def covered_ticks(records: Frames, t0: float, n: int | None) -> int:
    """Ticks from 0 up to the last one of ``0 .. n-1`` that holds any frame, that one included."""
    tab = as_table(records)
    k = _ticks(tab, t0)
    inside = k >= 0 if n is None else (k >= 0) & (k < n)
    return int(k[inside].max()) + 1 if inside.any() else 0


def experiment_name(records: Frames) -> str | None:
    """The scenario's name as the trace's EXPERIMENT_INFO frames carry it (None: no name)."""
    tab = as_table(records)
    listener = ExperimentListener(keep=None)
    for i in np.flatnonzero(tab.can_id == dbc.EXPERIMENT_INFO_ID).tolist():
        listener.take(dbc.EXPERIMENT_INFO_ID, tab.payload(i))
        if listener.name is not None:
            return listener.name
    return None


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


def _ticks(tab: FrameTable, t0: float) -> np.ndarray:
    """Each frame's tick, ``round((t - t0) / 10 ms)`` (numpy rounds half to even, as round)."""
    return np.round((tab.t_s - t0) / PERIOD_S)


def window(records: Frames, t0: float, n: int | None) -> FrameTable:
    """The frames of ticks ``0 .. n-1`` (all from tick 0 on if ``n`` is None)."""
    tab = as_table(records)
    k = _ticks(tab, t0)
    keep = k >= 0 if n is None else (k >= 0) & (k < n)
    return tab.take(keep)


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


def check_timestamps(records: Frames) -> None:
    """ValueError (one line) unless every timestamp is finite and the frames span at most
    :data:`host.scenarios.scenario.MAX_DURATION_S`: the series hold one sample per tick of
    the span."""

    t = as_table(records).t_s
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        i = int(bad[0])
        raise InputError(f"frame {i} of the trace has timestamp {float(t[i])}: not a time")
    if t.size and float(t.max()) - float(t.min()) > MAX_DURATION_S + 1.0:
        t_min, t_max = float(t.min()), float(t.max())
        raise InputError(
            f"the trace's timestamps span {t_max - t_min:.6g} s ({t_min:.6g} to {t_max:.6g}); "
            f"at most {MAX_DURATION_S:g} s of frames are analysed"
        )


_DECODED = {
    dbc.SETPOINT_ID: ("PositionSetpoint", "Enable", "ControllerSelect", "TrialStart"),
    dbc.PLANT_FEEDBACK_ID: ("RodPosition", "ValveTimeout", "ExperimentMismatch"),
    dbc.VALVE_COMMAND_ID: ("ValveVoltage",),
    dbc.CONTROLLER_STATUS_ID: ("TrackingError", "NodeState", "FaultFlags", "RejectedFrames"),
    dbc.EXPERIMENT_ID: ("PayloadMass",),
}
"""The signals each periodic frame gives the series, in the order :func:`decode` reads them."""


def decode(records: Frames, *, t0: float | None = None, n: int | None = None) -> Series:
    """Per-tick series from the frames; ticks indexed by ``round((t - t0) / 10 ms)``.

    ``t0`` and ``n`` come from :func:`experiment_window` unless given;
    frames outside ticks ``0 .. n-1`` are not decoded, nor are frames whose
    E2E CRC does not check (``Series.corrupt``; a receiving node would refuse
    them too).  Where a tick has two frames of an id, the later one's values
    stand.  Decoded frame by frame in the order recorded, as arrays.
    """
    tab = as_table(records)
    if not len(tab):
        raise InputError("the trace holds no frames")
    check_timestamps(tab)
    given = tab
    tab, corrupt = _checked(tab)
    grid = tab if len(tab) else given  # every frame corrupt: the ticks are still the frames'
    if t0 is None:
        t0, found = experiment_window(grid)
        n = found if n is None else n
    k_all = _ticks(tab, t0)
    if n is None:
        n = int(_ticks(grid, t0).max()) + 1
    n = max(n, 1)
    inside = (k_all >= 0) & (k_all < n)
    k_int = np.where(inside, k_all, 0).astype(np.int64)
    words = tab.words()
    listener = ExperimentListener(keep=None)
    for i in np.flatnonzero(inside & (tab.can_id == dbc.EXPERIMENT_INFO_ID)).tolist():
        listener.take(dbc.EXPERIMENT_INFO_ID, tab.payload(i))
    cols: dict[int, tuple[np.ndarray, tuple[np.ndarray, ...]]] = {}
    present = {}
    for frame_id in dbc.PERIODIC_IDS:
        c = codec(frame_id)
        idx = np.flatnonzero(inside & (tab.can_id == frame_id) & (tab.length == c.length))
        ks = k_int[idx]
        here = np.zeros(n, bool)
        here[ks] = True
        present[frame_id] = here.tolist()
        names = _DECODED.get(frame_id)
        if names is not None:
            cols[frame_id] = (ks, c.column_unpacker(names)(words[idx]))
    series = {fid: [_per_tick(ks, col, n) for col in values] for fid, (ks, values) in cols.items()}
    sp_ks, (_, en_col, select_col, trial_col) = cols[dbc.SETPOINT_ID]
    enabled = np.flatnonzero(en_col)
    controller = int(select_col[enabled[0]]) if enabled.size else None
    trial_starts = sp_ks[trial_col != 0].tolist()
    sp, enable, _, _ = series[dbc.SETPOINT_ID]
    pos, vtimeout, mismatch = series[dbc.PLANT_FEEDBACK_ID]
    (valve,) = series[dbc.VALVE_COMMAND_ID]
    err, state, flags, rejected = series[dbc.CONTROLLER_STATUS_ID]
    (payload,) = series[dbc.EXPERIMENT_ID]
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
        lost=lost_by_id(tab),
        corrupt=corrupt,
        malformed=_malformed(given),
    )


def _malformed(tab: FrameTable) -> dict[int, list[tuple[float, int]]]:
    """(time, length) per periodic id of the frames whose length is not the DBC's, in the
    order recorded."""
    bad = np.zeros(len(tab), bool)
    for frame_id in dbc.PERIODIC_IDS:
        bad |= (tab.can_id == frame_id) & (tab.length != dbc.frame_length(frame_id))
    out: dict[int, list[tuple[float, int]]] = {}
    for i in np.flatnonzero(bad).tolist():
        out.setdefault(int(tab.can_id[i]), []).append((float(tab.t_s[i]), int(tab.length[i])))
    return out


def _per_tick(ks: np.ndarray, values: np.ndarray, n: int) -> list[float]:
    """One float per tick, NaN where no frame; of two frames in a tick, the later one's."""
    out = np.full(n, math.nan)
    if ks.size:
        last = ks.size - 1 - np.unique(ks[::-1], return_index=True)[1]
        out[ks[last]] = values[last]
    values_list: list[float] = out.tolist()
    return values_list


def _checked(tab: FrameTable) -> tuple[FrameTable, dict[int, list[float]]]:
    """The frames without the periodic ones whose E2E CRC fails, and those frames' times."""
    ok = np.ones(len(tab), bool)
    for frame_id in dbc.PERIODIC_IDS:
        length = dbc.frame_length(frame_id)
        idx = np.flatnonzero((tab.can_id == frame_id) & (tab.length == length))
        if idx.size:
            good = e2e.check_rows(dbc.e2e_data_id(frame_id), tab.data[idx, :length])
            ok[idx[~good]] = False
    if ok.all():
        return tab, {}
    corrupt: dict[int, list[float]] = {}
    for i in np.flatnonzero(~ok).tolist():
        corrupt.setdefault(int(tab.can_id[i]), []).append(float(tab.t_s[i]))
    return tab.take(ok), corrupt


def lost_by_id(records: Frames) -> dict[int, list[tuple[float, int]]]:
    """Per periodic frame id, (time, frames missing just before it) of every gap.

    From the E2E alive counters of the frames of the DBC's length (a malformed frame's
    byte 1 is no counter), with the timestamps resolving 16-frame wraps:
    between two frames of an id, ``(counter - previous - 1) mod 16`` were lost,
    plus the multiple of 16 that brings the count nearest the periods the time
    gap spans.  Each id's frames are taken as arrays (numpy rounds half to
    even, as ``round`` does, so the counts are those of the frame-by-frame rule).
    """
    tab = as_table(records)
    found: list[tuple[int, int, list[tuple[float, int]]]] = []
    for can_id in dbc.PERIODIC_IDS:
        indices = np.flatnonzero((tab.can_id == can_id) & (tab.length == dbc.frame_length(can_id)))
        if indices.size < 2:
            continue
        t = tab.t_s[indices]
        c = (tab.data[indices, 1] & 0x0F).astype(np.int64)
        gap_c = (c[1:] - c[:-1] - 1) % 16  # lost frames, modulo 16
        by_time = np.maximum(np.round((t[1:] - t[:-1]) / PERIOD_S) - 1, 0)
        # the count congruent to the counter gap that is nearest the time gap
        wraps = np.maximum(np.round((by_time - gap_c) / 16), 0)
        lost = gap_c + 16 * wraps.astype(np.int64)
        (at,) = np.nonzero(lost)
        if at.size:
            first = int(indices[1 + int(at[0])])  # the frame that showed this id's first gap
            pairs = zip(t[1:][at].tolist(), lost[at].tolist(), strict=True)
            found.append((first, can_id, list(pairs)))
    # ids in the order their first gaps appear in the frames (as frame by frame)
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


def _settle_tick(window: list[tuple[int, float]], start: int, r1: float, band: float) -> int | None:
    """Tick after the last sample outside ``r1 +- band``; None if the step ends outside."""
    if not window or abs(window[-1][1] - r1) > band:
        return None
    outside = [k for k, v in window if abs(v - r1) > band]
    return outside[-1] + 1 if outside else start


def _held(settled: int | None, start: int, end: int) -> bool:
    """Settled at tick ``settled`` and held for :data:`DWELL_S` (half a shorter step) to its end."""
    dwell_needed = min(DWELL_S, 0.5 * (end - start) * PERIOD_S)
    return settled is not None and (end - settled) * PERIOD_S >= dwell_needed - 1e-9


@dataclass(frozen=True)
class StepSettling:
    """One setpoint step judged at a band's width (:func:`settling`)."""

    t_s: float
    from_m: float
    to_m: float
    end_s: float
    settled_s: float | None
    """Seconds after the step at which the position entered the band for good; None: never."""
    held: bool
    """Settled and held for :data:`DWELL_S` (half the step if shorter) to the step's end."""


def settling(s: Series, band_m: float) -> list[StepSettling]:
    """Every setpoint step of ``s`` judged by the ``within_2mm`` rule at ``band_m`` (m).

    At ``band_m`` = :data:`BAND_2MM_M` each ``held`` is its step's ``within_2mm``.
    """
    out = []
    for start, end, r0, r1 in _steps(s.setpoint_m):
        window = [
            (k, s.position_m[k]) for k in range(start, end) if not math.isnan(s.position_m[k])
        ]
        k = _settle_tick(window, start, r1, band_m)
        out.append(
            StepSettling(
                round(start * PERIOD_S, 6),
                round(r0, 6),
                round(r1, 6),
                round(end * PERIOD_S, 6),
                None if k is None else round((k - start) * PERIOD_S, 6),
                _held(k, start, end),
            )
        )
    return out


def _step_metrics(y: list[float], start: int, end: int, r0: float, r1: float) -> StepMetrics:
    d = r1 - r0
    sgn = 1.0 if d > 0 else -1.0
    window = [(k, y[k]) for k in range(start, end) if not math.isnan(y[k])]
    t10 = next((k for k, v in window if sgn * (v - r0) >= 0.1 * abs(d)), None)
    t90 = next((k for k, v in window if sgn * (v - r0) >= 0.9 * abs(d)), None)
    rise = (t90 - t10) * PERIOD_S if t10 is not None and t90 is not None else None
    peak = max((sgn * (v - r1) for _, v in window), default=0.0)
    overshoot = max(peak, 0.0) / abs(d) * 100.0

    k2pct = _settle_tick(window, start, r1, 0.02 * abs(d))
    k2mm = _settle_tick(window, start, r1, BAND_2MM_M)
    within = _held(k2mm, start, end)
    half = start + (end - start) // 2
    second_half = [abs(r1 - v) for k, v in window if k >= half]
    return {
        "t_s": round(start * PERIOD_S, 6),
        "from_m": round(r0, 6),
        "to_m": round(r1, 6),
        "rise_time_s": _r(rise),
        "overshoot_pct": round(overshoot, 3),
        "settling_time_s": _r((k2pct - start) * PERIOD_S) if k2pct is not None else None,
        "settled_2mm_s": _r((k2mm - start) * PERIOD_S) if k2mm is not None else None,
        "within_2mm": within,
        "max_abs_error_second_half_m": _r(max(second_half), 7) if second_half else None,
    }


def _trials(s: Series) -> list[TrialMetrics]:
    """ISE, RMS and largest error of each trial marked by SETPOINT.TrialStart."""
    if len(s.trial_starts) < 2:
        return []
    bounds = [*s.trial_starts, len(s.t_s)]
    out: list[TrialMetrics] = []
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
                "max_abs_error_m": round(max(abs(x) for x in e), 7),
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


def compute(records: Frames, series: Series | None = None) -> Metrics:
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
    first = steps[0] if steps else None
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
        "rise_time_s": first["rise_time_s"] if first else None,
        "overshoot_pct": first["overshoot_pct"] if first else None,
        "settling_time_s": first["settling_time_s"] if first else None,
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
