"""Which side made each late frame late in a process run: the bench's processes, or the firmware.

A frame can come late because a process of the bench was not scheduled (the
plant's, the host's, the bus relay's, or the process that plays the
firmware's MCU), because the machine stalled every process at once, or
because the firmware itself sent it late.  A device under test is to blame
only for the last.  The evidence, all measured while the run went:

- *causes*, from each node's event log (:class:`host.nodes.NodeLoop`): a
  period that started late (``overrun``), with its run-queue wait (the
  process wanted to run and was not scheduled: ``not_scheduled``), the CPU
  time of the node's own work that ran into the deadline (``own_work``), or
  neither (``machine``: the timer or a stall outside the process); a period
  in which the process waited to run without starting late (``waited``); periods
  started late back to back after an overrun (``catching_up``, the first one's side);
  periods skipped after a long stall (``skipped``); work held in its middle, its
  wall time far above its CPU time (``stalled``); a firmware step whose own
  CPU time exceeded the tolerance (``slow_step``); a node killed on purpose;
- *effects*: every frame a node expected in a period and did not get
  (``missing``) or got a period late (``late``), every frame the alive-counter
  rule rejected as stale (``rejected``), every frame that entered the bus more
  than :data:`OVERRUN_TOLERANCE_S` after its moment (``late_send``, from the
  trace's stamps), and every CONTROLLER_TIMING window in which the firmware
  reported that its own task started late (``late_start``).

Each effect is attributed (:func:`attribute`): to the **firmware** when the
firmware's own work was slow in the effect's window, or when the firmware
did not put its frame on the bus in time while its process ran on time and
its inputs had arrived; to a **kill** after a ``--kill`` of the producer or
the receiver; otherwise to the **bench**, naming the cause: a process not
scheduled, the machine, or (both ends on time) the bus relay between them.
``unknown`` only where a node left no figures (it died).  Deadline misses
are attributed the same way: the plant's, host's and logger's are the
bench's; the firmware process's are the bench's unless its own work made it
late.
"""

from __future__ import annotations

import math
import re
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, TypedDict, cast

import dbc
from dbc import PERIOD_S
from dbc.codec import codec
from firmware_model.timing import WINDOW_TICKS
from host.analysis.trace import Record
from host.nodes.firmware import TIMER_PHASE_S
from host.nodes.host import SETPOINT_PHASE_S
from host.nodes.realtime import OVERRUN_TOLERANCE_S
from host.nodes.sched import format_cpus

BENCH, FIRMWARE, KILL, UNKNOWN = "bench", "firmware", "kill", "unknown"
SIDES = (BENCH, FIRMWARE, KILL, UNKNOWN)
LOOKBACK_S = 2 * PERIOD_S
"""A frame late at ``t`` is explained by a miss that began at most this long before it."""
SLACK_S = 0.5 * PERIOD_S
"""... or within this after it (stamps of different nodes differ by the phases)."""
FRAMES_KEPT = 500
"""Late frames listed in metrics.json (all are counted)."""
TIMING_KINDS = frozenset({"counter", "rate"})
"""Rejection reasons a late frame causes (a CRC, length or range reject is not timing)."""

PRODUCER = {
    "PLANT_FEEDBACK": "plant",
    "VALVE_COMMAND": "firmware",
    "CONTROLLER_STATUS": "firmware",
    "CONTROLLER_TIMING": "firmware",
    "SETPOINT": "host",
}
_FIRMWARE_INPUTS = ("PLANT_FEEDBACK", "SETPOINT")
RELAY = (
    "delayed between the nodes, both ends on time (the bus relay, or the machine stalled "
    "while only the relay had work)"
)


class LateFrameJson(TypedDict):
    """A late frame in metrics.json (``timing.late_frames``, ``#/$defs/late_frame``)."""

    t_s: float
    frame: str
    at: str
    what: str
    side: str
    cause: str


class NodeMisses(TypedDict):
    """A node's misses by cause and side (merged into its ``timing`` entry)."""

    overruns_in_scenario: int
    overrun_causes: dict[str, int]
    missed_by: str | None
    first_miss: str | None
    misses_by_side: dict[str, int]
    first_miss_by_side: dict[str, str]
    seen_late_by_side: dict[str, int]


class TimingAttribution(TypedDict):
    """What the attribution adds to metrics.json's ``timing``."""

    missed_by: str | None
    sides: dict[str, dict[str, int]]
    late_frames: list[LateFrameJson]
    late_frames_total: int
    deadline_misses_in_scenario: int
    deadline_misses_before_epoch: int
    no_figures: list[str]
    bench_missed_s: list[list[float]]
    bench_disturbed_s: list[list[float]]
    firmware_missed_s: list[list[float]]


class SchedulingNote(TypedDict):
    """metrics.json's ``scheduling``: the OS's grants in one line, and per process."""

    note: str
    real_time: bool
    complete: bool
    nodes: dict[str, dict[str, object]]


@dataclass(frozen=True)
class Cause:
    """One miss of one node process, in seconds from the epoch."""

    t_s: float
    end_s: float
    node: str
    kind: str
    side: str
    ms: float | None = None
    detail: str = ""
    """What else the node measured over the miss (:func:`miss_detail`), or empty."""

    def text(self) -> str:
        ms = f" {self.ms:.1f} ms" if self.ms is not None else ""
        what = {
            "not_scheduled": f"not scheduled{ms}",
            "hypervisor": f"late{ms}: the VM's host took the CPU",
            "waited": f"waited{ms} to be scheduled",
            "machine": f"late{ms} with no wait of its own (the machine stalled)",
            "own_work": f"late{ms} after its own work",
            "stats_write": f"late{ms} after writing its figures file",
            "catching_up": f"late{ms}, catching up after an overrun",
            "stalled": f"held{ms} in the middle of its work (not on a CPU)",
            "slow_step": f"its control step took{ms} of CPU",
            "skipped": "skipped periods after a stall",
            "kill": "killed (--kill)",
        }.get(self.kind, self.kind)
        who = "the firmware's step" if self.kind == "slow_step" else f"the {self.node} process"
        detail = f" ({self.detail})" if self.detail else ""
        return f"{who} {what}{detail} at {self.t_s:.2f} s"


def miss_detail(event: Mapping[str, object]) -> str:
    """An overrun event's context in words: the steal over the missed period (the VM's
    host running something else on a CPU), the thread's preemptions, its page faults.

    ``steal 0 ms, not preempted``: the process was queued behind work its CPU did not
    preempt (kernel code, on a kernel that does not preempt itself)."""
    parts = []
    steal = event.get("steal_ms")
    if isinstance(steal, (int, float)):
        window = event.get("window_ms")
        over = f" over {window:.0f} ms" if isinstance(window, (int, float)) else ""
        parts.append(f"steal {steal:g} ms{over}" if steal else f"steal 0 ms{over}")
    preempted = event.get("preempted")
    if isinstance(preempted, int):
        parts.append(f"preempted {preempted}x" if preempted else "not preempted")
    faults = event.get("faults")
    if isinstance(faults, list) and len(faults) == 2 and any(faults):
        parts.append(f"page faults {faults[0]} minor, {faults[1]} major")
    return ", ".join(parts)


@dataclass(frozen=True)
class LateFrame:
    """One frame that came late, or not at all, and the side that made it so."""

    t_s: float
    frame: str
    at: str
    """Where it was seen: the receiving node, or ``bus`` (the trace's stamps)."""
    what: str
    side: str
    cause: str

    @property
    def reached_a_node(self) -> bool:
        """A node used what came late: it was missing, a period late, or rejected there (a
        frame late on the bus but in time for its receiver changed nothing)."""
        return self.what.startswith(("missing", "late", "rejected")) and not self.what.startswith(
            ("late_send", "late_start")
        )

    def to_json(self) -> LateFrameJson:
        return {
            "t_s": round(self.t_s, 3),
            "frame": self.frame,
            "at": self.at,
            "what": self.what,
            "side": self.side,
            "cause": self.cause,
        }


@dataclass
class Attribution:
    """Every late frame and deadline miss of a process run, each with its side."""

    frames: list[LateFrame] = field(default_factory=list)
    misses: list[Cause] = field(default_factory=list)
    """The nodes' deadline misses within the scenario (overruns and skips)."""
    pre_roll_misses: int = 0
    """Deadline misses before the epoch (start-up), not counted in ``deadline_misses``."""
    no_figures: list[str] = field(default_factory=list)

    @property
    def deadline_misses(self) -> int:
        return len(self.misses)

    def sides(self) -> dict[str, dict[str, int]]:
        """Per side: late frames (and how many of them reached a node late) and misses."""
        frames = Counter(f.side for f in self.frames)
        reached = Counter(f.side for f in self.frames if f.reached_a_node)
        misses = Counter(c.side for c in self.misses)
        return {
            side: {
                "late_frames": frames.get(side, 0),
                "reached_a_node": reached.get(side, 0),
                "deadline_misses": misses.get(side, 0),
            }
            for side in SIDES
            if frames.get(side) or misses.get(side)
        }

    @property
    def missed_by(self) -> str | None:
        """``"bench"``, ``"firmware"``, ``"bench+firmware"`` (kills aside), or None: nobody."""
        sides = [s for s in (BENCH, FIRMWARE, UNKNOWN) if s in self.sides()]
        return "+".join(sides) if sides else None

    def between(self, t0: float, t1: float, sides: Iterable[str] = (BENCH, UNKNOWN)) -> list[str]:
        """What ``sides`` missed within [t0, t1) s of the scenario, one phrase each."""
        want = set(sides)
        out = [c.text() for c in self.misses if c.side in want and t0 <= c.t_s < t1]
        out += [
            f"{f.frame} {f.what} at the {f.at} at {f.t_s:.2f} s ({f.cause})"
            for f in self.frames
            if f.side in want and t0 <= f.t_s < t1
        ]
        return out

    def spans(
        self, sides: Iterable[str], *, reached: bool = False, gap_s: float = 0.1
    ) -> list[list[float]]:
        """When ``sides`` missed, as [start, end] s merged across gaps under ``gap_s``;
        ``reached``: only the late frames a node used (no deadline miss, no bus stamp)."""
        want = set(sides)
        items = (
            [] if reached else [(c.t_s, max(c.end_s, c.t_s)) for c in self.misses if c.side in want]
        )
        items += [
            (f.t_s, f.t_s)
            for f in self.frames
            if f.side in want and (f.reached_a_node or not reached)
        ]
        out: list[list[float]] = []
        for t0, t1 in sorted(items):
            if out and t0 - out[-1][1] <= gap_s:
                out[-1][1] = max(out[-1][1], t1)
            else:
                out.append([t0, t1])
        return [[round(a, 3), round(b, 3)] for a, b in out]

    def per_node(self, name: str) -> NodeMisses:
        """A node's misses by cause and side, and the late frames it saw, by side."""
        mine = [c for c in self.misses if c.node == name]
        seen = [f for f in self.frames if f.at == name]
        sides = sorted({c.side for c in mine})
        return {
            "overruns_in_scenario": sum(1 for c in mine if c.kind != "skipped"),
            "overrun_causes": dict(Counter(c.kind for c in mine)),
            "missed_by": "+".join(sides) if sides else None,
            "first_miss": mine[0].text() if mine else None,
            "misses_by_side": dict(Counter(c.side for c in mine)),
            "first_miss_by_side": {
                side: next(c.text() for c in mine if c.side == side) for side in sides
            },
            "seen_late_by_side": dict(Counter(f.side for f in seen)),
        }

    def timing(self) -> TimingAttribution:
        """What metrics.json's ``timing`` gets (merged into it by the runner)."""
        return {
            "missed_by": self.missed_by,
            "sides": self.sides(),
            "late_frames": [f.to_json() for f in self.frames[:FRAMES_KEPT]],
            "late_frames_total": len(self.frames),
            "deadline_misses_in_scenario": self.deadline_misses,
            "deadline_misses_before_epoch": self.pre_roll_misses,
            "no_figures": list(self.no_figures),
            "bench_missed_s": self.spans((BENCH, UNKNOWN)),
            "bench_disturbed_s": self.spans((BENCH, UNKNOWN), reached=True),
            "firmware_missed_s": self.spans((FIRMWARE,)),
        }


def _causes(
    name: str, events: Sequence[Mapping[str, object]], epoch: float
) -> tuple[list[Cause], list[Cause]]:
    """A node's causes (seconds from the epoch): (every one, its deadline misses)."""
    all_: list[Cause] = []
    misses: list[Cause] = []
    first_side = BENCH  # a period catching up takes the side of the overrun it follows
    for event in events:
        e = cast("Mapping[str, Any]", event)  # an event's fields: free-form JSON, read one by one
        t = float(e["t"]) - epoch
        kind = e["kind"]
        if kind == "overrun":
            cause = str(e.get("cause") or "machine")
            late = float(e.get("late_ms") or 0.0)
            if cause == "catching_up":
                side = first_side
            else:
                side = FIRMWARE if name == "firmware" and cause == "own_work" else BENCH
                first_side = side
            c = Cause(t, t + late / 1e3, name, cause, side, late, miss_detail(e))
            all_.append(c)
            misses.append(c)
        elif kind == "waited":
            ms = float(e.get("waited_ms") or 0.0)
            all_.append(Cause(t - PERIOD_S, t, name, "waited", BENCH, ms))
        elif kind == "skipped":
            n = int(e.get("periods") or 0)
            c = Cause(t - n * PERIOD_S, t, name, "skipped", BENCH, n * PERIOD_S * 1e3)
            all_.append(c)
            misses.append(c)
        elif kind == "stalled":
            ms = float(e.get("wall_ms") or 0.0)
            all_.append(Cause(t, t + ms / 1e3 + PERIOD_S, name, "stalled", BENCH, ms))
        elif kind == "slow_step":
            ms = float(e.get("cpu_ms") or 0.0)
            all_.append(Cause(t - ms / 1e3, t, name, "slow_step", FIRMWARE, ms))
    return all_, misses


def _effects(
    stats: Mapping[str, Mapping[str, object] | None],
    events: Mapping[str, Sequence[Mapping[str, object]]],
    epoch: float,
) -> list[tuple[float, str, str, str]]:
    """(t, frame, receiving node, what) of every late, missing or stale-rejected frame."""
    out = []
    for name, evs in events.items():
        for event in evs:
            e = cast("Mapping[str, Any]", event)  # free-form JSON, as in _causes
            t = float(e["t"]) - epoch
            kind = e["kind"]
            if kind in ("missing", "late"):
                out.append((t, str(e.get("frame") or "?"), name, kind))
            elif kind == "rejected" and e.get("reason") in TIMING_KINDS:
                frame = str(e.get("frame") or "received frame")
                out.append((t, frame, name, f"rejected ({e['reason']})"))
    return out


def late_sends(records: list[Record], trigger: str) -> list[tuple[float, str, float]]:
    """Frames that entered the bus more than the tolerance after their moment: (t, frame, late s).

    ``records``: stamps relative to the epoch.  The moments: PLANT_FEEDBACK on
    the grid, SETPOINT at its phase, the timer firmware's VALVE_COMMAND at its
    phase; the frame-triggered firmware's VALVE_COMMAND after the feedback it
    answers.  A frame more than a period late is taken for the period it lands
    in (it is counted at the receiver as missing and late as well).
    """
    grid = {
        dbc.PLANT_FEEDBACK_ID: ("PLANT_FEEDBACK", 0.0),
        dbc.SETPOINT_ID: ("SETPOINT", SETPOINT_PHASE_S),
    }
    if trigger == "timer":
        grid[dbc.VALVE_COMMAND_ID] = ("VALVE_COMMAND", TIMER_PHASE_S)
    out = []
    fb_t: float | None = None
    for r in records:
        if r.can_id == dbc.PLANT_FEEDBACK_ID:
            fb_t = r.t_s
        if r.can_id == dbc.VALVE_COMMAND_ID and trigger == "frame":
            if fb_t is not None and r.t_s - fb_t > OVERRUN_TOLERANCE_S:
                out.append((fb_t, "VALVE_COMMAND", r.t_s - fb_t))
            fb_t = None
            continue
        if r.can_id not in grid:
            continue
        frame, phase = grid[r.can_id]
        moment = math.floor((r.t_s - phase) / PERIOD_S + 1e-6) * PERIOD_S + phase
        if r.t_s - moment > OVERRUN_TOLERANCE_S:
            out.append((moment, frame, r.t_s - moment))
    return out


def late_starts(records: list[Record]) -> list[tuple[float, float]]:
    """CONTROLLER_TIMING windows whose reported task start was late: (window start, max s)."""
    timing = codec(dbc.CONTROLLER_TIMING_ID)
    out = []
    for r in records:
        if r.can_id == dbc.CONTROLLER_TIMING_ID and len(r.data) == timing.length:
            worst = float(timing.decode(r.data)["PeriodErrorMax"])
            if worst > OVERRUN_TOLERANCE_S:
                out.append((r.t_s - WINDOW_TICKS * PERIOD_S, worst))
    return out


class _Judge:
    """Attributes one effect from the causes near it (the rule of the module docstring)."""

    def __init__(
        self,
        causes: dict[str, list[Cause]],
        kills: dict[str, float],
        on_bus: dict[str, list[float]],
        no_figures: set[str],
        inputs: list[tuple[float, str]],
    ) -> None:
        self.causes = causes
        self.kills = kills
        self.on_bus = on_bus
        self.no_figures = no_figures
        self.inputs = inputs
        """(t, frame) of the firmware's own inputs that came late or not at all."""

    def near(self, node: str, t: float, lookback: float = LOOKBACK_S) -> list[Cause]:
        return [
            c for c in self.causes.get(node, []) if c.t_s <= t + SLACK_S and c.end_s >= t - lookback
        ]

    def reached_bus(self, frame: str, t: float) -> bool:
        """A ``frame`` entered the bus within the tolerance of period ``t``."""
        stamps = self.on_bus.get(frame, [])
        return any(t - PERIOD_S <= s <= t + OVERRUN_TOLERANCE_S for s in stamps)

    def side(
        self,
        t: float,
        frame: str,
        at: str,
        *,
        lookback: float = LOOKBACK_S,
        own_report: bool = False,
    ) -> tuple[str, str]:
        """(side, why) of ``frame`` late at ``at`` (a node, or ``bus``) at ``t``."""
        producers = (PRODUCER[frame],) if frame in PRODUCER else ("plant", "host")
        ends = [n for n in (*producers, at) if n != "bus"]
        for n in ends:
            if n in self.kills and self.kills[n] <= t + SLACK_S:
                return KILL, f"the {n} was killed at {self.kills[n]:.2f} s"
        found = [c for n in ends for c in self.near(n, t, lookback)]
        own = [c for c in found if c.side == FIRMWARE]
        if own:
            return FIRMWARE, own[0].text()
        if found:
            return BENCH, max(found, key=lambda c: c.ms or 0.0).text()
        missing = [n for n in ends if n in self.no_figures]
        if missing:
            return UNKNOWN, f"no figures from the {missing[0]}"
        if own_report:
            return FIRMWARE, "the firmware reported its task late, its process on time"
        if producers == ("firmware",) and at != "bus" and not self.reached_bus(frame, t):
            upstream = [(ti, f) for ti, f in self.inputs if t - LOOKBACK_S <= ti <= t + SLACK_S]
            if upstream:
                ti, f = upstream[0]
                side, why = self.side(ti, f, "firmware")
                return side, f"its input {f} came late at {ti:.2f} s: {why}"
            return FIRMWARE, "the firmware did not send it in time (its process on time)"
        return BENCH, RELAY


def attribute(
    stats: Mapping[str, Mapping[str, object] | None],
    events: Mapping[str, Sequence[Mapping[str, object]]],
    records: list[Record],
    *,
    epoch: float,
    duration_s: float,
    trigger: str,
    kills: Iterable[Mapping[str, float | str]] = (),
) -> Attribution:
    """Every late frame and deadline miss of the run, each with its side (module docstring).

    ``stats``/``events``: each node's figures and event log (by node name);
    ``records``: the scenario's frames, stamps relative to the epoch.
    """
    result = Attribution()
    causes: dict[str, list[Cause]] = {}
    no_figures = {n for n, s in stats.items() if s is None and n != "log"}
    result.no_figures = sorted(no_figures)
    for name, evs in events.items():
        if stats.get(name) is None:
            continue
        found, misses = _causes(name, evs, epoch)
        causes[name] = found
        for c in misses:
            if 0.0 <= c.t_s < duration_s:
                result.misses.append(c)
            elif c.t_s < 0.0:
                result.pre_roll_misses += 1
    killed = {str(k["node"]): float(k["t_s"]) for k in kills}
    for node, t in killed.items():
        causes.setdefault(node, []).append(Cause(t, duration_s, node, "kill", KILL))
    on_bus: dict[str, list[float]] = {}
    for r in records:
        if r.can_id == dbc.VALVE_COMMAND_ID:
            on_bus.setdefault("VALVE_COMMAND", []).append(r.t_s)
        elif r.can_id == dbc.CONTROLLER_STATUS_ID:
            on_bus.setdefault("CONTROLLER_STATUS", []).append(r.t_s)
    effects = _effects(stats, events, epoch)
    inputs = [(t, f) for t, f, at, _ in effects if at == "firmware" and f in _FIRMWARE_INPUTS]
    judge = _Judge(causes, killed, on_bus, no_figures, inputs)
    frames: list[LateFrame] = []
    for t, frame, at, what in effects:
        if 0.0 <= t < duration_s:
            side, why = judge.side(t, frame, at)
            frames.append(LateFrame(t, frame, at, what, side, why))
    for t, frame, late in late_sends(records, trigger):
        side, why = judge.side(t, frame, "bus")
        frames.append(LateFrame(t, frame, "bus", f"late_send {late * 1e3:.1f} ms", side, why))
    window = WINDOW_TICKS * PERIOD_S
    for t, worst in late_starts(records):
        if t < -SLACK_S:  # a window mostly before the epoch (the start-up's)
            continue
        side, why = judge.side(
            t + window, "CONTROLLER_TIMING", "firmware", lookback=window, own_report=True
        )
        frames.append(
            LateFrame(t, "CONTROLLER_TIMING", "firmware", f"late_start {worst * 1e3:.1f} ms",
                      side, why)
        )  # fmt: skip
    result.frames = sorted(frames, key=lambda f: f.t_s)
    result.misses.sort(key=lambda c: c.t_s)
    return result


def scheduling_note(
    stats: Mapping[str, Mapping[str, object] | None], server: Mapping[str, object] | None
) -> SchedulingNote:
    """What the OS granted each process, in one line (metrics.json's ``scheduling``).

    ``SCHED_FIFO priority 11 (bus-server), 10 (plant, firmware, host), 9 (log); memory
    locked; cpus 0-1; watchdog 0.5/2 s``, or, short of what was asked, ``NOT real time:
    SCHED_OTHER nice 0 (...); memory not locked; ...; refused: ...`` with each refusal
    once.
    """
    grants: dict[str, dict[str, Any]] = {}
    for name, s in {**stats, "bus-server": server}.items():
        sched = (s or {}).get("sched")
        if isinstance(sched, dict):
            grants[name] = sched
    if not grants:
        return {"note": "not known (no node reported its scheduling)", "real_time": False,
                "complete": False, "nodes": {}}  # fmt: skip
    by_class: dict[str, dict[str, list[str]]] = {}
    for name, g in grants.items():
        rt = bool(g.get("real_time"))
        level = f"priority {g.get('priority')}" if rt else f"nice {g.get('nice')}"
        by_class.setdefault(str(g.get("policy")), {}).setdefault(level, []).append(name)
    parts = []
    for policy, levels in by_class.items():
        items = sorted(levels.items(), key=lambda kv: -int(kv[0].split()[1]))
        text = ", ".join(f"{lv} ({', '.join(names)})" for lv, names in items)
        parts.append(f"{policy} {text}")
    locked = {bool(g.get("memory_locked")) for g in grants.values()}
    parts.append(
        "memory locked" if locked == {True} else "memory not locked" if locked == {False}
        else "memory locked in some"
    )  # fmt: skip
    cpus = {tuple(g.get("cpus") or ()) for g in grants.values()}
    if len(cpus) == 1:
        parts.append(f"cpus {format_cpus(set(next(iter(cpus))))}")
    watchdogs = {tuple(g["watchdog_s"]) for g in grants.values() if g.get("watchdog_s")}
    if len(watchdogs) == 1:
        soft, hard = next(iter(watchdogs))
        parts.append(f"watchdog {soft:g}/{hard:g} s")
    refused: list[str] = []
    for g in grants.values():
        for r in g.get("refused") or []:
            r = re.sub(r" priority \d+", "", str(r))
            if r not in refused:
                refused.append(r)
    real_time = all(g.get("real_time") for g in grants.values())
    asked_off = all(g.get("asked") == "off" for g in grants.values())
    line = "; ".join(parts)
    if refused:
        line += "; refused: " + "; ".join(refused)
    if asked_off:
        line += " (nothing asked: --sched off)"
    elif not real_time:
        line = "NOT real time: " + line
    if any(g.get("watchdog_fired") for g in grants.values()):
        line += "; the watchdog fired"
    return {"note": line, "real_time": real_time, "complete": not refused, "nodes": grants}
