"""Real time across processes: each node's 100 Hz clock beside a bare sleep loop, same run.

Runs ``pneubench run --processes`` (plant, firmware, host, logger and a bus
server, each its own process; paper-tracking for ``--duration`` seconds of
wall time) and, started alongside as another process for the same time, a
bare 100 Hz loop: absolute deadlines on ``time.monotonic`` on the same 10 ms
wall-clock grid as the nodes (phase ``--bare-phase-ms``, default 0: the
plant's deadlines), sleeping to each and recording how late it woke.  The
bare loop has no bus and no work, so it measures what the machine alone
does to a sleeping process at that moment.

Measured, per firmware trigger:

- period error p50/p99/max of each node (its own figures) beside the bare
  loop's over the same span, and the ratio node p99 / bare p99 (goal <= 1.5);
- reply latency p99: the plant's round trip (PLANT_FEEDBACK sent ->
  VALVE_COMMAND received; goal <= 2 ms), the firmware's (position arrived ->
  valve frame sent) and the bus's view (trace stamps, feedback -> command);
- deadline misses: each node's overruns (a period started > 2 ms late) beside
  the bare loop's own misses (> 2 ms late) in the same run.  The nodes count
  their overruns without times, so the trace explains them: every frame a
  node sends on its grid (the plant's feedback at phase 0, the host's setpoint
  at -3 ms, the timer firmware's command at +3 ms; the frame-triggered
  firmware's command after its feedback) that is > 2 ms late is a *late
  send*; one whose lateness overlaps a bare-loop miss in time was the
  machine's stall, not the node's;
- the closed loop: whether paper-tracking stayed within 2 mm, and its ISE.

Usage: python benchmarks/realtime.py [--duration 60] [--trigger frame|timer|both]
       [--bare-phase-ms 0] [--out DIR] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import dbc
from host.analysis.trace import Record, read
from host.bench.processes import self_command
from host.jsonfile import write_json
from host.nodes.firmware import TIMER_PHASE_S
from host.nodes.host import SETPOINT_PHASE_S
from host.nodes.realtime import OVERRUN_TOLERANCE_S, PERIOD_S, Percentiles

P99_RATIO_GOAL = 1.5
REPLY_P99_GOAL_MS = 2.0
CATCH_UP_PERIODS = 10
"""As the nodes' loop: this many periods behind, skip ahead (counted) instead of catching up."""
PROGRESS_EVERY_S = 10.0
NODES = ("plant", "firmware", "host")


# -- the bare loop (its own process) ---------------------------------------


def bare_loop(out: Path, phase_s: float) -> None:
    """Sleep to each deadline of the 10 ms wall grid until SIGTERM; write every lateness.

    Writes ``out`` as JSON: ``samples`` = [[deadline (Unix s), lateness (s)], ...],
    ``skipped``; and ``out.progress`` (n, p99, misses so far) about once a second.
    """
    stop = []
    signal.signal(signal.SIGTERM, lambda signum, frame: stop.append(signum))
    signal.signal(signal.SIGINT, lambda signum, frame: stop.append(signum))
    offset = time.time() - time.monotonic()  # wall = mono + offset, fixed for the run
    k = math.floor((time.monotonic() + offset - phase_s) / PERIOD_S) + 1
    samples: list[tuple[float, float]] = []
    skipped = 0
    progress = out.with_name(out.name + ".progress")
    last_progress = time.monotonic()
    print("ready", flush=True)
    while not stop:
        deadline = k * PERIOD_S + phase_s - offset  # on the monotonic clock
        remaining = deadline - time.monotonic()
        if remaining > 0:
            time.sleep(remaining)
        if stop:
            break
        now = time.monotonic()
        samples.append((deadline + offset, now - deadline))
        k += 1
        behind = math.floor((now + offset - phase_s) / PERIOD_S) + 1 - k
        if behind > CATCH_UP_PERIODS:
            skipped += behind
            k += behind
        if now - last_progress >= 1.0:
            last_progress = now
            write_json(progress, _bare_summary(samples))
    write_json(out, {"phase_s": phase_s, "samples": samples, "skipped": skipped})


def _bare_summary(samples: list[tuple[float, float]]) -> dict[str, Any]:
    p = Percentiles()
    for _, late in samples:
        p.add(late)
    return {
        "period_error_ms": p.summary(),
        "misses": sum(1 for _, late in samples if late > OVERRUN_TOLERANCE_S),
    }


# -- one measured run ------------------------------------------------------


def measure(trigger: str, duration_s: float, out: Path, bare_phase_s: float) -> dict[str, Any]:
    """One ``run --processes`` with the bare loop beside it; the figures of both."""
    out.mkdir(parents=True, exist_ok=True)
    load_before = _loadavg()
    bare_path = out / "bare_loop.json"
    bare = subprocess.Popen(
        [
            sys.executable,
            __file__,
            "--bare-loop-child",
            str(bare_path),
            "--bare-phase-ms",
            str(bare_phase_s * 1e3),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        if bare.stdout is None or bare.stdout.readline().strip() != "ready":
            raise OSError("the bare loop did not start")
        run_dir = out / f"run-{trigger}"
        argv = [
            *self_command(),
            "run",
            "--processes",
            "--trigger",
            trigger,
            "--duration",
            f"{duration_s:g}",
            "--out",
            str(run_dir),
            "--quiet",
            "--no-plots",
        ]
        print(f"[{trigger}] {' '.join(argv[2:])}  + bare 100 Hz loop", flush=True)
        t0 = time.monotonic()
        run = subprocess.Popen(argv)
        next_report = PROGRESS_EVERY_S
        while run.poll() is None:
            time.sleep(0.2)
            elapsed = time.monotonic() - t0
            if elapsed >= next_report:
                next_report += PROGRESS_EVERY_S
                print(
                    f"[{trigger}] {elapsed:5.0f} s  {_progress_line(run_dir, bare_path)}",
                    flush=True,
                )
        if run.returncode != 0:
            raise OSError(
                f"pneubench run --processes --trigger {trigger} failed "
                f"(exit {run.returncode}); see {run_dir}/nodes/*.err"
            )
    finally:
        bare.send_signal(signal.SIGTERM)
        bare.wait(timeout=10)
    m = json.loads((run_dir / "metrics.json").read_text())
    samples = [(d, late) for d, late in json.loads(bare_path.read_text())["samples"]]
    records = read(run_dir / "trace.blf")
    result = analyse(trigger, m, samples, records)
    result["bare_phase_ms"] = bare_phase_s * 1e3
    result["loadavg_before"] = load_before
    result["loadavg_after"] = _loadavg()
    return result


def _loadavg() -> list[float]:
    """1, 5, 15 min load averages: the machine is shared, this says how busy it was."""
    return [round(x, 2) for x in os.getloadavg()]


def _progress_line(run_dir: Path, bare_path: Path) -> str:
    parts = []
    for name in ("plant",):
        try:
            s = json.loads((run_dir / "nodes" / f"{name}.json").read_text())
            pe = s["period_error_ms"] or {}
            rl = s.get("reply_latency_ms") or {}
            parts.append(
                f"plant p99 {pe.get('p99', math.nan):.3f} ms, overruns "
                f"{s['overruns']}, round trip p99 {rl.get('p99', math.nan):.3f} ms"
            )
        except (OSError, ValueError, KeyError, TypeError):
            parts.append("plant: no figures yet")
    try:
        b = json.loads(bare_path.with_name(bare_path.name + ".progress").read_text())
        parts.append(f"bare p99 {b['period_error_ms']['p99']:.3f} ms, misses {b['misses']}")
    except (OSError, ValueError, KeyError, TypeError):
        parts.append("bare: no figures yet")
    return " | ".join(parts)


def _epoch(records: list[Record]) -> float:
    """Scenario time 0: the host's first setpoint goes out at the epoch + SETPOINT_PHASE_S."""
    for r in records:
        if r.can_id == dbc.SETPOINT_ID:
            return round((r.t_s - SETPOINT_PHASE_S) / PERIOD_S) * PERIOD_S
    raise ValueError("the trace holds no SETPOINT frame: the host never ran")


def late_sends(records: list[Record], trigger: str) -> dict[str, list[tuple[float, float]]]:
    """Per node, the frames it sent more than 2 ms after their grid moment: (moment, lateness).

    The trace's stamps are the bus server's, taken as each frame entered the
    bus, so a frame's lateness is its node's wake-up lateness plus its work
    and one hop.  Lateness is taken modulo nothing: a frame more than one
    period late is attributed to the period it lands in.
    """
    grid = {dbc.PLANT_FEEDBACK_ID: ("plant", 0.0), dbc.SETPOINT_ID: ("host", SETPOINT_PHASE_S)}
    if trigger == "timer":
        grid[dbc.VALVE_COMMAND_ID] = ("firmware", TIMER_PHASE_S)
    out: dict[str, list[tuple[float, float]]] = {n: [] for n in NODES}
    fb_t: float | None = None
    for r in records:
        if r.can_id == dbc.PLANT_FEEDBACK_ID:
            fb_t = r.t_s
        if r.can_id == dbc.VALVE_COMMAND_ID and trigger == "frame":
            if fb_t is not None and r.t_s - fb_t > OVERRUN_TOLERANCE_S:
                out["firmware"].append((fb_t, r.t_s - fb_t))
            fb_t = None
            continue
        if r.can_id not in grid:
            continue
        name, phase = grid[r.can_id]
        moment = math.floor((r.t_s - phase) / PERIOD_S) * PERIOD_S + phase
        late = r.t_s - moment
        if late > OVERRUN_TOLERANCE_S:
            out[name].append((moment, late))
    return out


def feedback_on_bus(records: list[Record]) -> dict[str, float | int] | None:
    """PLANT_FEEDBACK's bus stamp minus the plant's deadline: its wake-up, work and one hop."""
    p = Percentiles()
    for r in records:
        if r.can_id == dbc.PLANT_FEEDBACK_ID:
            p.add(r.t_s - math.floor(r.t_s / PERIOD_S) * PERIOD_S)
    return p.summary()


def shared_with_bare(
    events: list[tuple[float, float]], bare_misses: list[tuple[float, float]]
) -> int:
    """How many of ``events`` overlap in time a bare-loop miss (the machine's stall)."""
    n = 0
    for t, late in events:
        if any(b < t + late and t < b + bl for b, bl in bare_misses):
            n += 1
    return n


def analyse(
    trigger: str, m: dict[str, Any], samples: list[tuple[float, float]], records: list[Record]
) -> dict[str, Any]:
    timing = m["timing"]
    t_first, t_last = records[0].t_s, records[-1].t_s
    epoch = _epoch(records)
    span = [(d, late) for d, late in samples if t_first <= d <= t_last]
    bare = Percentiles()  # the nodes' own summary, so both sides round alike
    for _, late in span:
        bare.add(late)
    bare_sum = bare.summary()
    if bare_sum is None:
        raise ValueError("the bare loop has no samples within the run")
    bare_misses = [(d, late) for d, late in span if late > OVERRUN_TOLERANCE_S]
    in_scenario = [(d, late) for d, late in bare_misses if epoch <= d < epoch + m["sim_time_s"]]
    scenario = [r for r in records if epoch <= r.t_s < epoch + m["sim_time_s"]]
    sends = late_sends(scenario, trigger)
    nodes: dict[str, Any] = {}
    for name in NODES:
        t = timing.get(name) or {}
        pe = t.get("period_error_ms")
        stats = (m.get("nodes") or {}).get(name) or {}
        events = sends[name]
        nodes[name] = {
            "period_error_ms": pe,
            "p99_over_bare_p99": (
                round(pe["p99"] / bare_sum["p99"], 2) if pe and bare_sum["p99"] > 0 else None
            ),
            "overruns": t.get("overruns"),
            "skipped_periods": t.get("skipped_periods"),
            "reply_latency_ms": t.get("reply_latency_ms"),
            "late_sends": len(events),
            "late_sends_shared_with_bare_loop": shared_with_bare(events, in_scenario),
            "late_send_times_s": [round(ts - epoch, 3) for ts, _ in events][:50],
            "ticks": stats.get("ticks"),
        }
    plant_rt = (nodes["plant"]["reply_latency_ms"] or {}).get("p99")
    worst_ratio = max((n["p99_over_bare_p99"] or 0.0) for n in nodes.values())
    return {
        "trigger": trigger,
        "duration_s": m["sim_time_s"],
        "wall_time_s": m.get("wall_time_s"),
        "bare_loop": {
            "period_error_ms": bare_sum,
            "misses": len(bare_misses),
            "misses_in_scenario": len(in_scenario),
            "miss_times_s": [round(d - epoch, 3) for d, _ in bare_misses][:50],
        },
        "nodes": nodes,
        "bus_reply_latency_ms": timing.get("bus_reply_latency_ms"),
        "feedback_on_bus_after_deadline_ms": feedback_on_bus(scenario),
        "deadline_misses": m.get("deadline_misses"),
        "within_2mm": m.get("within_2mm"),
        "ise_m2s": m.get("ise_m2s"),
        "max_abs_error_mm": (
            round(m["max_abs_error_m"] * 1e3, 3) if m.get("max_abs_error_m") is not None else None
        ),
        "interrupted": m.get("interrupted"),
        "goals": {
            "period_p99_ratio_max": worst_ratio,
            "period_p99_ratio_ok": worst_ratio <= P99_RATIO_GOAL,
            "round_trip_p99_ms": plant_rt,
            "round_trip_p99_ok": plant_rt is not None and plant_rt <= REPLY_P99_GOAL_MS,
        },
    }


# -- report ----------------------------------------------------------------


def _f(v: Any, fmt: str = "7.3f") -> str:
    return format(v, fmt) if isinstance(v, (int, float)) else format("-", ">" + fmt.split(".")[0])


def print_result(r: dict[str, Any]) -> None:
    b = r["bare_loop"]["period_error_ms"]
    print(
        f"\ntrigger {r['trigger']}: paper-tracking {r['duration_s']:g} s across processes "
        f"(wall {r['wall_time_s']} s), bare 100 Hz loop in the same run"
    )
    print(
        f"  {'period error ms':16s} {'n':>6s} {'p50':>7s} {'p99':>7s} {'max':>7s} "
        f"{'p99/bare':>8s} {'misses':>6s} {'late sends':>10s} {'shared w/ bare':>14s}"
    )
    print(
        f"  {'bare loop':16s} {b['n']:6d} {b['p50']:7.3f} {b['p99']:7.3f} {b['max']:7.3f} "
        f"{1.0:8.2f} {r['bare_loop']['misses']:6d} {'':>10s} {'':>14s}"
    )
    for name, n in r["nodes"].items():
        pe = n["period_error_ms"] or {}
        print(
            f"  {name:16s} {_f(pe.get('n'), '6d')} {_f(pe.get('p50'))} {_f(pe.get('p99'))} "
            f"{_f(pe.get('max'))} {_f(n['p99_over_bare_p99'], '8.2f')} "
            f"{_f(n['overruns'], '6d')} {n['late_sends']:10d} "
            f"{n['late_sends_shared_with_bare_loop']:14d}"
        )
    g = r["goals"]
    print(
        f"  worst node p99 / bare p99 = {g['period_p99_ratio_max']:.2f} "
        f"(goal <= {P99_RATIO_GOAL}: {'met' if g['period_p99_ratio_ok'] else 'NOT met'})"
    )
    pl = r["nodes"]["plant"]["reply_latency_ms"] or {}
    fw = r["nodes"]["firmware"]["reply_latency_ms"] or {}
    bus = r["bus_reply_latency_ms"] or {}
    print(f"  reply latency ms   {'p50':>7s} {'p99':>7s} {'max':>7s}")
    hop = r["feedback_on_bus_after_deadline_ms"] or {}
    for label, s in (
        ("plant round trip", pl),
        ("firmware", fw),
        ("bus (trace)", bus),
        ("feedback on bus*", hop),
    ):
        print(f"  {label:18s} {_f(s.get('p50'))} {_f(s.get('p99'))} {_f(s.get('max'))}")
    print("  * PLANT_FEEDBACK's bus stamp after the plant's deadline (wake-up + work + hop)")
    print(
        f"  round trip p99 = {_f(g['round_trip_p99_ms'], '.3f')} ms "
        f"(goal <= {REPLY_P99_GOAL_MS:g} ms: {'met' if g['round_trip_p99_ok'] else 'NOT met'})"
    )
    per_node = ", ".join(f"{k} {v['overruns']}" for k, v in r["nodes"].items())
    print(
        f"  deadline misses: nodes' overruns {r['deadline_misses']} ({per_node}); "
        f"bare loop {r['bare_loop']['misses']} over the same span "
        f"({r['bare_loop']['misses_in_scenario']} within the scenario)"
    )
    late = sum(n["late_sends"] for n in r["nodes"].values())
    shared = sum(n["late_sends_shared_with_bare_loop"] for n in r["nodes"].values())
    print(
        f"  explained: a miss is a period started > {OVERRUN_TOLERANCE_S * 1e3:g} ms late. "
        f"Of {late} frames sent > 2 ms late (trace), {shared} overlap a bare-loop miss "
        f"(the machine stalled every process), {late - shared} do not"
    )
    print(
        f"    (the bare loop wakes at phase {r['bare_phase_ms']:g} ms only: a shorter stall "
        "at another node's phase is not seen by it; load average "
        f"{r['loadavg_before']} before, {r['loadavg_after']} after)"
    )
    for name, n in r["nodes"].items():
        if "overruns_note" in n:
            print(f"  note: {name} overruns {n['overruns_note']}")
    print(
        f"  closed loop: within 2 mm {r['within_2mm']}, ISE {r['ise_m2s']} m^2 s, "
        f"max |e| {r['max_abs_error_mm']} mm"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--duration", type=float, default=60.0, metavar="S", help="seconds of each run (default 60)"
    )
    ap.add_argument(
        "--trigger",
        choices=("frame", "timer", "both"),
        default="frame",
        help="firmware trigger (default frame; both: one run each)",
    )
    ap.add_argument(
        "--bare-phase-ms",
        type=float,
        default=0.0,
        metavar="MS",
        help="the bare loop's phase in the 10 ms grid (default 0, the plant's)",
    )
    ap.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="DIR",
        help="keep the runs here (default: a temporary directory)",
    )
    ap.add_argument("--json", type=Path, default=None, metavar="FILE")
    ap.add_argument("--bare-loop-child", type=Path, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.bare_loop_child is not None:
        bare_loop(args.bare_loop_child, args.bare_phase_ms / 1e3)
        return
    if args.duration <= 0:
        ap.error(f"--duration must be > 0, got {args.duration:g}")
    if not 0 <= args.bare_phase_ms < PERIOD_S * 1e3:
        ap.error(f"--bare-phase-ms must be within 0..10, got {args.bare_phase_ms:g}")
    triggers = ("frame", "timer") if args.trigger == "both" else (args.trigger,)
    results = []
    with tempfile.TemporaryDirectory(prefix="pneubench-rt-") as tmp:
        out = args.out if args.out is not None else Path(tmp)
        for trig in triggers:
            r = measure(trig, args.duration, out / trig, args.bare_phase_ms / 1e3)
            print_result(r)
            results.append(r)
    if args.json:
        write_json(args.json, {"bare_phase_ms": args.bare_phase_ms, "runs": results})


if __name__ == "__main__":
    main()
