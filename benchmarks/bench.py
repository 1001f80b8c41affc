"""Bench speed: how much faster than real time ``pneubench run`` goes, and where the time goes.

Measured in one run, on this machine, medians of ``--repeat`` runs:

- the realtime factor of ``paper-tracking`` in lock-step with BLF logging on
  (plots off: they are drawn once after the loop, not per tick);
- the bare plant integration of the same run: the same plant stepped with
  the run's own valve voltages, no bus, no firmware, no logging;
- the bench's overhead per tick over bare plant integration, and the ratio;
- a profile summary of one run (cProfile, top functions by own time).

Usage: python benchmarks/bench.py [--repeat 5] [--json FILE]
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import statistics
import tempfile
import time
from pathlib import Path

from host import metrics
from host.bench import BenchOptions, run
from host.jsonfile import write_json
from host.scenario import load
from host.trace import read
from sim_bridge.params import PlantParams
from sim_bridge.plant import Plant


def bench_run(out: Path) -> tuple[float, dict]:
    sc = load("paper-tracking")
    t0 = time.perf_counter()
    res = run(BenchOptions(scenario=sc, out_dir=out, plots=False))
    return time.perf_counter() - t0, res.metrics


def bare_plant(voltages: list[float], plant_cfg: dict) -> float:
    plant = Plant(PlantParams.from_mapping(plant_cfg))
    t0 = time.perf_counter()
    for v in voltages:
        plant.step(v)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()

    sc = load("paper-tracking")
    run_walls, plant_walls = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeat):
            wall, m = bench_run(Path(tmp) / f"r{i}")
            run_walls.append(wall)
        series = metrics.decode(read(Path(tmp) / "r0" / "trace.blf"))
        voltages = [0.0 if v != v else v for v in series.valve_v][:-1]
        for _ in range(args.repeat):
            plant_walls.append(bare_plant(voltages, dict(sc.plant)))
        prof = cProfile.Profile()
        prof.enable()
        bench_run(Path(tmp) / "profiled")
        prof.disable()

    n = sc.n_ticks
    run_med = statistics.median(run_walls)
    plant_med = statistics.median(plant_walls)
    per_tick_us = run_med / n * 1e6
    plant_tick_us = plant_med / len(voltages) * 1e6
    result = {
        "scenario": sc.name,
        "ticks": n,
        "repeat": args.repeat,
        "run_wall_s_median": round(run_med, 4),
        "realtime_factor_median": round(sc.duration_s / run_med, 1),
        "run_us_per_tick_median": round(per_tick_us, 1),
        "bare_plant_us_per_tick_median": round(plant_tick_us, 1),
        "bench_overhead_us_per_tick": round(per_tick_us - plant_tick_us, 1),
        "run_over_bare_plant_ratio": round(run_med / plant_med, 2),
        "metrics_of_run": {
            k: m[k] for k in ("overshoot_pct", "settling_time_s", "ise_m2s", "within_2mm")
        },
    }
    print(f"paper-tracking, {n} ticks, lock-step, BLF logging, median of {args.repeat}")
    print(
        f"  whole run        {per_tick_us:8.1f} us/tick   realtime factor "
        f"{result['realtime_factor_median']:.1f}x"
    )
    print(f"  bare plant       {plant_tick_us:8.1f} us/tick")
    print(
        f"  bench overhead   {per_tick_us - plant_tick_us:8.1f} us/tick   "
        f"(run / bare plant = {result['run_over_bare_plant_ratio']:.2f})"
    )
    s = io.StringIO()
    pstats.Stats(prof, stream=s).sort_stats("tottime").print_stats(15)
    print("\nprofile of one run, top 15 by own time:")
    print("\n".join(s.getvalue().splitlines()[4:26]))
    if args.json:
        write_json(args.json, result)


if __name__ == "__main__":
    main()
