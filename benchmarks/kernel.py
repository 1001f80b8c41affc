"""The kernel engine's goals (issue 28), measured in one run, the load average beside each figure.

1. **tick**: on paper-tracking (2000 ticks), ``--repeat`` rounds interleaved,
   medians: the kernel's loop per tick (``metrics.json`` ``wall_time_s``: the
   compiled segments and what runs between them), beside the **bare compiled
   plant**'s tick (:class:`sim_bridge.plant.Plant`, compiled, stepped with the
   run's own valve voltages, no bus, no firmware: benchmarks/bench.py's
   yardstick) measured in the same rounds; also the whole kernel run per tick
   (records, metrics, no trace) and the bus path's loop with the C firmware.
   Goal: kernel tick <= 1.5x the bare compiled plant's.
2. **tune**: ``pneubench tune --controller pid`` with its defaults (600
   evaluations), a whole process on 2 workers, on the kernel and on the bus
   engine; the best gains of both.  Goals: <= 45 s, the same best gains.
3. **sweep**: ``pneubench sweep`` of 1,000 runs over payload 5-15 kg and
   supply pressure +-10 %, a whole process on 2 workers.  Goal: <= 60 s.
4. **learn**: ``pneubench learn --trials 200`` (repetitive-cycle, 80,000
   ticks, its trace, plots and learn.json), a whole process.  Goal: <= 30 s.

Each whole process is timed by the wall clock and by the CPU time of its
process tree (user + system, its Dask workers included): on a shared machine
the CPU seconds are what a command costs, the wall time what it took beside
the other tenants.  The kernel's loop is compiled (or loaded from the cache)
before anything is timed; each whole process still loads it (about a second).  ``--skip-bus``
leaves out the bus engine's tune (minutes).

Usage: python benchmarks/kernel.py [--repeat 5] [--skip-bus] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from host.analysis import metrics  # noqa: E402
from host.analysis.trace import read  # noqa: E402
from host.base.jsonfile import write_json  # noqa: E402
from host.bench import kernel  # noqa: E402
from host.bench.lockstep import BenchOptions, run  # noqa: E402
from host.scenarios.scenario import load  # noqa: E402
from sim_bridge.params import PlantParams  # noqa: E402
from sim_bridge.plant import Plant  # noqa: E402

TICK_GOAL = 1.5
TUNE_GOAL_S = 45.0
SWEEP_GOAL_S = 60.0
LEARN_GOAL_S = 30.0


def load_avg() -> float:
    return os.getloadavg()[0]


def bare_compiled_plant(sc: Any, voltages: list[float]) -> float:
    """Seconds for the compiled plant to step through ``voltages`` (benchmarks/bench.py's)."""
    plant = Plant(PlantParams.from_mapping(dict(sc.plant)), implementation="compiled")
    step = plant.step
    t0 = time.perf_counter()
    for v in voltages:
        step(v)
    return time.perf_counter() - t0


def ticks(repeat: int, tmp: Path) -> dict[str, Any]:
    sc = load("paper-tracking")
    n = sc.n_ticks
    first = run(BenchOptions(scenario=sc, out_dir=tmp / "voltages", plots=False, firmware="c"))
    assert first.trace_path is not None
    voltages = [0.0 if v != v else v for v in metrics.decode(read(first.trace_path)).valve_v][:-1]
    walls: dict[str, list[float]] = {"kernel": [], "kernel_run": [], "plant": [], "bus_c": []}
    loads: dict[str, list[float]] = {k: [] for k in walls}
    for i in range(repeat):
        opts = BenchOptions(scenario=sc, out_dir=tmp / f"k{i}", plots=False, firmware="c",
                            trace_name=None)  # fmt: skip
        t0 = time.perf_counter()
        res = kernel.run(opts)
        walls["kernel_run"].append(time.perf_counter() - t0)
        walls["kernel"].append(res.metrics["wall_time_s"])
        loads["kernel"].append(load_avg())
        loads["kernel_run"].append(load_avg())
        walls["plant"].append(bare_compiled_plant(sc, voltages))
        loads["plant"].append(load_avg())
        bus = run(BenchOptions(scenario=sc, out_dir=tmp / f"b{i}", plots=False, firmware="c",
                               trace_name=None))  # fmt: skip
        walls["bus_c"].append(bus.metrics["wall_time_s"])
        loads["bus_c"].append(load_avg())
    us = {k: statistics.median(v) / (len(voltages) if k == "plant" else n) * 1e6
          for k, v in walls.items()}  # fmt: skip
    return {
        "us_per_tick": {k: round(v, 2) for k, v in us.items()},
        "load": {k: round(statistics.median(v), 2) for k, v in loads.items()},
        "ratio_kernel_to_plant": round(us["kernel"] / us["plant"], 3),
        "ratio_bus_to_kernel": round(us["bus_c"] / us["kernel"], 1),
        "repeat": repeat,
    }


CPU_S: list[float] = []
"""The CPU seconds (user + system) of each :func:`pneubench` process tree, in call order."""


def pneubench(*args: str) -> tuple[float, float]:
    """(wall seconds, load average after) of ``pneubench ARGS`` as a whole process.

    The CPU time of the process and every process it reaped (its Dask workers)
    goes into :data:`CPU_S`: what the command costs whatever else the machine runs.
    """
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "host", *args], cwd=ROOT, check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    CPU_S.append(after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime)
    return wall, load_avg()


def tune(tmp: Path, engine: str) -> dict[str, Any]:
    out = tmp / f"tune-{engine}"
    wall, after = pneubench("tune", "--controller", "pid", "--workers", "2", "--quiet",
                            "--engine", engine, "--out", str(out))  # fmt: skip
    report = json.loads((out / "tune.json").read_text())
    best = report["best"]
    return {
        "wall_s": round(wall, 1),
        "cpu_s": round(CPU_S[-1], 1),
        "load": round(after, 2),
        "evaluations": len(report["evaluations"]),
        "best_gains_raw": best["gains_raw"],
        "best_cost": best["cost"],
        "best_settling_s": best["metrics"]["settling_time_s"],
        "best_overshoot_pct": best["metrics"]["overshoot_pct"],
    }


def sweep(tmp: Path) -> dict[str, Any]:
    out = tmp / "sweep"
    wall, after = pneubench("sweep", "--controller", "pid", "--vary", "payload=5:15", "--vary",
                            "supply_pressure_pa=6.3e5:7.7e5", "--samples", "1000", "--workers",
                            "2", "--quiet", "--out", str(out))  # fmt: skip
    report = json.loads((out / "sweep.json").read_text())
    return {"wall_s": round(wall, 1), "cpu_s": round(CPU_S[-1], 1), "load": round(after, 2),
            "runs": report["runs"], "runs_per_s": report["runs_per_s"]}  # fmt: skip


def learn(tmp: Path) -> dict[str, Any]:
    out = tmp / "learn"
    wall, after = pneubench("learn", "--trials", "200", "--quiet", "--out", str(out))
    report = json.loads((out / "learn.json").read_text())
    return {"wall_s": round(wall, 1), "cpu_s": round(CPU_S[-1], 1), "load": round(after, 2),
            "trials": report["trials"], "good": report["good"]}  # fmt: skip


def verdict(ok: bool) -> str:
    return "met" if ok else "NOT met"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--skip-bus", action="store_true", help="no bus-engine tune (minutes)")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    compile_s = kernel.prepare()
    print(f"kernel loop ready in {compile_s:.1f} s (compiled, or loaded from the cache)")
    out: dict[str, Any] = {"prepare_s": round(compile_s, 2)}
    with tempfile.TemporaryDirectory() as tmp_dir:
        tmp = Path(tmp_dir)
        t = out["tick"] = ticks(args.repeat, tmp)
        us, ld = t["us_per_tick"], t["load"]
        print(f"\npaper-tracking, 2000 ticks, medians of {args.repeat} (interleaved):")
        for key, label in (("kernel", "kernel loop"), ("plant", "bare compiled plant"),
                           ("kernel_run", "kernel, whole run() (records, metrics)"),
                           ("bus_c", "bus path loop, C firmware")):  # fmt: skip
            print(f"  {label:40s} {us[key]:8.2f} us/tick   load {ld[key]:.2f}")
        r = t["ratio_kernel_to_plant"]
        print(f"goal: kernel tick <= {TICK_GOAL}x the bare compiled plant's: {r:.2f}x, "
              f"{verdict(r <= TICK_GOAL)}; bus path / kernel: "
              f"{t['ratio_bus_to_kernel']}x")  # fmt: skip
        tk = out["tune_kernel"] = tune(tmp, "kernel")
        print(f"\ntune --controller pid (defaults, {tk['evaluations']} evaluations), 2 workers, "
              f"kernel: {tk['wall_s']} s ({tk['cpu_s']} CPU s), load {tk['load']}; goal <= "
              f"{TUNE_GOAL_S:g} s: {verdict(tk['wall_s'] <= TUNE_GOAL_S)}")  # fmt: skip
        print(
            f"  best {tk['best_gains_raw']}: settling {tk['best_settling_s']} s, "
            f"overshoot {tk['best_overshoot_pct']} %"
        )
        if not args.skip_bus:
            tb = out["tune_bus"] = tune(tmp, "bus")
            same = tb["best_gains_raw"] == tk["best_gains_raw"]
            print(f"  bus engine: {tb['wall_s']} s ({tb['cpu_s']} CPU s), load {tb['load']} "
                  f"({tb['wall_s'] / tk['wall_s']:.1f}x the kernel's); same best gains: "
                  f"{'yes' if same else 'NO'}")  # fmt: skip
        s = out["sweep"] = sweep(tmp)
        print(f"\nsweep, {s['runs']} runs, 2 workers: {s['wall_s']} s ({s['cpu_s']} CPU s, "
              f"{s['runs_per_s']} runs/s in the map), load {s['load']}; goal <= "
              f"{SWEEP_GOAL_S:g} s: {verdict(s['wall_s'] <= SWEEP_GOAL_S)}")  # fmt: skip
        le = out["learn"] = learn(tmp)
        print(
            f"\nlearn --trials 200: {le['wall_s']} s ({le['cpu_s']} CPU s), load {le['load']}; "
            f"goal <= {LEARN_GOAL_S:g} s: {verdict(le['wall_s'] <= LEARN_GOAL_S)}"
        )
    if args.json:
        write_json(args.json, out)


if __name__ == "__main__":
    main()
