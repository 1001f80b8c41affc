"""Run metrics, computed from the CAN trace alone.

``pneubench run`` and ``pneubench report`` both call :func:`compute` on the
frames of the run, so the two agree by construction.  Definitions (also in
the README):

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
- ``max_abs_error_m``: the largest ``|e_k|`` once each step has settled:
  over the second half of each step that settled (2 %), until the next
  change.  (Measured from the settling instant itself it would only repeat
  the band edge.)
- A run without steps (a hold, ramps, sines) is judged on the whole run:
  ``within_2mm`` means ``|e_k| <= 2 mm`` at every tick and
  ``max_abs_error_m`` is the largest ``|e_k|``.
- ``trials``: where SETPOINT.TrialStart marks trials of a repetitive
  reference, the ISE and largest error of each trial (the learning curve).
- ``frames_lost``: per cyclic message, gaps in the E2E alive counter between
  consecutive frames, with the timestamps resolving 16-frame wraps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import dbc
from dbc import PERIOD_S
from dbc.codec import codec
from dbc.enums import controller_name
from host.trace import Record

__all__ = [
    "BAND_2MM_M",
    "DWELL_S",
    "PERIOD_S",
    "STEP_MIN_M",
    "Series",
    "compute",
    "decode",
    "frames_lost",
    "tick_origin",
]

STEP_MIN_M = 0.005
BAND_2MM_M = 0.002
DWELL_S = 1.0


@dataclass
class Series:
    """Per-tick signals decoded from a trace (NaN where a tick had no frame)."""

    t_s: list[float]
    setpoint_m: list[float]
    position_m: list[float]
    valve_v: list[float]
    tracking_error_m: list[float]
    state: list[float]
    fault_flags: list[float]
    trial_starts: list[int]
    controller: int | None


def tick_origin(records: list[Record]) -> float:
    """Time of tick 0: the first PLANT_FEEDBACK, moved back by whole periods to the first frame.

    Anchoring on the plant's sample puts every frame of a period into its
    tick when the nodes run at different phases (a host's setpoint a few ms
    before the sample, a timer-driven firmware's command a few ms after).
    """
    t_min = min(r.t_s for r in records)
    anchor = next((r.t_s for r in records if r.can_id == dbc.PLANT_FEEDBACK_ID), t_min)
    return anchor - PERIOD_S * max(round((anchor - t_min) / PERIOD_S), 0)


def decode(records: list[Record], *, t0: float | None = None) -> Series:
    """Per-tick series from the frames; ticks indexed by ``round((t - t0) / 10 ms)``.

    ``t0`` is :func:`tick_origin` unless given.
    """
    codecs = {i: codec(i) for i in dbc.CONTROL_FRAME_IDS}
    setpoint = codecs[dbc.SETPOINT_ID].unpacker(
        ("PositionSetpoint", "Enable", "ControllerSelect", "TrialStart")
    )
    position = codecs[dbc.PLANT_FEEDBACK_ID].unpacker(("RodPosition",))
    volts = codecs[dbc.VALVE_COMMAND_ID].unpacker(("ValveVoltage",))
    status = codecs[dbc.CONTROLLER_STATUS_ID].unpacker(("TrackingError", "NodeState", "FaultFlags"))
    if not records:
        raise ValueError("the trace holds no frames")
    if t0 is None:
        t0 = tick_origin(records)
    n = max(round((r.t_s - t0) / PERIOD_S) for r in records) + 1
    nan = math.nan
    sp, pos, valve, err, state, flags = ([nan] * n for _ in range(6))
    controller: int | None = None
    trial_starts: list[int] = []
    for rec in records:
        c = codecs.get(rec.can_id)
        if c is None or len(rec.data) != c.length:
            continue
        k = round((rec.t_s - t0) / PERIOD_S)
        if k < 0:
            continue
        data = rec.data
        if rec.can_id == dbc.SETPOINT_ID:
            r, enable, select, trial_start = setpoint(data)
            sp[k] = float(r)
            if controller is None and enable:
                controller = int(select)
            if trial_start:
                trial_starts.append(k)
        elif rec.can_id == dbc.PLANT_FEEDBACK_ID:
            pos[k] = float(position(data)[0])
        elif rec.can_id == dbc.VALVE_COMMAND_ID:
            valve[k] = float(volts(data)[0])
        elif rec.can_id == dbc.CONTROLLER_STATUS_ID:
            e, st, fl = status(data)
            err[k] = float(e)
            state[k] = float(st)
            flags[k] = float(fl)
    return Series(
        [round(t0 + k * PERIOD_S, 9) for k in range(n)],
        sp,
        pos,
        valve,
        err,
        state,
        flags,
        trial_starts,
        controller,
    )


def frames_lost(records: list[Record]) -> int:
    """Frames missing from the cyclic messages, from E2E counters and timestamps."""
    lost = 0
    last: dict[int, tuple[float, int]] = {}
    for rec in records:
        if rec.can_id not in dbc.CONTROL_FRAME_IDS or len(rec.data) < 2:
            continue
        counter = rec.data[1] & 0x0F
        if rec.can_id in last:
            t_prev, c_prev = last[rec.can_id]
            gap_c = (counter - c_prev - 1) % 16  # lost frames, modulo 16
            by_time = max(round((rec.t_s - t_prev) / PERIOD_S) - 1, 0)
            # the count congruent to the counter gap that is nearest the time gap
            wraps = max(round((by_time - gap_c) / 16), 0)
            lost += gap_c + 16 * wraps
        last[rec.can_id] = (rec.t_s, counter)
    return lost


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
    after = [abs(r1 - v) for k, v in window if k2pct is not None and k >= max(half, k2pct)]
    return {
        "t_s": round(start * PERIOD_S, 6),
        "from_m": round(r0, 6),
        "to_m": round(r1, 6),
        "rise_time_s": _r(rise),
        "overshoot_pct": _r(overshoot, 3),
        "settling_time_s": _r((k2pct - start) * PERIOD_S) if k2pct is not None else None,
        "settled_2mm_s": _r((k2mm - start) * PERIOD_S) if k2mm is not None else None,
        "within_2mm": within,
        "max_abs_error_after_settling_m": _r(max(after), 7) if after else None,
    }


def _trials(s: Series) -> list[dict[str, Any]]:
    """ISE and largest error of each trial marked by SETPOINT.TrialStart."""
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
        settled = [
            st["max_abs_error_after_settling_m"]
            for st in steps
            if st["max_abs_error_after_settling_m"] is not None
        ]
        max_err = max(settled) if settled else None
        within = all(st["within_2mm"] for st in steps)
    else:
        max_err = _r(max(errors), 7) if errors else None
        within = bool(errors) and max(errors) <= BAND_2MM_M
    missing = {
        "setpoint": sum(math.isnan(v) for v in s.setpoint_m),
        "position": sum(math.isnan(v) for v in s.position_m),
        "valve": sum(math.isnan(v) for v in s.valve_v),
    }
    return {
        "controller": _controller(s.controller),
        "sim_time_s": round(len(s.t_s) * PERIOD_S, 6),
        "rise_time_s": first.get("rise_time_s"),
        "overshoot_pct": first.get("overshoot_pct"),
        "settling_time_s": first.get("settling_time_s"),
        "ise_m2s": float(f"{ise:.6g}"),
        "max_abs_error_m": max_err,
        "within_2mm": within,
        "steps": steps,
        "trials": _trials(s),
        "frames_logged": len(records),
        "frames_lost": frames_lost(records),
        "ticks_missing": missing,
    }
