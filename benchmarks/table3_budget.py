"""Table 3's four controllers, each tuned with the same budget, compared (issue 28).

The paper ranks ILC < PID < IT2 fuzzy < T-S observer by the disturbance ISE of
Table 3, each law with its own published gains.  Here each of the four is first
tuned on paper-disturbance (``pneubench tune``'s work: differential evolution
over the law's default space, the firmware's own bounds, ``--budget``
evaluations each, the same seed, on the kernel engine; the tune's stop rule
off, so each law spends the whole budget: ``--stop-rule`` lets it end a
search that stopped improving, as ``pneubench tune`` does), then the four tuned
sets and the four published ones run paper-tracking and paper-disturbance
(``pneubench compare``'s work), so the ranking of the tuned sets says
something about the laws and not about their starting gains.

Prints Table 3 for both (published and tuned), each tune's wall time and the
load average; writes ``table3.json`` into ``--out``.

Usage: nice -n 10 python benchmarks/table3_budget.py [--budget 1000] [--workers 2]
       [--stop-rule] [--out runs/table3-budget]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from firmware_model.params import Params  # noqa: E402
from host.base.jsonfile import write_json  # noqa: E402
from host.scenarios.scenario import load  # noqa: E402
from host.studies.compare import PAPER_TABLE3_ORDER, Entry, default_entries, run_compare  # noqa: E402
from host.studies.tune import TuneSettings, Weights, parse_space  # noqa: E402
from host.studies.tune_report import tune_and_report  # noqa: E402

CONTROLLERS = PAPER_TABLE3_ORDER


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--budget", type=int, default=1000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--stop-rule", action="store_true",
                    help="let each tune stop early (tune's --tol/--patience defaults)")  # fmt: skip
    ap.add_argument("--out", type=Path, default=Path("runs/table3-budget"))
    args = ap.parse_args()
    out: Path = args.out
    tunes: dict[str, Any] = {}
    entries: list[Entry] = []
    stop = {} if args.stop_rule else {"tol": 0.0, "patience": 0}
    for controller in CONTROLLERS:
        sc = load("paper-disturbance").replace(controller=controller)
        t0 = time.perf_counter()
        report = tune_and_report(
            sc, parse_space([], controller), Weights(),
            TuneSettings(budget=args.budget, seed=args.seed, **stop), out / f"tune-{controller}",
            workers=args.workers, scheduler=None, quiet=True,
        )  # fmt: skip
        wall = time.perf_counter() - t0
        best = report["best"]
        tunes[controller] = {
            "wall_s": round(wall, 1),
            "load": round(os.getloadavg()[0], 2),
            "evaluations_run": report["evaluations_run"],
            "best_gains": best["gains"] if best else None,
            "best_ise_m2s": best["metrics"]["ise_m2s"] if best else None,
            "start_ise_m2s": report["start"]["metrics"]["ise_m2s"],
        }
        print(f"{controller}: tuned in {wall:.0f} s (load {tunes[controller]['load']}), "
              f"{report['evaluations_run']} runs; disturbance ISE "
              f"{tunes[controller]['start_ise_m2s']:.3g} -> "
              f"{tunes[controller]['best_ise_m2s']:.3g} m^2 s; {best['gains'] if best else '-'}",
              flush=True)  # fmt: skip
        if best is not None:
            full = Params(**{**Params(**sc.gains).as_dict(), **best["gains_raw"]}).as_dict()
            entries.append(Entry(f"{controller} (tuned)", controller, full, "tuned here"))
    result = run_compare(default_entries(list(CONTROLLERS)) + entries, out / "compare")
    table3 = {row["label"]: row["ise_m2s"] for row in result["table3"]}
    tuned = sorted((c for c in CONTROLLERS if f"{c} (tuned)" in table3),
                   key=lambda c: table3[f"{c} (tuned)"])  # fmt: skip
    summary = {
        "budget": args.budget,
        "stop_rule": args.stop_rule,
        "seed": args.seed,
        "tunes": tunes,
        "table3": result["table3"],
        "table2": result["table2"],
        "ordering_published_gains": result["table3_ordering"],
        "ordering_tuned": {
            "paper": list(PAPER_TABLE3_ORDER),
            "measured": tuned,
            "reproduced": tuned == list(PAPER_TABLE3_ORDER),
        },  # fmt: skip
        "bench_engine": result["bench_engine"],
    }
    write_json(out / "table3.json", summary)
    print("\nTable 3 (paper-disturbance ISE, m^2 s):")
    for row in result["table3"]:
        print(f"  {row['label']:24s} {row['ise_m2s']:.4g}   paper {row['paper_ise_m2s']}  "
              f"{'clean' if row['clean'] else 'NOT CLEAN'}")  # fmt: skip
    pub = result["table3_ordering"]
    print(
        f"published gains: {' < '.join(pub['measured']) if pub else '-'}; "
        f"tuned with {args.budget} runs each: {' < '.join(tuned)}; "
        f"paper: {' < '.join(PAPER_TABLE3_ORDER)}"
    )


if __name__ == "__main__":
    main()
