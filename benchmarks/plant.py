"""Plant integrator: accuracy and speed against scipy, measured in one run.

Two 20 s input sequences, each held per 10 ms period (zero-order hold):

- ``open_loop``: +-12 V strokes into both hard stops, 0 V holds, part-open
  moves, a payload change at rest;
- ``closed_loop``: the voltages a saturated lag controller (DC gain 480 V/m,
  the paper's eq. 58 reading) produced while tracking setpoint steps on this
  plant, recorded once and replayed open loop into every solver (so every
  solver sees the same inputs).

For each sequence and solver: max |position error| over all period ends
against a tight reference (scipy ``solve_ivp`` DOP853, rtol 1e-10, restarted
every period, full stiff hard-stop model), wall time per simulated second
(median of ``--repeats``) and the realtime factor it gives, median cost of one
``step()`` and the speed ratio against scipy LSODA and RK45 at rtol 1e-6
stepped per period in the same run.  The plant's pairs run in pure Python
and compiled (``Plant(implementation="compiled")``, sim_bridge.compiled);
the load average is printed with each sequence's table.

Usage::

    python benchmarks/plant.py [--repeats 3] [--json FILE]
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from host.base.jsonfile import write_json  # noqa: E402
from sim_bridge.params import PlantParams  # noqa: E402
from sim_bridge.plant import PERIOD_S, SPOOL, Plant  # noqa: E402

DURATION_S = 20.0
N_PERIODS = round(DURATION_S / PERIOD_S)
ATOL = (1e-8, 1e-6, 1.0, 1.0, 1e-3, 1e-3)


def open_loop_sequence() -> list[tuple[float, float]]:
    """(voltage, payload) per period: strokes into both stops, holds, part-open moves."""
    segments = [
        (12.0, 3.0, 10.0), (0.0, 1.0, 10.0), (-12.0, 3.0, 10.0), (0.0, 1.0, 10.0),
        (3.0, 2.0, 10.0), (0.0, 1.0, 5.0), (-2.5, 2.0, 5.0), (12.0, 2.5, 5.0),
        (-6.0, 2.5, 5.0), (0.0, 2.0, 10.0),
    ]  # fmt: skip
    seq: list[tuple[float, float]] = []
    for volts, seconds, payload in segments:
        seq += [(volts, payload)] * round(seconds / PERIOD_S)
    assert len(seq) == N_PERIODS, len(seq)
    return seq


def closed_loop_sequence(params: PlantParams) -> list[tuple[float, float]]:
    """Record the voltages of a lag controller tracking setpoint steps on the plant."""
    plant = Plant(params, rtol=1e-9)
    setpoints = [0.1, 0.15, 0.05, 0.12, 0.08]
    seq: list[tuple[float, float]] = []
    u_prev = e_prev = 0.0
    x = plant.output().position_m
    for n in range(N_PERIODS):
        r = setpoints[min(n * len(setpoints) // N_PERIODS, len(setpoints) - 1)]
        e = r - x
        u = 0.75 * u_prev + 60.0 * (e + e_prev)
        u = max(-12.0, min(12.0, u))
        payload = 10.0 if n < N_PERIODS * 3 // 4 else 6.0
        seq.append((u, payload))
        x = plant.step(u, payload).position_m
        u_prev, e_prev = u, e
    return seq


def run_plant(params: PlantParams, seq, **kw) -> tuple[list[float], float, list[int]]:  # noqa: ANN001
    plant = Plant(params, **kw)
    step = plant.step
    clock = time.perf_counter_ns
    xs = []
    costs = []
    t0 = time.perf_counter()
    for v, m in seq:
        a = clock()
        out = step(v, m)
        costs.append(clock() - a)
        xs.append(out.position_m)
    return xs, time.perf_counter() - t0, costs


def run_scipy(
    params: PlantParams, seq, method: str, rtol: float, atol
) -> tuple[list[float], float]:  # noqa: ANN001, E501
    plant = Plant(params)  # only for the right-hand side and the initial state
    y = np.array(plant.state)
    xs = []
    t0 = time.perf_counter()
    for v, m in seq:
        f = plant.derivative_function(v, m)
        y[SPOOL] = plant._period_constants(v, m)[0]  # spool follows the voltage (no lag)

        def fun(t, yy, f=f):  # noqa: ANN001, ANN202
            return f(t, yy.tolist())

        sol = solve_ivp(fun, (0.0, PERIOD_S), y, method=method, rtol=rtol, atol=atol)
        if not sol.success:
            raise RuntimeError(f"{method}: {sol.message}")
        y = sol.y[:, -1]
        xs.append(float(y[0]))
    return xs, time.perf_counter() - t0


def max_err(a: list[float], b: list[float]) -> float:
    return max(abs(p - q) for p, q in zip(a, b, strict=False))


ATOL_REF = (1e-12, 1e-10, 1e-4, 1e-4, 1e-7, 1e-7, 1e-13, 1e-14, 1e-14)
"""The reference's absolute tolerances, per state."""
ATOL_SCIPY = ATOL + (1e-9, 1e-9, 1e-9)
SCIPY = (("scipy LSODA rtol=1e-6", "LSODA"), ("scipy RK45 rtol=1e-6", "RK45"))
"""The scipy solvers timed against the plant's, at rtol 1e-6 stepped per period."""
CANDIDATES = {
    "dp54 rtol=1e-6": {"method": "dp54", "rtol": 1e-6},
    "dp54 rtol=1e-7": {"method": "dp54", "rtol": 1e-7},
    "bs32 rtol=1e-6": {"method": "bs32", "rtol": 1e-6},
    "bs32 rtol=1e-5": {"method": "bs32", "rtol": 1e-5},
    "dp54 rtol=1e-6 compiled": {"method": "dp54", "rtol": 1e-6, "implementation": "compiled"},
    "bs32 rtol=1e-6 compiled": {"method": "bs32", "rtol": 1e-6, "implementation": "compiled"},
}
"""The plant's own integrators: label -> ``Plant`` keywords."""


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3, help="timing repeats (median), default 3")
    ap.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    args = ap.parse_args(argv)
    if args.repeats < 1:
        ap.error("--repeats must be >= 1")
    return args


def solver_rows(
    params: PlantParams, seq: list[tuple[float, float]], ref: list[float], repeats: int
) -> dict[str, dict]:
    """Per solver, its error against ``ref`` and its median wall time per simulated second."""
    rows = {}
    for label, method in SCIPY:
        walls = []
        for _ in range(repeats):
            xs, wall = run_scipy(params, seq, method, 1e-6, ATOL_SCIPY)
            walls.append(wall)
        rows[label] = {
            "max_position_error_m": max_err(xs, ref),
            "wall_per_sim_s": statistics.median(walls) / DURATION_S,
        }
    for label, kw in CANDIDATES.items():
        walls = []
        step_costs: list[int] = []
        for _ in range(repeats):
            xs, wall, costs = run_plant(params, seq, **kw)
            walls.append(wall)
            step_costs += costs
        rows[label] = {
            "max_position_error_m": max_err(xs, ref),
            "wall_per_sim_s": statistics.median(walls) / DURATION_S,
            "step_median_us": statistics.median(step_costs) / 1e3,
            "step_p99_us": float(np.percentile(step_costs, 99)) / 1e3,
        }
    return rows


def add_ratios(rows: dict[str, dict]) -> None:
    """Each row's speed against scipy LSODA and RK45, and its realtime factor."""
    lsoda = rows["scipy LSODA rtol=1e-6"]["wall_per_sim_s"]
    rk45 = rows["scipy RK45 rtol=1e-6"]["wall_per_sim_s"]
    for row in rows.values():
        row["speedup_vs_lsoda"] = lsoda / row["wall_per_sim_s"]
        row["speedup_vs_rk45"] = rk45 / row["wall_per_sim_s"]
        row["realtime_factor"] = 1.0 / row["wall_per_sim_s"]


def print_table(rows: dict[str, dict], load: float) -> None:
    print(f"load average {load:.2f} (1 min)")
    print(f"{'solver':26s} {'max |dx| um':>12s} {'wall ms/sim s':>14s} {'x realtime':>11s}"
          f" {'step med us':>12s} {'step p99 us':>12s} {'x LSODA':>8s}"
          f" {'x RK45':>8s}")  # fmt: skip
    for label, row in rows.items():
        med = row.get("step_median_us", math.nan)
        p99 = row.get("step_p99_us", math.nan)
        print(
            f"{label:26s} {row['max_position_error_m'] * 1e6:12.4f} "
            f"{row['wall_per_sim_s'] * 1e3:14.2f} {row['realtime_factor']:11.0f} "
            f"{med:12.1f} {p99:12.1f} "
            f"{row['speedup_vs_lsoda']:8.1f} {row['speedup_vs_rk45']:8.1f}"
        )


def measure_sequence(
    params: PlantParams, name: str, seq: list[tuple[float, float]], repeats: int
) -> dict:
    """One sequence: the reference, every solver against it, the table printed."""
    print(f"\n== {name}: {DURATION_S:.0f} s, {len(seq)} periods")
    ref, ref_wall = run_scipy(params, seq, "DOP853", 1e-10, ATOL_REF)
    print(f"reference DOP853 rtol 1e-10: {ref_wall:.2f} s wall")
    rows = solver_rows(params, seq, ref, repeats)
    load = os.getloadavg()[0]
    add_ratios(rows)
    print_table(rows, load)
    return {"reference_wall_s": ref_wall, "load_average_1min": load, "solvers": rows}


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    params = PlantParams()
    sequences = {"open_loop": open_loop_sequence(), "closed_loop": closed_loop_sequence(params)}
    for kw in CANDIDATES.values():  # compile (or load the cache) before any timing
        Plant(params, **kw)
    report: dict = {
        "python": platform.python_version(),
        "machine": platform.machine(),
        "duration_s": DURATION_S,
        "period_s": PERIOD_S,
        "repeats": args.repeats,
        "reference": "solve_ivp DOP853 rtol=1e-10 per period, full hard-stop model",
        "sequences": {},
    }
    for name, seq in sequences.items():
        report["sequences"][name] = measure_sequence(params, name, seq, args.repeats)
    if args.json:
        write_json(args.json, report)
        print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
