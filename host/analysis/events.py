"""The run's events, and the verdict they allow: nothing that went wrong can be hidden.

An event is ``{"t_s", "node", "kind", "detail"}`` (seconds from tick 0).
:func:`from_trace` finds them in the trace alone (so ``report`` sees what
``run`` saw); :func:`from_runner` adds what only the runner knows (gain
pushes and the firmware's reason for a refusal, kills, the nodes' own
counters, an experiment mismatch, an interruption).

Kinds that make a run **not clean** (:data:`PROBLEMS`): a SAFE entry, a FAULT,
a refused or failed calibration change, a silent node, a firmware that does
not run when asked to, lost, late, rejected, corrupt or malformed frames, a
valve command timeout at the plant, an experiment mismatch, a kill, an
interrupted run, a truncated trace (it ends before the experiment's length as
the scenario or EXPERIMENT_INFO gives it, :func:`truncated`, or could not be
written to its end), a measurement that lost data (DTOs not decoded, samples
missing).  The rest are told, not judged: a SAFE exit, a re-arm (the host's
Enable low after SAFE), an applied gain change, the firmware on NVM defaults,
overruns, a frozen learning trial.

The silence rule: every node is due from tick 0 (the host's SETPOINT and
EXPERIMENT, the plant's PLANT_FEEDBACK, the firmware's VALVE_COMMAND and
CONTROLLER_STATUS are sent every period from the first), so a frame of
theirs missing for :data:`SILENT_TICKS` periods in a row is a silent node,
whether the gap is at the start (``detail``: when it was first heard, or
never), in the middle (when it came back) or at the end (a dead node).
EXPERIMENT is due only where the trace shows the experiment frames at all (or
the runner says the trace is its own): a trace from before they existed has
none.

The running rule: a firmware that reports INIT or READY for
:data:`NOT_RUNNING_TICKS` periods while the host's SETPOINT asks for RUN
(Enable = 1) is ``not_running`` (``detail``: its fault flags, e.g. a
setpoint timeout); and a plant whose PLANT_FEEDBACK says ValveTimeout from
tick 0 on for :data:`SILENT_TICKS` periods has had no usable command from the
start (``valve_timeout``), as one whose commands stop later has.

:func:`verdict`: ``clean`` (no problem event), ``within_2mm`` (the tracking
criterion and the control uninterrupted: no SAFE entry, no FAULT, no silent
node, no firmware that did not run), ``verdict`` ("pass" only if both) and one
line per problem kind.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Mapping, Sequence
from typing import Literal, TypedDict

import dbc
from dbc import PERIOD_S
from dbc.enums import FaultFlag, NodeState, fault_names
from host.analysis.metrics import Series
from host.analysis.metrics_types import (
    EventRecord,
    GainChangeRecord,
    KillRecord,
    MeasurementSummary,
)

SILENT_TICKS = 3
"""A node with no frame for this many periods in a row is silent (the firmware's own
feedback timeout is 3 periods, and so is the plant's valve command timeout)."""
NOT_RUNNING_TICKS = 10
"""Periods a firmware asked for RUN may report INIT or READY before it is ``not_running``:
READY turns into RUN at the first period with Enable = 1 and fresh frames (one or two
periods as a node process starts or after a re-arm); its own timeouts are 3 periods, so 10
is a stall that no start-up or scheduling jitter explains."""

PROBLEMS = frozenset(
    {
        "safe_entry",
        "fault",
        "commit_refused",
        "gain_change_refused",
        "gain_change_failed",
        "silent",
        "not_running",
        "frames_lost",
        "frames_late",
        "frames_corrupt",
        "frames_malformed",
        "frames_rejected",
        "valve_timeout",
        "experiment_mismatch",
        "kill",
        "interrupted",
        "measurement_lost",
        "truncated",
    }
)
INTERRUPTING = frozenset({"safe_entry", "fault", "silent", "not_running"})
"""Problems that interrupt the control: a run with one cannot be within +-2 mm."""

_NODE_OF = {
    dbc.PLANT_FEEDBACK_ID: "plant",
    dbc.VALVE_COMMAND_ID: "firmware",
    dbc.CONTROLLER_STATUS_ID: "firmware",
    dbc.SETPOINT_ID: "host",
    dbc.EXPERIMENT_ID: "host",
}


class EventsVerdict(TypedDict):
    """What a run's events say (:func:`verdict`): merged into metrics.json's top level."""

    clean: bool
    within_2mm: bool
    verdict: Literal["pass", "fail"]
    problems: list[str]


def event(t_s: float, node: str, kind: str, detail: str) -> EventRecord:
    return {"t_s": round(t_s, 4), "node": node, "kind": kind, "detail": detail}


def _edges(values: list[float]) -> list[tuple[int, float, float]]:
    """(tick, before, after) wherever a per-tick value changes (NaN ticks skipped)."""
    out = []
    prev = math.nan
    for k, v in enumerate(values):
        if math.isnan(v):
            continue
        if not math.isnan(prev) and v != prev:
            out.append((k, prev, v))
        prev = v
    return out


def _state_events(s: Series) -> list[EventRecord]:
    out = []
    flags_at = s.fault_flags
    for k, before, after in _edges(s.state):
        t = s.t_s[k]
        state = int(after)
        if state == NodeState.SAFE:
            why = ", ".join(n.lower().replace("_", " ") for n in fault_names(int(flags_at[k])))
            out.append(
                event(
                    t,
                    "firmware",
                    "safe_entry",
                    f"SAFE from {_name(before)}" + (f": {why}" if why else ""),
                )
            )
        elif int(before) == NodeState.SAFE:
            out.append(event(t, "firmware", "safe_exit", f"SAFE -> {_name(after)}"))
        if state == NodeState.FAULT:
            out.append(event(t, "firmware", "fault", "FAULT: the active parameter set is invalid"))
    return out


def _name(state: float) -> str:
    try:
        return str(NodeState(int(state)).name)
    except ValueError:
        return f"state {int(state)}"


def _flag_events(s: Series) -> list[EventRecord]:
    # the bits as plain ints: IntFlag's operators cost more than the loop's other work
    cal_rejected = int(FaultFlag.CAL_REJECTED)
    nvm_defaults = int(FaultFlag.NVM_DEFAULTS)
    learning_frozen = int(FaultFlag.LEARNING_FROZEN)
    overrun = int(FaultFlag.OVERRUN)
    out = []
    prev = 0
    overruns = 0
    first_overrun = None
    for k, v in enumerate(s.fault_flags):
        if math.isnan(v):
            continue
        flags = int(v)
        rising = flags & ~prev
        t = s.t_s[k]
        if rising & cal_rejected:
            out.append(
                event(
                    t, "firmware", "commit_refused", "calibration commit refused (FaultFlags bit 3)"
                )
            )
        if rising & nvm_defaults:
            out.append(
                event(
                    t,
                    "firmware",
                    "nvm_defaults",
                    "NVM image missing or corrupt: the firmware runs on defaults",
                )
            )
        if rising & learning_frozen:
            out.append(
                event(t, "firmware", "learning_frozen", "learning frozen for the trial in progress")
            )
        if flags & overrun:
            overruns += 1
            first_overrun = t if first_overrun is None else first_overrun
        prev = flags
    if overruns:
        out.append(
            event(
                first_overrun or 0.0,
                "firmware",
                "overrun",
                f"{overruns} control ticks started late",
            )
        )
    return out


def _counter_events(s: Series) -> list[EventRecord]:
    out = []
    for k, before, after in _edges(s.rejected_frames):
        if after > before:
            out.append(
                event(
                    s.t_s[k],
                    "firmware",
                    "frames_rejected",
                    f"{int(after - before)} received frame(s) rejected",
                )
            )
    if any(v == 1 for v in s.experiment_mismatch):
        k = s.experiment_mismatch.index(1)
        out.append(
            event(
                s.t_s[k],
                "plant",
                "experiment_mismatch",
                "the plant was configured for another scenario (PLANT_FEEDBACK bit)",
            )
        )
    out += _valve_timeout_events(s)
    enable = s.enable
    for k, before, after in _edges(enable):
        if before and not after and _safe_before(s, k):
            out.append(event(s.t_s[k], "host", "rearm", "Enable low after SAFE (re-arm)"))
    return out


def _safe_before(s: Series, k: int) -> bool:
    for j in range(k, max(k - 5, -1), -1):
        if not math.isnan(s.state[j]):
            return int(s.state[j]) == NodeState.SAFE
    return False


def _valve_timeout_events(s: Series) -> list[EventRecord]:
    """The plant's ValveTimeout: set again after a command (an edge), or never cleared after
    the start (it is set until the first command, so its first periods are no event)."""
    out = []
    flags = s.valve_timeout
    known = [k for k, v in enumerate(flags) if not math.isnan(v)]
    first_clear = next((k for k in known if not flags[k]), None)
    if known and flags[known[0]]:
        end = first_clear if first_clear is not None else len(flags)
        if end - known[0] >= SILENT_TICKS:
            since = "for the whole run"
            if first_clear is not None:
                since = f"until {s.t_s[first_clear]:.2f} s"
            out.append(
                event(
                    s.t_s[known[0]],
                    "plant",
                    "valve_timeout",
                    f"no valid VALVE_COMMAND from the start ({since}): 0 V applied",
                )
            )
    for k, before, after in _edges(flags):
        if after and not before:
            out.append(
                event(
                    s.t_s[k],
                    "plant",
                    "valve_timeout",
                    "no valid VALVE_COMMAND for 3 periods: 0 V applied",
                )
            )
    return out


def _gaps(present: list[bool]) -> list[tuple[int, int]]:
    """[start, end) of every run of ticks without the frame."""
    out = []
    n = len(present)
    k = 0
    while k < n:
        if present[k]:
            k += 1
            continue
        start = k
        while k < n and not present[k]:
            k += 1
        out.append((start, k))
    return out


def _due(s: Series, ours: bool) -> dict[int, str]:
    """The periodic frames this trace must hold every period, and whose they are."""
    if ours or any(s.present.get(dbc.EXPERIMENT_ID, ())) or s.experiment.hash is not None:
        return _NODE_OF
    return {i: node for i, node in _NODE_OF.items() if i != dbc.EXPERIMENT_ID}


def _silence_events(s: Series, *, ours: bool = False) -> list[EventRecord]:
    out = []
    n = len(s.t_s)
    for frame_id, node in _due(s, ours).items():
        present = s.present.get(frame_id) or [False] * n
        name = dbc.load().get_message_by_frame_id(frame_id).name
        for start, end in _gaps(present):
            if end - start < SILENT_TICKS and not (start == 0 and end == n):
                continue
            if start == 0 and end == n:
                detail = f"no {name} in the whole run (never heard from)"
            elif start == 0:
                detail = f"no {name} from the start: first at {s.t_s[end]:.2f} s"
            elif end == n:
                detail = f"no {name}: never came back (dead node)"
            else:
                detail = f"no {name}: back after {(end - start) * PERIOD_S:.2f} s"
            out.append(event(s.t_s[start], node, "silent", detail))
    return _merge_silence(out)


def _not_running_events(s: Series) -> list[EventRecord]:
    """The firmware in INIT or READY for NOT_RUNNING_TICKS periods while asked for RUN."""
    waiting = (NodeState.INIT, NodeState.READY)
    out = []
    enable = math.nan
    start: int | None = None
    flags = 0
    n = len(s.t_s)
    enables = s.enable or [math.nan] * n
    for k in range(n + 1):
        if k < n:
            if not math.isnan(enables[k]):
                enable = enables[k]
            state = s.state[k]
            if math.isnan(state):
                continue  # no status this tick: the silence rule's business
            asked = enable == 1 and int(state) in waiting
            if asked:
                if start is None:
                    start, flags = k, 0
                if not math.isnan(s.fault_flags[k]):
                    flags |= int(s.fault_flags[k])
                continue
        if start is not None:
            if k - start >= NOT_RUNNING_TICKS:
                out.append(_not_running(s, start, k, flags))
            start = None
    return out


def _not_running(s: Series, start: int, end: int, flags: int) -> EventRecord:
    state = _name(s.state[start])
    why = ", ".join(n.lower().replace("_", " ") for n in fault_names(flags))
    until = f"until {s.t_s[end]:.2f} s" if end < len(s.t_s) else "to the end of the run"
    return event(
        s.t_s[start],
        "firmware",
        "not_running",
        f"asked for RUN (Enable = 1), the firmware stayed in {state} {until}"
        + (f": {why}" if why else ""),
    )


def _merge_silence(events: list[EventRecord]) -> list[EventRecord]:
    """One event per node and start time (the firmware's two frames fall silent together)."""
    seen: set[tuple[str, float]] = set()
    out = []
    for e in events:
        key = (e["node"], e["t_s"])
        if key not in seen:
            seen.add(key)
            out.append(e)
    return out


def _frame_events(
    s: Series, kind: str, per_id: dict[int, list[tuple[float, str]]]
) -> list[EventRecord]:
    """One ``kind`` event per (time, detail) of each frame id; ``{name}``: the message's name."""
    out = []
    for frame_id, items in per_id.items():
        name = dbc.load().get_message_by_frame_id(frame_id).name
        node = _NODE_OF.get(frame_id, "?")
        out += [event(t - s.t0, node, kind, text.format(name=name)) for t, text in items]
    return out


def _lost_events(s: Series) -> list[EventRecord]:
    return _frame_events(
        s,
        "frames_lost",
        {
            i: [(t, f"{count} {{name}} frame(s) missing (alive counter)") for t, count in gaps]
            for i, gaps in s.lost.items()
        },
    )


def _malformed_events(s: Series) -> list[EventRecord]:
    per_id = {}
    for frame_id, items in s.malformed.items():
        want = dbc.frame_length(frame_id)
        per_id[frame_id] = [
            (t, f"a {{name}} frame of {n} bytes where the DBC has {want} (not used)")
            for t, n in items
        ]
    return _frame_events(s, "frames_malformed", per_id)


def _corrupt_events(s: Series) -> list[EventRecord]:
    text = "a {name} frame whose E2E CRC does not check (not used)"
    return _frame_events(
        s, "frames_corrupt", {i: [(t, text) for t in times] for i, times in s.corrupt.items()}
    )


def from_trace(s: Series, *, ours: bool = False) -> list[EventRecord]:
    """Every event the trace shows (its decoded series), in time order.

    ``ours``: the runner that made the trace says so (every frame of the bench was due,
    EXPERIMENT included); a trace alone is judged on the frames its own protocol shows.
    """
    out = (
        _state_events(s)
        + _flag_events(s)
        + _counter_events(s)
        + _silence_events(s, ours=ours)
        + _not_running_events(s)
        + _corrupt_events(s)
        + _malformed_events(s)
        + _lost_events(s)
    )
    return sorted(out, key=lambda e: e["t_s"])


def truncated(t_end_s: float, ticks: int, declared_ticks: int, frames: int) -> EventRecord:
    """The trace ends at ``t_end_s`` after ``ticks`` periods, before its experiment's
    ``declared_ticks``: what it holds is not the whole run."""
    return event(
        t_end_s,
        "trace",
        "truncated",
        f"the trace ends at {ticks * PERIOD_S:.2f} s, before its experiment's end at "
        f"{declared_ticks * PERIOD_S:.2f} s ({frames} frames): not the whole run",
    )


def from_runner(
    *,
    gain_changes: Sequence[GainChangeRecord],
    kills: Sequence[KillRecord],
    nodes: Mapping[str, object] | None,
    interrupted: bool,
    sim_time_s: float | None,
    trace_error: str | None = None,
    measurement: MeasurementSummary | None = None,
) -> list[EventRecord]:
    """The events only the runner knows: pushes, kills, node counters, mismatch, interruption,
    a trace file that could not be written to the end (``trace_error``: why, and what it holds),
    and what an XCP DAQ measurement lost (metrics.json's ``measurement.problems``).
    """
    out = []
    for line in measurement.get("problems", []) if measurement else []:
        out.append(event(sim_time_s or 0.0, "host", "measurement_lost", line))
    out += _gain_change_events(gain_changes)
    for kill in kills:
        out.append(event(kill["t_s"], kill["node"], "kill", "SIGKILL (--kill)"))
    for name, stats in (nodes or {}).items():
        if isinstance(stats, dict):
            out += _node_events(name, stats)
    if interrupted:
        out.append(
            event(
                sim_time_s or 0.0,
                "host",
                "interrupted",
                "the run was stopped before the scenario's end",
            )
        )
    if trace_error is not None:
        out.append(event(sim_time_s or 0.0, "trace", "truncated", trace_error))
    return sorted(out, key=lambda e: e["t_s"])


def _gain_change_events(gain_changes: Sequence[GainChangeRecord]) -> list[EventRecord]:
    """A push applied, refused by the firmware (its reason), or failed (why)."""
    out = []
    for g in gain_changes:
        names = ", ".join(sorted(g.get("gains_raw", {})))
        if g.get("applied"):
            out.append(event(g["t_s"], "host", "gain_change", f"applied: {names}"))
        elif "rejected" in g:
            out.append(event(g["t_s"], "host", "gain_change_refused", g["rejected"]))
        else:
            out.append(event(g["t_s"], "host", "gain_change_failed", g.get("error", "push failed")))
    return out


def _node_events(name: str, stats: Mapping[str, object]) -> list[EventRecord]:
    """What a node's counters tell: the host's late frames, a node configured for another
    experiment, a firmware not on the starting set, the plant's rejected commands."""
    out = []
    late = stats.get("late_frames") if name == "host" else None
    if isinstance(late, int) and late > 0:
        out.append(
            event(
                0.0,
                "host",
                "frames_late",
                f"{late} frame(s) of the plant or the firmware had not arrived by the end of "
                "their period",
            )
        )
    exp = stats.get("experiment")
    if isinstance(exp, dict) and exp.get("match") is False:
        out.append(
            event(
                0.0,
                name,
                "experiment_mismatch",
                f"configured for scenario {exp.get('own_hash')}, the host runs "
                f"{exp.get('host_hash')}",
            )
        )
    gains = stats.get("firmware_gains")
    if isinstance(gains, dict) and gains.get("match") is False:
        differs = ", ".join(gains.get("differs", []))
        out.append(
            event(
                0.0,
                "firmware",
                "experiment_mismatch",
                f"the firmware's active set is not the scenario's starting set: {differs}",
            )
        )
    rejected = stats.get("rejected") if name == "plant" else None
    if isinstance(rejected, dict) and sum(rejected.values()):
        reasons = ", ".join(f"{n} {r}" for r, n in sorted(rejected.items()) if n)
        out.append(
            event(
                0.0,
                "plant",
                "frames_rejected",
                f"VALVE_COMMAND rejected by the plant: {reasons}",
            )
        )
    return out


def merge(trace: list[EventRecord], runner: list[EventRecord]) -> list[EventRecord]:
    """Both lists in time order; where both saw one thing (a refused commit the runner
    explains, a plant's experiment mismatch), it is told once."""
    explained = [e["t_s"] for e in runner if e["kind"] == "gain_change_refused"]
    kept = [
        e
        for e in trace
        if not (
            e["kind"] == "commit_refused"
            and any(abs(e["t_s"] - t) <= 2 * PERIOD_S for t in explained)
        )
    ]
    seen = {(e["node"], e["kind"]) for e in trace if e["kind"] == "experiment_mismatch"}
    runner = [e for e in runner if (e["node"], e["kind"]) not in seen]  # the trace's says when
    return sorted(kept + runner, key=lambda e: e["t_s"])


def verdict(events: list[EventRecord], tracking_within_2mm: bool) -> EventsVerdict:
    """``clean``, ``within_2mm``, ``verdict`` and ``problems`` (one line per problem kind)."""
    kinds = Counter(e["kind"] for e in events if e["kind"] in PROBLEMS)
    clean = not kinds
    within = tracking_within_2mm and not (set(kinds) & INTERRUPTING)
    problems = [f"{KIND_TEXT.get(k, k)}: {n}" for k, n in sorted(kinds.items())]
    if not tracking_within_2mm:
        problems.append(
            "not within +-2 mm (after every step, or at every tick of a run without steps)"
        )
    return {
        "clean": clean,
        "within_2mm": within,
        "verdict": "pass" if clean and within else "fail",
        "problems": problems,
    }


KIND_TEXT = {
    "measurement_lost": "measurement data lost",
    "safe_entry": "SAFE entries",
    "safe_exit": "SAFE exits",
    "fault": "FAULT entries",
    "commit_refused": "calibration commits refused",
    "gain_change": "gain changes applied",
    "gain_change_refused": "gain changes refused",
    "gain_change_failed": "gain pushes failed",
    "silent": "silent nodes",
    "not_running": "firmware not running when asked to",
    "frames_lost": "frames lost",
    "frames_late": "frames late",
    "frames_corrupt": "frames failing their E2E check",
    "frames_malformed": "frames of a wrong length",
    "frames_rejected": "frames rejected",
    "valve_timeout": "valve command timeouts",
    "experiment_mismatch": "nodes configured for another scenario",
    "kill": "nodes killed",
    "interrupted": "interrupted",
    "truncated": "truncated trace",
    "rearm": "re-arms",
    "nvm_defaults": "NVM defaults in use",
    "overrun": "overrun reports",
    "learning_frozen": "learning trials frozen",
}
"""What each kind is called in the summary."""
