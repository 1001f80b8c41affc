"""Tuning and sweep goals of the bench, measured in one run (issue: gains found by simulation).

Prints, with the load average beside every timing:

1. a default tune of the PID on paper-tracking (whole-process wall time, the
   best set's figures beside the paper's Table 2 and the goals: within +-2 mm
   after every step, first-step 2 % settling <= 0.5 s, overshoot <= 5 %,
   ISE <= 0.0044);
2. a tune of the paper's ILC structure (m0, m1, alpha) within the firmware's
   own bounds: its settling against the paper's gains (goal: 2x faster), and
   the Pareto front of settling against overshoot as evidence (pareto.png);
3. robustness: 200 sweep runs over payload 5-15 kg and supply pressure
   +-10 % for the tuned PID, the tuned ILC and the paper's gains (goal:
   >= 95 % within +-2 mm after every step);
4. scale: sweep throughput with 2 workers against 1 worker on the same
   points, in the same run (goal: >= 1.8x).

Usage: python benchmarks/tune.py [--budget 600] [--samples 200] [--out DIR] [--json FILE]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from host.base.jsonfile import write_json  # noqa: E402
from host.scenarios.scenario import load  # noqa: E402
from host.studies.sweep import Axis, points  # noqa: E402
from host.studies.sweep_report import sweep_and_report  # noqa: E402
from host.studies.tune import TuneSettings, Weights, parse_space  # noqa: E402
from host.studies.tune_report import tune_and_report  # noqa: E402

PAPER = {"rise_time_s": 0.2, "overshoot_pct": 13.5, "settling_time_s": 0.52, "ise_m2s": 0.0044}
PAPER_PID = {"rise_time_s": 0.26, "overshoot_pct": 0.0, "settling_time_s": 0.46, "ise_m2s": 0.0049}


def load_avg() -> str:
    return "load average " + " ".join(f"{x:.2f}" for x in os.getloadavg())


def tune(controller: str, budget: int, out: Path, params: list[str] | None = None) -> dict:
    sc = load("paper-tracking").replace(controller=controller)
    t0 = time.perf_counter()
    report = tune_and_report(
        sc,
        parse_space(params or [], controller),
        Weights(),
        TuneSettings(budget=budget),
        out,
        workers=None,
        scheduler=None,
        quiet=True,
    )
    report["whole_s"] = round(time.perf_counter() - t0, 1)
    return report


def sweep(
    gains: dict[str, int], controller: str, samples: int, out: Path, workers: int | None = None
) -> dict:
    sc = load("paper-tracking").replace(controller=controller)
    axes = [Axis("payload", 5.0, 15.0), Axis("supply_pressure_pa", 6.3e5, 7.7e5)]
    pts = points(axes, samples=samples, grid=None, seed=1)
    return sweep_and_report(
        sc,
        gains,
        axes,
        pts,
        out,
        workers=workers,
        scheduler=None,
        quiet=True,
        gains_file=None,
        seed=1,
    )


def line(label: str, m: dict[str, Any], paper: dict[str, float] | None = None) -> str:
    def f(key: str, spec: str) -> str:
        v = m.get(key)
        return "-" if v is None else format(v, spec)

    text = (
        f"  {label:34s} settling {f('settling_time_s', '.2f'):>5} s  overshoot "
        f"{f('overshoot_pct', '.1f'):>5} %  ISE {f('ise_m2s', '.3g'):>8}  within +-2 mm "
        f"{'yes' if m.get('tracking_within_2mm') else 'no '}"
    )
    if paper:
        text += (
            f"   (paper: {paper['settling_time_s']} s, {paper['overshoot_pct']} %, "
            f"{paper['ise_m2s']})"
        )
    return text


def parse_args() -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--budget", type=int, default=TuneSettings.budget)
    ap.add_argument("--samples", type=int, default=200)
    ap.add_argument("--throughput-samples", type=int, default=40)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--json", type=Path, default=None)
    return ap.parse_args()


def tune_pid(budget: int, out: Path) -> tuple[dict, dict[str, Any]]:
    """1: the PID tuned; (its tune report, its entry in the result)."""
    print(f"1. tune the PID on paper-tracking, budget {budget} ({load_avg()})")
    pid = tune("pid", budget, out / "tune-pid")
    best = pid["best"]["metrics"]
    print(
        f"  {pid['evaluations_run']} runs, {pid['refused']} refused, {pid['whole_s']} s "
        f"whole ({pid['engine']}) ({load_avg()})"
    )
    print(line("paper's PID gains", pid["start"]["metrics"], PAPER_PID))
    print(line("tuned PID", best, PAPER_PID))
    goals = {
        "within_2mm": bool(best.get("tracking_within_2mm")),
        "settling_le_0_5": (best.get("settling_time_s") or 99) <= 0.5,
        "overshoot_le_5": (best.get("overshoot_pct") or 0) <= 5.0,
        "ise_le_0_0044": best["ise_m2s"] <= 0.0044,
        "tune_within_10_min": pid["whole_s"] <= 600,
    }
    print("  goals: " + ", ".join(f"{k} {'met' if v else 'MISSED'}" for k, v in goals.items()))
    entry = {"best": pid["best"], "start": pid["start"], "whole_s": pid["whole_s"], "goals": goals}
    return pid, entry


def tune_ilc(budget: int, out: Path) -> tuple[dict, dict[str, Any]]:
    """2: the ILC's (m0, m1, alpha) tuned; (its tune report, its entry in the result)."""
    print(f"\n2. tune the ILC's (m0, m1, alpha) within the firmware's bounds ({load_avg()})")
    ilc = tune("ilc", budget, out / "tune-ilc")
    paper_settle = ilc["start"]["metrics"].get("settling_time_s")
    tuned_settle = ilc["best"]["metrics"].get("settling_time_s")
    print(line("paper's ILC gains (60, 60, 0.25)", ilc["start"]["metrics"], PAPER))
    print(
        line(
            "tuned ILC " + ", ".join(f"{v:.3g}" for v in ilc["best"]["gains"].values()),
            ilc["best"]["metrics"],
            PAPER,
        )
    )
    faster = (paper_settle / tuned_settle) if paper_settle and tuned_settle else None
    print(
        f"  settling {paper_settle} s -> {tuned_settle} s: "
        f"{'-' if faster is None else f'{faster:.2f}x'} faster (goal 2x); "
        f"{ilc['refused']} candidates refused by the saturation bound and eq. 52; "
        f"evidence: {out / 'tune-ilc' / 'pareto.png'}"
    )
    return ilc, {"best": ilc["best"], "start": ilc["start"], "speedup": faster}


def robustness(pid: dict, ilc: dict, samples: int, out: Path) -> dict[str, Any]:
    """3: the tuned sets and the paper's swept over payload x supply; per set, its entry."""
    print(f"\n3. robustness: {samples} runs, payload 5-15 kg, supply +-10 % ({load_avg()})")
    entries: dict[str, Any] = {}
    for name, report, controller in (
        ("tuned PID", pid, "pid"),
        ("tuned ILC", ilc, "ilc"),
        ("paper's ILC", None, "ilc"),
        ("paper's PID", None, "pid"),
    ):
        gains = (
            {**report["start"]["gains_raw_all"], **report["best"]["gains_raw"]} if report else {}
        )
        sw = sweep(gains, controller, samples, out / f"sweep-{name.replace(' ', '-')}")
        frac = sw["within_2mm_fraction"]
        print(
            f"  {name:12s} within +-2 mm after every step: {frac * 100:5.1f} % of "
            f"{sw['runs']} runs  (goal >= 95 % for the tuned)  {sw['runs_per_s']} runs/s"
        )
        entries[name] = {"within_2mm_fraction": frac, "worst": sw["worst"]}
    return entries


def scale(samples: int, out: Path) -> dict[str, Any]:
    """4: sweep throughput on 1 and on 2 workers, the same points."""
    print(f"\n4. scale: {samples} sweep runs on 1 and on 2 workers ({load_avg()})")
    rates = {}
    for workers in (1, 2):
        sw = sweep({}, "ilc", samples, out / f"scale-{workers}", workers=workers)
        rates[workers] = sw["runs_per_s"]
        print(f"  {workers} worker(s): {rates[workers]} runs/s ({load_avg()})")
    ratio = rates[2] / rates[1] if rates[1] else None
    print(f"  2 workers / 1 worker = {ratio:.2f}x (goal >= 1.8x)" if ratio else "  -")
    return {"runs_per_s": rates, "ratio": ratio}


def main() -> None:
    args = parse_args()
    tmp = tempfile.TemporaryDirectory() if args.out is None else None
    out = Path(tmp.name) if tmp is not None else args.out
    result: dict[str, Any] = {}
    pid, result["pid"] = tune_pid(args.budget, out)
    ilc, result["ilc"] = tune_ilc(args.budget, out)
    result["robustness"] = robustness(pid, ilc, args.samples, out)
    result["scale"] = scale(args.throughput_samples, out)
    if args.json:
        write_json(args.json, result)
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()
