"""The learning ILC's goals over long runs, and what its trial-end update costs.

Runs ``pneubench learn``'s work (:func:`host.studies.learn.run_learning`: the lock-step
bench, BLF trace and all) for each case below, ``--trials`` trials each
(default 200), and prints the goals of issue 16 beside the measured figures:

- repetitive-cycle and fast-cycle on their own 10 kg: RMS error 10x lower than
  in trial 0 within 20 trials, no growth after (no trial's RMS or largest
  error more than 5 % above the best so far, from trial 20 on);
- the same design, unchanged, with 5 kg and 15 kg: 5x within 20 trials, and
  bounded (the same growth test);
- the design check on each run's identified loop.

Then the cost of the update: the median time of one trial-end update
(:meth:`LearningIlc.learn`, two passes over the stored trial) at N = 400 and
at the buffer's 1000 samples, beside the median time of one ordinary period of
the same law (the baseline measured in the same run), and their ratio.  The
load average is printed with the figures (the machine is shared).

    python benchmarks/learn.py [--trials 200] [--cases all|design|robust] [--json FILE]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from rich.console import Console  # noqa: E402
from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn  # noqa: E402
from rich.table import Table  # noqa: E402

from firmware_model.controllers import LILC_N_MAX, LearningIlc  # noqa: E402
from firmware_model.params import Params  # noqa: E402
from host.base.jsonfile import write_json  # noqa: E402
from host.scenarios.scenario import load  # noqa: E402
from host.studies.learn import LearnOptions, run_learning  # noqa: E402

CASES: dict[str, list[tuple[str, float | None]]] = {
    "design": [("repetitive-cycle", None), ("fast-cycle", None)],
    "robust": [
        ("repetitive-cycle", 5.0),
        ("repetitive-cycle", 15.0),
        ("fast-cycle", 5.0),
        ("fast-cycle", 15.0),
    ],
}
"""(scenario, payload override) per group; None: the scenario's own 10 kg."""


def run_case(scenario: str, payload: float | None, trials: int, out: Path) -> dict[str, Any]:
    sc = load(scenario)
    with Progress(
        TextColumn(f"[bold]{scenario} {payload or sc.payload_at(0.0):g} kg"),
        BarColumn(),
        TextColumn("{task.percentage:>3.0f} %"),
        TimeRemainingColumn(),
        transient=True,
    ) as bar:
        task = bar.add_task("run", total=1)
        t0 = time.perf_counter()
        res = run_learning(
            LearnOptions(
                scenario=sc,
                trials=trials,
                out_dir=out,
                payload_kg=payload,
                progress=lambda done, total: bar.update(task, completed=done / total),
            )
        )
        wall = time.perf_counter() - t0
    r = res.report
    rms = r["rms_error_m"]
    return {
        "scenario": scenario,
        "payload_kg": payload if payload is not None else sc.payload_at(0.0),
        "trials": trials,
        "wall_s": round(wall, 1),
        "clean": r["run"]["clean"],
        "rms_trial0_mm": rms[0] * 1e3,
        "rms_best_mm": min(rms) * 1e3,
        "rms_last_mm": rms[-1] * 1e3,
        "max_last_mm": r["max_abs_error_m"][-1] * 1e3,
        "frozen_trials": len(r["frozen_trials"]),
        "design_norm": r["design_check"].get("norm"),
        "goals": r["goals"],
        "all_met": res.good,
    }


def update_cost(repeat: int) -> dict[str, Any]:
    """Median ns of one trial-end update and of one ordinary period of the same law."""
    out: dict[str, Any] = {}
    for n in (400, LILC_N_MAX):
        lilc = LearningIlc(Params(lilc_trial_len=n))
        for i in range(n):
            lilc.ebuf[i] = (i * 7919) % 4001 - 2000
        updates, periods = [], []
        for _ in range(repeat):
            t0 = time.perf_counter_ns()
            lilc.learn()
            updates.append(time.perf_counter_ns() - t0)
            lilc.step(0, 1)
            t0 = time.perf_counter_ns()
            for k in range(1, n - 1):  # stays inside the trial: no update in the loop
                lilc.step(k % 500, 0)
            periods.append((time.perf_counter_ns() - t0) / (n - 2))
            lilc.idx = -1  # abandon the trial without an update (nothing is counted)
        up, per = statistics.median(updates), statistics.median(periods)
        out[str(n)] = {"update_us": up / 1e3, "period_us": per / 1e3, "ratio": up / per}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--cases", choices=("all", "design", "robust", "none"), default="all")
    ap.add_argument("--repeat", type=int, default=15, help="repeats of the cost measurement")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    console = Console()
    load0 = os.getloadavg()
    groups = {"all": ["design", "robust"], "none": []}.get(args.cases, [args.cases])
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for group in groups:
            for scenario, payload in CASES[group]:
                out = Path(tmp) / f"{scenario}-{payload}"
                results.append({"group": group, **run_case(scenario, payload, args.trials, out)})
    cost = update_cost(args.repeat)
    load1 = os.getloadavg()

    for r in results:
        table = Table(
            title=f"{r['scenario']}, {r['payload_kg']:g} kg, {r['trials']} trials "
            f"({r['group']}; {r['wall_s']:.0f} s; clean: {'yes' if r['clean'] else 'NO'})",
            title_justify="left",
        )
        for col in ("goal", "measured", "met"):
            table.add_column(col)
        for g in r["goals"]:
            met = {True: "yes", False: "[red]no[/red]", None: "not evaluated"}[g["met"]]
            table.add_row(g["goal"], g["measured"], met)
        console.print(table)
    console.print(
        f"trial-end update (two passes over the stored trial) vs one period of the law, "
        f"medians of {args.repeat}:"
    )
    for n, c in cost.items():
        console.print(
            f"  N = {n}: update {c['update_us']:.0f} us, period {c['period_us']:.2f} us, "
            f"ratio {c['ratio']:.0f}"
        )
    console.print(
        f"load average {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f} at the start, "
        f"{load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f} at the end ({os.cpu_count()} cores)"
    )
    if results:
        met = sum(r["all_met"] for r in results)
        console.print(f"cases with every goal met on a clean run: {met} of {len(results)}")
    if args.json:
        write_json(
            args.json,
            {"cases": results, "update_cost": cost, "loadavg": [list(load0), list(load1)]},
        )


if __name__ == "__main__":
    main()
