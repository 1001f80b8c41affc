"""Real time across processes on a busy machine: with and without a CPU hog, with and without
the scheduling, and without the privileges; a bare 100 Hz loop beside every run.

Issue 25's goals, measured in one run of this script.  For each *load* (no hog, then a hog
of ``--hog`` busy processes at nice 0, ``python -c 'while True: pass'``, started and
stopped here) and each *condition*:

- ``fifo``: ``--sched fifo`` (the default: SCHED_FIFO where granted, memory locked, the
  collector out of the ticks);
- ``off``: ``--sched off`` (nothing asked: the bench as it was before);
- ``unprivileged``: ``--sched fifo`` with CAP_SYS_NICE and CAP_IPC_LOCK dropped
  (``capsh --drop=...``: root without the privileges real time needs; run as a user
  without them, this script's ``fifo`` is the same condition);
- ``peers``: ``--sched fifo`` on the ``peers`` bus (host/interfaces/peers.py: UDP on
  127.0.0.1 between the node processes, no relay process), where the others run on
  python-can-remote's server: what the relay costs the reply latency;

it runs:

1. ``pneubench run --processes`` paper-tracking, ``--duration`` s (default 60) with
   ``--trigger`` (default frame: the reply goal is feedback in, command out; the timer
   trigger waits for its +3 ms timer by design), and beside it, for the same time, a
   bare 100 Hz sleep loop at the same scheduling (its own process, no bus, no work: what
   the machine alone does to a sleeping process then).  Figures: period error p99 per
   node and of the bare loop; deadline misses in the scenario with their causes and
   side; late frames (those that reached a node late, and those only late on the bus) by
   side; rejected frames; the verdict; the reply latency p99 three ways (the plant's
   round trip through the relay and the firmware, the firmware's own from the position's
   arrival to its command, and the bus's view from the relay's stamps); the load average
   before and after; the CPU time the hypervisor took (steal).
2. ``pneubench learn --processes --scenario fast-cycle --trials`` ``--learn-trials``
   (default 50; 0: none): the trials the bench disturbed, those it froze, those the
   firmware froze by itself, and the learning curve against the lock-step one (run once
   here): for each undisturbed trial ``j``, its RMS error over the lock-step RMS of the
   trial with as many updates before it (``u_j`` = ``j`` minus the frozen trials before
   ``j``: a frozen trial replays the stored one, so the curve shifts, it does not bend).

Usage: python benchmarks/realtime.py [--duration 60] [--trigger frame|timer] [--hog 2]
       [--conditions fifo,off,unprivileged] [--loads none,hog] [--learn-trials 50]
       [--out DIR] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from host.base.jsonfile import write_json  # noqa: E402
from host.bench.processes import self_command  # noqa: E402
from host.nodes.realtime import OVERRUN_TOLERANCE_S, PERIOD_S, Percentiles  # noqa: E402
from host.nodes.sched import SchedRequest, kernel_preemption, request  # noqa: E402

CATCH_UP_PERIODS = 10
CONDITIONS = ("fifo", "off", "unprivileged", "peers")
LOADS = ("none", "hog")
GOAL_P99_MS = 1.0
GOAL_REPLY_P99_MS = 1.0
GOAL_CURVE = 0.10
CURVE_FROM = 20
"""The learning curve is held to the lock-step one from this trial on (HORIZON)."""
DROP = ("capsh", "--drop=cap_sys_nice,cap_ipc_lock", "--", "-c", 'exec "$0" "$@"')
"""Runs its command as this user without the privileges real time needs."""


# -- the bare loop (its own process) ---------------------------------------


def bare_loop(out: Path, sched: str) -> None:
    """Sleep to each deadline of the 10 ms wall grid until SIGTERM; write every lateness."""
    stop: list[int] = []
    signal.signal(signal.SIGTERM, lambda signum, frame: stop.append(signum))
    signal.signal(signal.SIGINT, lambda signum, frame: stop.append(signum))
    granted = request(SchedRequest(sched)) if sched != "off" else None
    offset = time.time() - time.monotonic()
    k = math.floor((time.monotonic() + offset) / PERIOD_S) + 1
    samples: list[tuple[float, float]] = []
    print("ready", flush=True)
    while not stop:
        deadline = k * PERIOD_S - offset
        remaining = deadline - time.monotonic()
        if remaining > 0:
            time.sleep(remaining)
        if stop:
            break
        now = time.monotonic()
        samples.append((deadline + offset, now - deadline))
        k += 1
        behind = math.floor((now + offset) / PERIOD_S) + 1 - k
        if behind > CATCH_UP_PERIODS:
            k += behind
    write_json(out, {"samples": samples, "sched": granted.note() if granted else "off"})


class Bare:
    """The bare loop beside a run, at the run's scheduling and privileges."""

    def __init__(self, out: Path, sched: str, prefix: tuple[str, ...]) -> None:
        self.path = out
        argv = [
            *prefix,
            sys.executable,
            __file__,
            "--bare-loop-child",
            str(out),
            "--bare-sched",
            sched,
        ]
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, text=True)
        assert self.proc.stdout is not None
        if self.proc.stdout.readline().strip() != "ready":
            raise OSError("the bare loop did not start")

    def stop(self) -> dict[str, Any]:
        self.proc.send_signal(signal.SIGTERM)
        self.proc.wait(timeout=30)
        return json.loads(self.path.read_text())


def bare_figures(bare: dict[str, Any], t0: float, t1: float) -> dict[str, Any]:
    p = Percentiles()
    misses = 0
    for d, late in bare["samples"]:
        if t0 <= d < t1:
            p.add(late)
            misses += late > OVERRUN_TOLERANCE_S
    return {"period_error_ms": p.summary(), "misses": misses, "sched": bare["sched"]}


# -- the hog ---------------------------------------------------------------


class Hog:
    """``n`` busy processes at nice 0 (``python -c 'while True: pass'``), stopped on exit."""

    def __init__(self, n: int) -> None:
        self.procs = [
            subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)
        ]

    def stop(self) -> None:
        for p in self.procs:
            p.kill()
        for p in self.procs:
            p.wait()


def _load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def _steal() -> float | None:
    """The machine's steal so far (s, all CPUs, /proc/stat), None where unknown."""
    try:
        with open("/proc/stat") as f:
            return int(f.readline().split()[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


def _steal_delta(steal0: float | None) -> float | None:
    steal1 = _steal()
    return round(steal1 - steal0, 2) if steal0 is not None and steal1 is not None else None


# -- one paper-tracking run ------------------------------------------------


def measure_run(condition: str, trigger: str, duration_s: float, out: Path) -> dict[str, Any]:
    out.mkdir(parents=True, exist_ok=True)
    sched = "off" if condition == "off" else "fifo"
    prefix = DROP if condition == "unprivileged" and os.geteuid() == 0 else ()
    load_before = _load()
    bare = Bare(out / "bare_loop.json", sched, prefix)
    run_dir = out / "run"
    bus = ["-i", "peers", "-c", str(out / "peers")] if condition == "peers" else []
    argv = [
        *prefix,
        *self_command(
            "run", "--processes", "--scenario", "paper-tracking", "--trigger", trigger,
            "--duration", f"{duration_s:g}", "--sched", sched, "--out", str(run_dir),
            "--quiet", "--no-plots", *bus,
        ),
    ]  # fmt: skip
    t_start = time.time()
    try:
        r = subprocess.run(argv, capture_output=True, text=True, timeout=duration_s + 600)
    finally:
        bare_data = bare.stop()
    m = json.loads((run_dir / "metrics.json").read_text())
    epoch = _epoch_of(run_dir)
    return {
        "condition": condition,
        "exit_status": r.returncode,
        "wall_s": round(time.time() - t_start, 1),
        "load_before": load_before,
        "load_after": _load(),
        **run_figures(m),
        "bare_loop": bare_figures(bare_data, epoch, epoch + m.get("sim_time_s", duration_s)),
    }


def _epoch_of(run_dir: Path) -> float:
    """Scenario time 0 of a process run: the plant's epoch in its figures."""
    plant = json.loads((run_dir / "nodes" / "plant.json").read_text())
    return float(plant.get("epoch") or 0.0)


def run_figures(m: dict[str, Any]) -> dict[str, Any]:
    t = m["timing"]
    nodes = {}
    for name in ("plant", "firmware", "host"):
        n = t.get(name) or {}
        nodes[name] = {
            "period_error_ms": n.get("period_error_ms"),
            "not_scheduled_ms": n.get("not_scheduled_ms"),
            "overruns_in_scenario": n.get("overruns_in_scenario"),
            "overrun_causes": n.get("overrun_causes"),
            "missed_by": n.get("missed_by"),
            "first_miss": n.get("first_miss"),
        }
    sides = t.get("sides") or {}
    by_side = {
        side: {
            "reached_a_node": v["reached_a_node"],
            "bus_only": v["late_frames"] - v["reached_a_node"],
        }
        for side, v in sides.items()
    }
    fw = m["nodes"].get("firmware") or {}
    plant = m["nodes"].get("plant") or {}
    rejected = sum((fw.get("rejected") or {}).values()) + sum(
        (plant.get("rejected") or {}).values()
    )
    return {
        "scheduling": (m.get("scheduling") or {}).get("note"),
        "real_time": (m.get("scheduling") or {}).get("real_time"),
        "nodes": nodes,
        "deadline_misses": m.get("deadline_misses"),
        "missed_by": t.get("missed_by"),
        "late_frames_by_side": by_side,
        "late_frames_reached_a_node": sum(v["reached_a_node"] for v in sides.values()),
        "rejected_frames": rejected,
        "verdict": m.get("verdict"),
        "clean": m.get("clean"),
        "problems": m.get("problems"),
        "reply_ms": {
            "plant_round_trip": (t.get("plant") or {}).get("reply_latency_ms"),
            "firmware_own": (t.get("firmware") or {}).get("reply_latency_ms"),
            "bus_view": t.get("bus_reply_latency_ms"),
        },
        "steal_s": (m.get("machine") or {}).get("steal_s"),
        "start_up_s": m.get("start_up_s"),
    }


# -- one learning run ------------------------------------------------------


def measure_learn(
    condition: str, trials: int, out: Path, lockstep: dict[str, Any]
) -> dict[str, Any]:
    sched = "off" if condition == "off" else "fifo"
    prefix = DROP if condition == "unprivileged" and os.geteuid() == 0 else ()
    bus = ["-i", "peers", "-c", str(out / "peers")] if condition == "peers" else []
    argv = [
        *prefix,
        *self_command(
            "learn", "--processes", "--scenario", "fast-cycle", "--trials", str(trials),
            "--sched", sched, "--out", str(out), "--quiet", *bus,
        ),
    ]  # fmt: skip
    load_before = _load()
    steal0 = _steal()
    r = subprocess.run(argv, capture_output=True, text=True, timeout=trials * 10 + 600)
    report = json.loads((out / "learn.json").read_text())
    bench = report["bench"] or {}
    return {
        "condition": condition,
        "exit_status": r.returncode,
        "load_before": load_before,
        "load_after": _load(),
        "scheduling": bench.get("scheduling"),
        "disturbed_fraction": bench.get("disturbed_fraction"),
        "disturbed_trials": bench.get("disturbed_trials"),
        "frozen_by_bench": bench.get("frozen_by_bench"),
        "frozen_by_firmware": bench.get("frozen_by_firmware"),
        "steal_s": _steal_delta(steal0),
        "curve": compare_curves(report, bench.get("disturbed_trials") or [], lockstep),
    }


def updates_before(trials: int, firmware_trials: int, frozen: list[int]) -> list[int]:
    """Per trial, how many stored-trial updates the firmware had made before it.

    The firmware's first trial is the bench's trial ``trials - firmware_trials`` (in
    lock-step it is in READY at tick 0 and starts learning from trial 1); each trial it
    ran and did not freeze updated the stored trial at its end.
    """
    first = trials - firmware_trials
    out, n = [], 0
    for j in range(trials):
        out.append(n)
        if j >= first and j not in frozen:
            n += 1
    return out


def compare_curves(
    report: dict[str, Any], disturbed: list[int], lockstep: dict[str, Any]
) -> dict[str, Any]:
    """Each undisturbed trial's RMS over the lock-step RMS at the same number of updates.

    A frozen trial replays the stored one, so the learning curve of a run with frozen
    trials is the lock-step one shifted, not bent: trial ``j`` is set against the
    lock-step trial with as many updates before it.  Trial 0 (the start, before any
    learning, whose first periods differ with the start-up) is left out.  The goal is
    judged from trial :data:`CURVE_FROM` on, as the learning goals' growth check is: the
    transient before it depends on whether the firmware learned from trial 0 (across
    processes it is in RUN at tick 0, having had the setpoint 6 ms before its tick; in
    lock-step it starts learning from trial 1), not on real time.
    """
    rms, ls_rms = report["rms_error_m"], lockstep["rms_error_m"]
    mine = updates_before(len(rms), report["firmware_learning"]["trials"], report["frozen_trials"])
    theirs = updates_before(
        len(ls_rms), lockstep["firmware_learning"]["trials"], lockstep["frozen_trials"]
    )
    at = {}
    for i, u in enumerate(theirs):
        at.setdefault(u, i)
    ratios = []
    for j, v in enumerate(rms):
        i = at.get(mine[j])
        if j == 0 or j in disturbed or i is None or ls_rms[i] <= 0:
            continue
        ratios.append((j, v / ls_rms[i]))
    if not ratios:
        return {"compared": 0}
    dev = [abs(r - 1.0) for _, r in ratios]
    worst = max(ratios, key=lambda jr: abs(jr[1] - 1.0))
    tail = [r for j, r in ratios if j >= len(rms) - 10]
    judged = [abs(r - 1.0) for j, r in ratios if j >= CURVE_FROM]
    return {
        "compared": len(ratios),
        "median_abs_dev": round(statistics.median(dev), 4),
        "worst_abs_dev": round(abs(worst[1] - 1.0), 4),
        "worst_trial": worst[0],
        "worst_abs_dev_from_20": round(max(judged), 4) if judged else None,
        "last10_ratio": round(statistics.mean(tail), 4) if tail else None,
        "within_goal": bool(judged) and max(judged) <= GOAL_CURVE,
    }


# -- report ----------------------------------------------------------------


def _f(v: Any, fmt: str = ".3f") -> str:
    return format(v, fmt) if isinstance(v, (int, float)) else "-"


def print_run(load: str, r: dict[str, Any]) -> None:
    print(
        f"\n[{load} / {r['condition']}] paper-tracking, exit {r['exit_status']}, verdict "
        f"{r['verdict']}, load {r['load_before']} -> {r['load_after']}, steal {r['steal_s']} s"
    )
    print(f"  scheduling: {r['scheduling']}")
    b = r["bare_loop"]
    bp = b["period_error_ms"] or {}
    print(f"  {'period error ms':18s} {'p50':>7s} {'p99':>7s} {'max':>8s}  misses (causes)")
    print(
        f"  {'bare loop':18s} {_f(bp.get('p50'), '7.3f')} {_f(bp.get('p99'), '7.3f')} "
        f"{_f(bp.get('max'), '8.2f')}  {b['misses']}  ({b['sched']})"
    )
    for name, n in r["nodes"].items():
        pe = n["period_error_ms"] or {}
        print(
            f"  {name:18s} {_f(pe.get('p50'), '7.3f')} {_f(pe.get('p99'), '7.3f')} "
            f"{_f(pe.get('max'), '8.2f')}  {n['overruns_in_scenario']}  ({n['overrun_causes']})"
        )
    print(
        f"  deadline misses {r['deadline_misses']}; late frames reaching a node "
        f"{r['late_frames_reached_a_node']}, by side {r['late_frames_by_side']}; rejected "
        f"{r['rejected_frames']}; missed by {r['missed_by']}"
    )
    rp = r["reply_ms"]
    print(
        "  reply p50/p99 ms: plant round trip "
        + " / ".join(_f((rp["plant_round_trip"] or {}).get(k)) for k in ("p50", "p99"))
        + ", firmware's own "
        + " / ".join(_f((rp["firmware_own"] or {}).get(k)) for k in ("p50", "p99"))
        + ", bus view "
        + " / ".join(_f((rp["bus_view"] or {}).get(k)) for k in ("p50", "p99"))
    )
    worst = max(((n["period_error_ms"] or {}).get("p99") or math.inf) for n in r["nodes"].values())
    rt = (rp["plant_round_trip"] or {}).get("p99")
    goals = [
        ("period p99 <= 1 ms", worst <= GOAL_P99_MS),
        ("0 deadline misses", r["deadline_misses"] == 0),
        (
            "0 late or rejected frames",
            r["late_frames_reached_a_node"] == 0 and not r["rejected_frames"],
        ),
        ("clean PASS", str(r["verdict"]).lower() == "pass"),
        ("round trip p99 <= 1 ms", rt is not None and rt <= GOAL_REPLY_P99_MS),
    ]
    print("  goals: " + "; ".join(f"{g} {'met' if ok else 'NOT met'}" for g, ok in goals))


def print_learn(load: str, r: dict[str, Any]) -> None:
    c = r["curve"]
    frac = r["disturbed_fraction"]
    print(
        f"\n[{load} / {r['condition']}] learn --processes fast-cycle: disturbed "
        f"{_f(frac * 100 if frac is not None else None, '.0f')} % "
        f"of trials; frozen by the bench {len(r['frozen_by_bench'] or [])}, by the firmware "
        f"{len(r['frozen_by_firmware'] or [])}; load {r['load_before']} -> {r['load_after']}"
    )
    print(f"  scheduling: {r['scheduling']}")
    print(
        f"  curve vs lock-step on {c.get('compared')} undisturbed trials: median |dev| "
        f"{_f(c.get('median_abs_dev'), '.1%')}, worst {_f(c.get('worst_abs_dev'), '.1%')} "
        f"(trial {c.get('worst_trial')}), worst from trial {CURVE_FROM} "
        f"{_f(c.get('worst_abs_dev_from_20'), '.1%')}, last 10 ratio "
        f"{_f(c.get('last10_ratio'), '.3f')}; within {GOAL_CURVE:.0%} from trial {CURVE_FROM}: "
        f"{'met' if c.get('within_goal') else 'NOT met'}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, metavar="S")
    ap.add_argument("--trigger", choices=("frame", "timer"), default="frame")
    ap.add_argument("--hog", type=int, default=2, metavar="N", help="busy processes (default 2)")
    ap.add_argument("--conditions", default=",".join(CONDITIONS))
    ap.add_argument("--loads", default=",".join(LOADS))
    ap.add_argument("--learn-trials", type=int, default=50, metavar="N")
    ap.add_argument("--out", type=Path, default=None, metavar="DIR")
    ap.add_argument("--json", type=Path, default=None, metavar="FILE")
    ap.add_argument("--bare-loop-child", type=Path, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--bare-sched", default="fifo", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.bare_loop_child is not None:
        bare_loop(args.bare_loop_child, args.bare_sched)
        return
    conditions = [c for c in args.conditions.split(",") if c]
    loads = [x for x in args.loads.split(",") if x]
    if not set(conditions) <= set(CONDITIONS) or not set(loads) <= set(LOADS):
        ap.error(f"--conditions from {CONDITIONS}, --loads from {LOADS}")
    if "unprivileged" in conditions and os.geteuid() == 0 and shutil.which("capsh") is None:
        ap.error("the unprivileged condition needs capsh (Debian: libcap2-bin) as root")
    results: dict[str, Any] = {
        "command": " ".join(["python", "benchmarks/realtime.py", *sys.argv[1:]]),
        "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "cpus": os.cpu_count(),
        "kernel_preemption": kernel_preemption(),
        "trigger": args.trigger,
        "hog": args.hog,
        "duration_s": args.duration,
        "learn_trials": args.learn_trials,
        "runs": [],
        "learn": [],
    }

    def keep() -> None:  # after every measurement: a crash or a kill keeps what was measured
        if args.json:
            write_json(args.json, results)

    with tempfile.TemporaryDirectory(prefix="pneubench-rt-") as tmp:
        out = args.out if args.out is not None else Path(tmp)
        lockstep: dict[str, Any] = {}
        if args.learn_trials:
            subprocess.run(
                self_command("learn", "--scenario", "fast-cycle", "--trials",
                             str(args.learn_trials), "--out", str(out / "learn-lockstep"),
                             "--quiet"),
                capture_output=True, timeout=3600,
            )  # fmt: skip
            lockstep = json.loads((out / "learn-lockstep" / "learn.json").read_text())
            results["lockstep_rms_m"] = lockstep["rms_error_m"]
        for load in loads:
            hog = Hog(args.hog) if load == "hog" else None
            try:
                for cond in conditions:
                    print(f"[{load} / {cond}] paper-tracking {args.duration:g} s ...", flush=True)
                    r = measure_run(cond, args.trigger, args.duration, out / load / cond)
                    r["load"] = load
                    print_run(load, r)
                    results["runs"].append(r)
                    keep()
                    if args.learn_trials:
                        print(f"[{load} / {cond}] learn {args.learn_trials} trials ...", flush=True)
                        lr = measure_learn(
                            cond, args.learn_trials, out / load / f"{cond}-learn", lockstep
                        )
                        lr["load"] = load
                        print_learn(load, lr)
                        results["learn"].append(lr)
                        keep()
            finally:
                if hog is not None:
                    hog.stop()
    results["finished"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    keep()


if __name__ == "__main__":
    main()
