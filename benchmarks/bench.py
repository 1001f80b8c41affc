"""Bench speed: the lock-step run against the bare pure-Python plant, measured side by side.

On ``paper-tracking`` (2000 ticks, lock-step, BLF trace, plots off), in one
run, ``--repeat`` rounds interleaved, medians:

- **fast run**: ``host.bench.lockstep.run`` on the fast path (compiled plant,
  zero-copy ``inprocess`` bus, the recorder's BLF writer), as ``pneubench
  run`` runs a long scenario, and **fast run, pure plant**, as it runs this
  one (``sim_bridge.compiled.WORTH_TICKS``);
- **reference run**: the pure-Python plant on python-can's ``virtual`` bus
  (what the bench was before);
- **bare pure-Python plant**: the reference plant stepped with the run's own
  valve voltages, no bus, no firmware, no logging (the issue's yardstick);
- **bare compiled plant**: the same, compiled;
- **firmware alone**: ``FirmwareNode.tick`` on an in-memory driver, fed the
  run's own SETPOINT and PLANT_FEEDBACK frames;
- **fast run, C firmware** and **C firmware alone**: the same two with the C
  firmware (``--firmware c``, firmware_c.binding.CFirmwareNode), side by side with
  the Python firmware's (issue 17), when the C is built here;
- **bus floor**: what the frames of a tick cost on the ``inprocess`` bus
  and nothing else (:func:`bus_floor`): the least any design that keeps
  every node on python-can's bus API pays per tick;
- **where a fast tick goes**: one more fast run with timers around the
  plant's step, the firmware's tick and the firmware's CAN driver calls
  (bus work, counted as overhead): plant, firmware, and everything else (bus,
  codec, E2E, logging, the loop), as shares of the tick.

Goals (issue 13), each printed with its figure: the fast run at least 3x
faster per tick than the bare pure-Python plant; everything that is neither
the plant's step nor the firmware's at most 25 % of a tick.  Every figure is
printed with its realtime factor (10 ms of simulated time over the wall time
of a tick) and the load average when it was measured.

``--first-run`` also times ``pneubench run`` as whole processes after a
fresh install (:func:`first_runs`): the first run on an empty numba cache
(the pure plant, while the compile runs in the background), when the cache
was ready, the next run on it, and a run that waits for the compile
(``--plant compiled``, the first run as it was before).  Goal: the first run
at most 10 s.

Usage: python benchmarks/bench.py [--repeat 5] [--first-run] [--json FILE]
"""

from __future__ import annotations

import argparse
import cProfile
import io
import os
import pstats
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import can  # noqa: E402

import dbc  # noqa: E402
from firmware_model.hal import CanFrame, MemoryDriver  # noqa: E402
from firmware_model.node import FirmwareNode  # noqa: E402
from host.analysis import metrics  # noqa: E402
from host.analysis.trace import Record, read  # noqa: E402
from host.base.jsonfile import write_json  # noqa: E402
from host.bench.lockstep import BenchOptions, reference_path, run  # noqa: E402
from host.nodes.hal import PythonCanDriver  # noqa: E402
from host.scenarios.scenario import Scenario, initial_params, load  # noqa: E402
from sim_bridge.params import PlantParams  # noqa: E402
from sim_bridge.plant import Plant  # noqa: E402

SCENARIO = "paper-tracking"
PERIOD_US = dbc.PERIOD_S * 1e6
SPEED_GOAL = 3.0
"""The fast run's tick at least this many times faster than the bare pure-Python plant's."""
OVERHEAD_GOAL = 0.25
"""Bus, codec, E2E, logging and loop: at most this share of a fast tick."""
FIRST_RUN_GOAL_S = 10.0
"""The first ``pneubench run`` after an install, whole process, at most this long."""


def load_average() -> float:
    return os.getloadavg()[0]


def timed(f: Callable[[], Any]) -> tuple[float, float, Any]:
    """(wall seconds, 1-minute load average after, result) of ``f()``."""
    t0 = time.perf_counter()
    result = f()
    return time.perf_counter() - t0, load_average(), result


def bench_run(
    sc: Scenario, out: Path, *, reference: bool, firmware: str = "python", plant: str = "compiled"
) -> Any:
    opts = BenchOptions(scenario=sc, out_dir=out, plots=False, plant=plant, firmware=firmware)
    return run(reference_path(opts) if reference else opts)


def bare_plant(sc: Scenario, voltages: list[float], implementation: str) -> float:
    plant = Plant(PlantParams.from_mapping(dict(sc.plant)), implementation=implementation)
    step = plant.step
    t0 = time.perf_counter()
    for v in voltages:
        step(v)
    return time.perf_counter() - t0


def firmware_inputs(records: list[Record]) -> list[list[CanFrame]]:
    """The SETPOINT and PLANT_FEEDBACK frames of each tick, in bus order."""
    ticks: dict[int, list[CanFrame]] = {}
    for r in records:
        if r.can_id in (dbc.SETPOINT_ID, dbc.PLANT_FEEDBACK_ID):
            ticks.setdefault(round(r.t_s / dbc.PERIOD_S), []).append(CanFrame(r.can_id, r.data))
    return [ticks[k] for k in sorted(ticks)]


def firmware_alone(sc: Scenario, inputs: list[list[CanFrame]], make: Any = FirmwareNode) -> float:
    drv = MemoryDriver()
    node = make(drv, params=initial_params(sc))
    tick = node.tick
    t0 = time.perf_counter()
    for frames in inputs:
        drv.rx = list(frames)
        tick()
        drv.tx.clear()
    return time.perf_counter() - t0


def bus_floor(frames_per_tick: float, members: int, n: int = 20000) -> float:
    """Seconds per tick of the least a frame costs on this bench's bus, nothing else done.

    Per frame: a ``can.Message`` built, sent on the zero-copy ``inprocess``
    channel, and received by each of the ``members - 1`` other connections
    (as the host, plant and firmware nodes are); no codec, no E2E, no
    trace.  The floor that any node written against python-can's bus API
    pays, however fast the rest is made.
    """
    from host.bench.lockstep import private_bus

    config = private_bus()
    buses = [can.Bus(**config) for _ in range(members)]
    sender, receivers = buses[0], buses[1:]
    make = can.Message
    data = bytes(8)
    try:
        t0 = time.perf_counter()
        for i in range(n):
            sender.send(make(timestamp=i * 1e-3, arbitration_id=0x100, data=data,
                             is_extended_id=False))  # fmt: skip
            for bus in receivers:
                bus.recv(timeout=0)
        wall = time.perf_counter() - t0
    finally:
        for bus in buses:
            bus.shutdown()
    return wall / n * frames_per_tick


class _Timers:
    """Timers around the plant's step, the firmware's tick and its driver's calls (bus work)."""

    def __init__(self) -> None:
        self.plant = self.firmware = self.driver = 0
        self._saved: list[tuple[type, str, Any]] = []

    def _wrap(self, cls: type, name: str, counter: str) -> None:
        original = getattr(cls, name)
        clock = time.perf_counter_ns

        def timed_call(*args: Any, **kwargs: Any) -> Any:
            t = clock()
            try:
                return original(*args, **kwargs)
            finally:
                setattr(self, counter, getattr(self, counter) + clock() - t)

        self._saved.append((cls, name, original))
        setattr(cls, name, timed_call)

    def __enter__(self) -> _Timers:
        self._wrap(Plant, "step", "plant")
        self._wrap(FirmwareNode, "tick", "firmware")
        self._wrap(PythonCanDriver, "receive", "driver")
        self._wrap(PythonCanDriver, "send", "driver")
        return self

    def __exit__(self, *exc: object) -> None:
        for cls, name, original in self._saved:
            setattr(cls, name, original)


FIRST_RUNS = (
    "first run (empty cache)",
    "background compile",
    "--plant compiled, cache",
    "--plant compiled, empty cache",
)


def first_runs(tmp: Path) -> dict[str, float]:
    """Whole-process wall times of ``pneubench run`` after a fresh install, in seconds.

    The first run on an empty numba cache (``--plant auto``: paper-tracking
    is too short to want the compiled plant, so the pure one, no numba); the
    background compile a longer run would start (its process started here,
    timed until the cache is ready); a run with the compiled plant on that
    cache; and one that waits for the compile (``--plant compiled`` on an
    empty cache of its own: the first run as it was before).
    """
    from sim_bridge import compiled
    from sim_bridge.plant import DEFAULT_METHOD

    def pneubench(cache: Path, name: str, *extra: str) -> float:
        t0 = time.perf_counter()
        subprocess.run(
            [sys.executable, "-m", "host", "run", "--out", str(tmp / name), "--quiet", *extra],
            env={**os.environ, "NUMBA_CACHE_DIR": str(cache)}, check=True,
            cwd=Path(__file__).resolve().parent.parent,
        )  # fmt: skip
        return time.perf_counter() - t0

    cache = tmp / "numba-cache"
    walls: list[float] = []
    loads: list[float] = []
    walls.append(pneubench(cache, "first"))
    loads.append(load_average())
    saved = os.environ.get("NUMBA_CACHE_DIR")
    os.environ["NUMBA_CACHE_DIR"] = str(cache)  # the cache's paths here and the child's
    try:
        t0 = time.perf_counter()
        pid = compiled.compile_in_background(DEFAULT_METHOD)
        if pid is None:
            raise SystemExit(f"another process is compiling in {cache}")
        _, status = os.waitpid(pid, 0)  # the compile, in a process of its own
        walls.append(time.perf_counter() - t0)
        if os.waitstatus_to_exitcode(status) != 0 or not compiled.ready(DEFAULT_METHOD):
            raise SystemExit(f"the compile failed: {compiled.log_file(DEFAULT_METHOD)}")
    finally:
        if saved is None:
            del os.environ["NUMBA_CACHE_DIR"]
        else:
            os.environ["NUMBA_CACHE_DIR"] = saved
    loads.append(load_average())
    walls.append(pneubench(cache, "second", "--plant", "compiled"))
    loads.append(load_average())
    walls.append(pneubench(tmp / "numba-cache-2", "waits", "--plant", "compiled"))
    loads.append(load_average())
    out: dict[str, float] = {}
    for label, wall, load_avg in zip(FIRST_RUNS, walls, loads, strict=True):
        out[label] = round(wall, 2)
        out[f"{label} load"] = load_avg
    return out


def parse_args() -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--first-run", action="store_true", help="also time whole first runs")
    ap.add_argument("--json", type=Path, default=None)
    return ap.parse_args()


@dataclass
class RunInputs:
    """What the measured rounds replay, taken from one warm fast run's trace."""

    voltages: list[float]
    """The valve voltages of the run, one per plant step."""
    inputs: list[list[CanFrame]]
    """The firmware's input frames, per tick."""
    frames_per_tick: float


@dataclass
class Measured:
    """Everything the rounds, the instrumented run and the profiled run measured."""

    n: int
    """Ticks of the scenario."""
    run_inputs: RunInputs
    walls: dict[str, list[float]]
    loads: dict[str, list[float]]
    timers: _Timers
    loop_s: float
    """The instrumented run's loop wall time."""
    load_inst: float
    prof: cProfile.Profile
    firsts: dict[str, float]


@dataclass
class Figures:
    """The figures derived from :class:`Measured`: per tick, the breakdown, the goals."""

    per_tick: dict[str, float]
    load_med: dict[str, float]
    labels: dict[str, str]
    tick_us: float
    plant_us: float
    fw_us: float
    other_us: float
    speed: float
    share: float
    budget: float


def warm_up(sc: Scenario, tmp: Path) -> RunInputs:
    """One fast and one reference run (numba's cache loaded); the fast run's inputs."""
    first = bench_run(sc, tmp / "warm-fast", reference=False)
    bench_run(sc, tmp / "warm-reference", reference=True)
    records = read(first.trace_path)
    series = metrics.decode(records)
    voltages = [0.0 if v != v else v for v in series.valve_v][:-1]
    return RunInputs(voltages, firmware_inputs(records), len(records) / sc.n_ticks)


def rounds_of(
    sc: Scenario, tmp: Path, run_inputs: RunInputs, c_node: Any
) -> list[tuple[str, Callable[[int], Any]]]:
    """The measured rounds, by key; ``c_node`` the C firmware's node class, or None."""
    voltages, inputs = run_inputs.voltages, run_inputs.inputs
    rounds: list[tuple[str, Callable[[int], Any]]] = [
        ("fast", lambda i: bench_run(sc, tmp / f"fast{i}", reference=False)),
        ("fast_pure", lambda i: bench_run(sc, tmp / f"fp{i}", reference=False, plant="pure")),
        ("reference", lambda i: bench_run(sc, tmp / f"ref{i}", reference=True)),
        ("pure", lambda i: bare_plant(sc, voltages, "pure")),
        ("compiled", lambda i: bare_plant(sc, voltages, "compiled")),
        ("fw", lambda i: firmware_alone(sc, inputs)),
        ("floor", lambda i: bus_floor(run_inputs.frames_per_tick, 3)),
    ]
    if c_node is not None:
        rounds += [
            ("fast_c", lambda i: bench_run(sc, tmp / f"c{i}", reference=False, firmware="c")),
            ("fw_c", lambda i: firmware_alone(sc, inputs, c_node)),
        ]
    return rounds


TIMED_ALONE = ("pure", "compiled", "fw", "fw_c", "floor")
"""Rounds that time themselves (their result is the wall time): the rest are timed whole."""


def interleave(
    rounds: list[tuple[str, Callable[[int], Any]]], repeat: int
) -> tuple[dict[str, list[float]], dict[str, list[float]]]:
    """(walls, load averages) per key of ``repeat`` interleaved rounds of every key."""
    walls: dict[str, list[float]] = {k: [] for k, _ in rounds}
    loads: dict[str, list[float]] = {k: [] for k in walls}
    for i in range(repeat):
        for key, f in rounds:
            wall, load_avg, result = timed(lambda f=f, i=i: f(i))
            walls[key].append(result if key in TIMED_ALONE else wall)
            loads[key].append(load_avg)
    return walls, loads


def measure(sc: Scenario, repeat: int, c_node: Any, first_run: bool) -> Measured:
    """The interleaved rounds, one instrumented fast run, one profiled, the first runs."""
    with tempfile.TemporaryDirectory() as tmp_dir:
        tmp = Path(tmp_dir)
        run_inputs = warm_up(sc, tmp)
        walls, loads = interleave(rounds_of(sc, tmp, run_inputs, c_node), repeat)
        with _Timers() as timers:
            _, load_inst, res = timed(lambda: bench_run(sc, tmp / "timed", reference=False))
        prof = cProfile.Profile()
        prof.enable()
        bench_run(sc, tmp / "profiled", reference=False)
        prof.disable()
        firsts = first_runs(tmp) if first_run else {}
    return Measured(
        sc.n_ticks, run_inputs, walls, loads, timers, res.metrics["wall_time_s"], load_inst,
        prof, firsts,
    )  # fmt: skip


def figures(m: Measured) -> Figures:
    n, voltages, inputs = m.n, m.run_inputs.voltages, m.run_inputs.inputs
    per_step = {"fast": n, "fast_pure": n, "reference": n, "pure": len(voltages),
                "compiled": len(voltages), "fw": len(inputs), "floor": 1,
                "fast_c": n, "fw_c": len(inputs)}  # fmt: skip
    per_tick = {k: statistics.median(m.walls[k]) / per_step[k] * 1e6 for k in per_step
                if k in m.walls}  # fmt: skip
    labels = {
        "fast": "fast run (whole run() call)",
        "fast_pure": "fast run, pure plant",
        "reference": "reference run (pure plant, virtual)",
        "pure": "bare pure-Python plant",
        "compiled": "bare compiled plant",
        "fw": "firmware alone",
        "fast_c": "fast run, C firmware",
        "fw_c": "C firmware alone (binding)",
        "floor": f"bus floor ({m.run_inputs.frames_per_tick:.2f} frames/tick)",
    }
    tick_us = m.loop_s / n * 1e6
    plant_us = m.timers.plant / n / 1e3
    fw_us = (m.timers.firmware - m.timers.driver) / n / 1e3
    other_us = tick_us - plant_us - fw_us
    return Figures(
        per_tick=per_tick,
        load_med={k: statistics.median(v) for k, v in m.loads.items()},
        labels={k: v for k, v in labels.items() if k in per_tick},
        tick_us=tick_us,
        plant_us=plant_us,
        fw_us=fw_us,
        other_us=other_us,
        speed=per_tick["pure"] / per_tick["fast"],
        share=other_us / tick_us,
        budget=per_tick["pure"] / SPEED_GOAL * OVERHEAD_GOAL,
    )


def row(label: str, us: float, load_avg: float) -> str:
    return f"  {label:38s} {us:8.1f} us/tick {PERIOD_US / us:8.1f}x real time  load {load_avg:.2f}"


def print_speeds(f: Figures, n: int, repeat: int, c_missing: str | None) -> None:
    """Each round's median per tick, the ratios, and the speed goal."""
    per_tick = f.per_tick
    print(f"{SCENARIO}, {n} ticks, lock-step, BLF trace, medians of {repeat} (interleaved)")
    for key, label in f.labels.items():
        print(row(label, per_tick[key], f.load_med[key]))
    print(
        f"  reference run / fast run                {per_tick['reference'] / per_tick['fast']:8.2f}"
    )
    if c_missing is None:
        print(
            f"  fast run: Python firmware / C firmware  "
            f"{per_tick['fast'] / per_tick['fast_c']:8.2f}\n"
            f"  firmware alone: Python / C (binding)    {per_tick['fw'] / per_tick['fw_c']:8.2f}"
        )
    else:
        print(f"  C firmware: not measured ({c_missing})")
    verdict = "met" if f.speed >= SPEED_GOAL else "NOT met"
    print(
        f"\ngoal: fast run >= {SPEED_GOAL:g}x faster than the bare pure-Python plant: "
        f"{f.speed:.2f}x, {verdict}  (load {f.load_med['fast']:.2f})"
    )


def print_breakdown(f: Figures, load_inst: float) -> None:
    """Where the instrumented fast tick went, and the overhead goal."""
    print(f"\nwhere a fast tick goes (one instrumented run, loop only, load {load_inst:.2f}):")
    for label, us in (
        ("plant step", f.plant_us),
        ("firmware step", f.fw_us),
        ("bus, codec, E2E, logging, loop", f.other_us),
    ):
        print(row(f"{label} ({us / f.tick_us:.0%})", us, load_inst))
    print(row("whole tick", f.tick_us, load_inst))
    verdict = "met" if f.share <= OVERHEAD_GOAL else "NOT met"
    print(f"goal: everything else <= {OVERHEAD_GOAL:.0%} of a tick: {f.share:.0%}, {verdict}")
    print(
        f"the goals' budget for everything else: {f.budget:.1f} us/tick "
        f"({OVERHEAD_GOAL:.0%} of the bare pure-Python plant's tick / {SPEED_GOAL:g}); the bus "
        f"floor alone (python-can messages sent and received, nothing else) is "
        f"{f.per_tick['floor']:.1f} us/tick, {f.per_tick['floor'] / f.budget:.1f}x that budget"
    )


def print_first_runs(firsts: dict[str, float]) -> None:
    if not firsts:
        return
    print("\npneubench run, whole process:")
    for label in FIRST_RUNS:
        print(f"  {label:30s} {firsts[label]:6.2f} s   load {firsts[f'{label} load']:.2f}")
    first = firsts[FIRST_RUNS[0]]
    verdict = "met" if first <= FIRST_RUN_GOAL_S else "NOT met"
    print(f"goal: the first run <= {FIRST_RUN_GOAL_S:g} s: {first:.2f} s, {verdict}")


def print_profile(prof: cProfile.Profile) -> None:
    s = io.StringIO()
    pstats.Stats(prof, stream=s).sort_stats("tottime").print_stats(15)
    print("\nprofile of one fast run, top 15 by own time:")
    print("\n".join(s.getvalue().splitlines()[4:26]))


def report(m: Measured, f: Figures, repeat: int) -> dict[str, Any]:
    """The figures as the ``--json`` file holds them."""
    firsts = m.firsts
    return {
        "scenario": SCENARIO,
        "ticks": m.n,
        "repeat": repeat,
        "us_per_tick_median": {k: round(v, 2) for k, v in f.per_tick.items()},
        "realtime_factor": {k: round(PERIOD_US / v, 1) for k, v in f.per_tick.items()},
        "load_average_1min_median": f.load_med,
        "speed_vs_bare_pure_plant": round(f.speed, 3),
        "speed_goal_met": f.speed >= SPEED_GOAL,
        "tick_breakdown_us": {
            "plant": round(f.plant_us, 2),
            "firmware": round(f.fw_us, 2),
            "other": round(f.other_us, 2),
            "tick": round(f.tick_us, 2),
            "load_average_1min": m.load_inst,
        },
        "other_share": round(f.share, 3),
        "other_share_goal_met": f.share <= OVERHEAD_GOAL,
        "other_budget_us": round(f.budget, 2),
        "bus_floor_over_budget": round(f.per_tick["floor"] / f.budget, 2),
        "first_runs_s": firsts,
        "first_run_goal_met": (firsts[FIRST_RUNS[0]] <= FIRST_RUN_GOAL_S if firsts else None),
    }


def main() -> None:
    args = parse_args()

    from firmware_c import binding as firmware_c

    c_node = firmware_c.CFirmwareNode if firmware_c.available() else None
    sc = load(SCENARIO)
    m = measure(sc, args.repeat, c_node, args.first_run)
    f = figures(m)
    print_speeds(f, m.n, args.repeat, None if c_node else firmware_c.unavailable_reason())
    print_breakdown(f, m.load_inst)
    print_first_runs(m.firsts)
    print_profile(m.prof)
    if args.json:
        write_json(args.json, report(m, f, args.repeat))


if __name__ == "__main__":
    main()
