"""The paper's ILC law (eq. 58) against the tuning goals, over >= 20,000 evaluations on the kernel.

Goals (issue 28), on paper-tracking, the first step from rest to 0.1 m:
2 % settling <= 0.45 s, overshoot <= 5 %, within +-2 mm after every step,
and robust: >= 95 % of 200 runs over payload 5-15 kg and supply pressure
+-10 % within +-2 mm after every step.

The law has three parameters, ``u = (1 - alpha) u[n-1] + m0 e[n] + m1 e[n-1]``
(saturated at u_max); the firmware's commit validation bounds them (below).
Evaluated, each a whole lock-step run on the kernel engine (Dask,
``--workers``), every set the firmware's validation accepts:

1. a scrambled Sobol sample (``--sample``) of the bounds the firmware's
   validation leaves (:data:`BOUNDS`: eq. 56's saturation bound keeps |m0|,
   |m1| <= u_max / 0.2 m = 60 V/m), alpha denser near 0;
2. differential evolution (:mod:`host.studies.tune`, ``--budget``) over the
   same bounds (its cost: ISE and the goals' penalties);
3. the Pareto front of first-step settling against overshoot, among the runs
   held within +-2 mm after every step and clean; the best sets by settling
   with overshoot <= 5 % and by overshoot with settling <= 0.45 s;
4. robustness: 200 runs of each best set over payload x supply (Latin
   hypercube), the fraction within +-2 mm after every step and the fraction
   meeting all three nominal goals;
5. the most robust set the bounds hold: ``--screen`` held sets nearest the
   nominal goals and as many drawn at random from the held ones, each run on
   ``--screen-runs`` plants of the same range; the one held most often is run
   on the 200 (step 4), so the front states the best robustness the law can
   reach, not only that of the nominally best set.

Differential evolution spends its whole budget (its stop rule off: ``tol``
and ``patience`` 0), so sample + budget is the number of evaluations.

Writes ``front.json`` and ``pareto.png`` into ``--out``; prints the verdicts
with the wall time and load average.

Usage: nice -n 10 python benchmarks/ilc_front.py [--sample 16384] [--budget 6000]
       [--screen 48] [--screen-runs 40] [--workers 2] [--out runs/ilc-front]
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from host.analysis.plots import pareto_front, plot_pareto  # noqa: E402
from host.base.jsonfile import write_json  # noqa: E402
from host.bench import engines  # noqa: E402
from host.gains.units import physical  # noqa: E402
from host.scenarios.scenario import Scenario, load  # noqa: E402
from host.studies.engine import Engine, open_client  # noqa: E402
from host.studies.evaluation import Candidate, evaluate, options, refusal  # noqa: E402
from host.studies.sweep import Axis, candidate, points, summarize  # noqa: E402
from host.studies.tune import (  # noqa: E402
    Tuner,
    TuneSettings,
    Weights,
    parse_space,
    raw_of,
    run_tune,
)

SETTLE_GOAL_S = 0.45
OVERSHOOT_GOAL_PCT = 5.0
ROBUST_GOAL = 0.95
ROBUST_AXES = [Axis("payload", 5.0, 15.0), Axis("supply_pressure_pa", 6.3e5, 7.7e5)]


def load_avg() -> float:
    return os.getloadavg()[0]


BOUNDS = {"ilc_m0": (0.001, 60.0), "ilc_m1": (-60.0, 60.0), "ilc_alpha": (0.0, 0.9999)}
"""The law's parameters as the firmware's validation bounds them (u_max 12 V): eq. 56's
saturation bound |m0|, |m1| <= u_max / 0.2 m = 60 V/m, eq. 52's rho (m0 > 0) and sigma."""


def sobol_sets(n: int, seed: int) -> list[dict[str, int]]:
    """Raw (m0, m1, alpha) sets of a scrambled Sobol sample of :data:`BOUNDS`, alpha denser
    near 0 (the integrating end of the law: alpha = u^2)."""
    from scipy.stats import qmc

    dims = parse_space([f"{k}={lo:g}:{hi:g}" for k, (lo, hi) in BOUNDS.items()], "ilc")
    unit = qmc.Sobol(d=3, scramble=True, seed=seed).random(n)
    (m0_lo, m0_hi), (m1_lo, m1_hi), (_, a_hi) = BOUNDS.values()
    return [
        raw_of(dims, (m0_lo + u0 * (m0_hi - m0_lo), m1_lo + u1 * (m1_hi - m1_lo), a_hi * u2**2))
        for u0, u1, u2 in unit
    ]


def goals_met(m: dict[str, Any]) -> bool:
    s, o = m.get("settling_time_s"), m.get("overshoot_pct")
    return bool(
        m.get("tracking_within_2mm") and m.get("clean") and s is not None and o is not None
        and s <= SETTLE_GOAL_S and o <= OVERSHOOT_GOAL_PCT
    )  # fmt: skip


def held(m: dict[str, Any]) -> bool:
    return bool(m.get("tracking_within_2mm") and m.get("clean"))


def parse_args() -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sample", type=int, default=16384, help="Sobol points (a power of 2 best)")
    ap.add_argument("--budget", type=int, default=6000, help="differential evolution's budget")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--robust", type=int, default=200, help="runs per robustness sweep")
    ap.add_argument("--screen", type=int, default=48, help="held sets screened for robustness (x2)")
    ap.add_argument("--screen-runs", type=int, default=40, help="plants per screened set")
    ap.add_argument("--out", type=Path, default=Path("runs/ilc-front"))
    return ap.parse_args()


@dataclass
class Study:
    """What every stage runs on: the scenario, the bench, the Dask engine, the options."""

    sc: Scenario
    bench: engines.Resolved
    engine: Engine
    args: argparse.Namespace

    def candidate(self, point: dict[str, float], gains: dict[str, int]) -> Candidate:
        return candidate(self.sc, point, gains, self.bench)


def sample_stage(study: Study) -> tuple[list[dict[str, Any]], int]:
    """1: the Sobol sample the firmware accepts, each run; (evaluations, sets refused)."""
    sc, bench, args = study.sc, study.bench, study.args
    sets = [g for g in sobol_sets(args.sample, args.seed) if refusal({**sc.gains, **g}) is None]
    tasks = [Candidate(sc, gains=g, engine=bench.engine, firmware=bench.firmware) for g in sets]
    results = study.engine.map(evaluate, tasks)
    evaluations = [{"stage": "sample", "gains_raw": g, "metrics": m}
                   for g, m in zip(sets, results, strict=True)]  # fmt: skip
    return evaluations, args.sample - len(sets)


def evolution_stage(study: Study) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """2: differential evolution over the same bounds, from its own seed, its whole budget
    spent; (its evaluations, its summary)."""
    dims = parse_space([f"{k}={lo:g}:{hi:g}" for k, (lo, hi) in BOUNDS.items()], "ilc")
    tuner = Tuner(study.sc, dims, Weights(), study.engine, bench=study.bench)
    settings = TuneSettings(budget=study.args.budget, seed=study.args.seed, tol=0.0, patience=0)
    info = run_tune(tuner, settings)
    evaluations = [{"stage": "evolution", "gains_raw": e["gains_raw"], "metrics": e["metrics"]}
                   for e in tuner.log.evaluations
                   if "metrics" in e and not e.get("repeat")]  # fmt: skip
    return evaluations, info


@dataclass
class Screened:
    """One screened set and the runs of it on the screen's plants."""

    entry: dict[str, Any]
    runs: list[dict[str, Any]]

    def within_2mm_fraction(self) -> float:
        return sum(bool(r.get("within_2mm")) for r in self.runs) / len(self.runs)

    def all_goals_fraction(self) -> float:
        return sum(goals_met(r) for r in self.runs) / len(self.runs)

    def row(self) -> dict[str, Any]:
        m = self.entry["metrics"]
        return {
            "gains": _physical(self.entry["gains_raw"]),
            "nominal": {k: m[k] for k in ("settling_time_s", "overshoot_pct", "max_abs_error_m")},
            "nominal_goals_met": goals_met(m),
            "within_2mm_fraction": self.within_2mm_fraction(),
            "all_goals_fraction": self.all_goals_fraction(),
        }


def run_screen(study: Study, chosen: list[dict[str, Any]]) -> tuple[list[Screened], int]:
    """Each chosen set run on the same ``--screen-runs`` plants, the runs given back set by
    set; (the sets, the plants each)."""
    args = study.args
    few = points(ROBUST_AXES, samples=args.screen_runs, grid=None, seed=args.seed + 1)
    tasks = [(k, study.candidate(p, e["gains_raw"])) for k, e in enumerate(chosen) for p in few]
    results = study.engine.map(evaluate, [t for _, t in tasks]) if tasks else []
    runs: list[list[dict[str, Any]]] = [[] for _ in chosen]
    for (k, _), result in zip(tasks, results, strict=True):
        runs[k].append(result)
    return [Screened(e, r) for e, r in zip(chosen, runs, strict=True)], len(few)


def screen_stage(
    study: Study, evaluations: list[dict[str, Any]]
) -> tuple[dict[str, Any] | None, dict[str, Any]]:
    """5 (run first): the held set that stays within +-2 mm on the most varied plants;
    (that set or None, the screen's report)."""
    screened, plants = run_screen(study, _screen(evaluations, study.args.screen, study.args.seed))
    # most robust first, then most often meeting every goal; a tie: the later-screened first
    ranked = sorted(
        range(len(screened)),
        key=lambda k: (screened[k].within_2mm_fraction(), screened[k].all_goals_fraction(), k),
        reverse=True,
    )
    report: dict[str, Any] = {
        "sets": len(screened),
        "plants_each": plants,
        "table": [screened[k].row() for k in ranked],
    }
    if not ranked:
        return None, report
    top = screened[ranked[0]]
    report |= {"best_within_2mm_fraction": top.within_2mm_fraction(),
               "best_all_goals_fraction": top.all_goals_fraction()}  # fmt: skip
    return top.entry, report


def robust_stage(study: Study, best: dict[str, dict[str, Any] | None]) -> dict[str, Any]:
    """4: ``--robust`` runs of each best set over payload x supply; per label, the summary."""
    robust = {}
    pts = points(ROBUST_AXES, samples=study.args.robust, grid=None, seed=study.args.seed)
    swept: dict[tuple[tuple[str, int], ...], dict[str, Any]] = {}
    for label, entry in best.items():
        if entry is None:
            continue
        gains = entry["gains_raw"]
        key = tuple(sorted(gains.items()))
        if key not in swept:  # one set best by several measures is swept once
            runs = study.engine.map(evaluate, [study.candidate(p, gains) for p in pts])
            summary = summarize(pts, runs)
            summary["all_goals_fraction"] = sum(goals_met(r) for r in runs) / len(runs)
            summary.pop("worst", None)
            swept[key] = summary
        robust[label] = swept[key]
    return robust


def ran_of(evaluations: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The evaluations that ran (neither refused nor an error)."""
    return [e for e in evaluations
            if "refused" not in e["metrics"] and "error" not in e["metrics"]]  # fmt: skip


def front_points(ran: list[dict[str, Any]]) -> list[tuple[float, float]]:
    """(settling, overshoot) of the runs held within +-2 mm, clean, and settled."""
    return [(e["metrics"]["settling_time_s"], e["metrics"]["overshoot_pct"]) for e in ran
            if held(e["metrics"]) and e["metrics"]["settling_time_s"] is not None]  # fmt: skip


def plot(ran: list[dict[str, Any]], out: Path) -> None:
    """pareto.png: every run, settling against overshoot, the held ones marked."""
    plot_pareto(
        [(e["metrics"]["settling_time_s"] if e["metrics"]["settling_time_s"] is not None
          else math.inf, float(e["metrics"]["overshoot_pct"] or 0.0), held(e["metrics"]))
         for e in ran],
        out, title=f"paper-tracking, ILC (eq. 58): {len(ran)} runs",
        goal=(SETTLE_GOAL_S, OVERSHOOT_GOAL_PCT),
    )  # fmt: skip


@dataclass
class Outcome:
    """What the stages found, before it is reported."""

    evaluations: list[dict[str, Any]]
    refused: int
    info: dict[str, Any]
    best: dict[str, dict[str, Any] | None]
    robust: dict[str, Any]
    screen: dict[str, Any]
    wall_s: dict[str, float]


def run_study(study: Study) -> Outcome:
    """The stages in order, timed: sample, evolution, screen, robustness."""
    t0 = time.perf_counter()
    evaluations, refused = sample_stage(study)
    t_sample = time.perf_counter() - t0
    found, info = evolution_stage(study)
    evaluations += found
    t_search = time.perf_counter() - t0
    best = _best(evaluations)
    most_robust, screen_report = screen_stage(study, evaluations)
    if most_robust is not None:
        best["most_robust"] = most_robust
    robust = robust_stage(study, best)
    wall = time.perf_counter() - t0
    walls = {"sample": round(t_sample, 1), "search": round(t_search, 1), "all": round(wall, 1)}
    return Outcome(evaluations, refused, info, best, robust, screen_report, walls)


def front_report(o: Outcome, ran: list[dict[str, Any]], bench: engines.Resolved) -> dict[str, Any]:
    """front.json's content."""
    front_pts = front_points(ran)
    return {
        "evaluations": len(o.evaluations),
        "refused_before_running": o.refused,
        "errors": sum(1 for e in o.evaluations if "error" in e["metrics"]),
        "held_runs": len(front_pts),
        "goals_met_nominal": sum(goals_met(e["metrics"]) for e in ran),
        "nominal_goal_sets": [
            {
                "gains": _physical(e["gains_raw"]),
                **{k: e["metrics"][k] for k in ("settling_time_s", "overshoot_pct")},
            }
            for e in ran
            if goals_met(e["metrics"])
        ],  # fmt: skip
        "front": [
            {"settling_time_s": s, "overshoot_pct": o} for s, o in sorted(pareto_front(front_pts))
        ],
        "best": {
            k: (None if v is None else {**v, "gains": _physical(v["gains_raw"])})
            for k, v in o.best.items()
        },  # fmt: skip
        "robust": o.robust,
        "screen": o.screen,
        "evolution": o.info,
        "bounds": BOUNDS,
        "wall_s": o.wall_s,
        "load_average_end": round(load_avg(), 2),
        "bench_engine": bench.as_json(),
    }


def main() -> None:
    args = parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    sc = load("paper-tracking").replace(controller="ilc")
    bench = engines.resolve("kernel", None, options(Candidate(sc)))
    engines.say(bench)
    with open_client(workers=args.workers) as engine:
        outcome = run_study(Study(sc, bench, engine, args))
    ran = ran_of(outcome.evaluations)
    plot(ran, args.out)
    report = front_report(outcome, ran, bench)
    write_json(args.out / "front.json", report)
    _print(report)


def _physical(raw: dict[str, int]) -> dict[str, float]:
    from firmware_model.params import PARAM_BY_NAME

    return {k.removesuffix("_q16"): float(physical(PARAM_BY_NAME[k], v)) for k, v in raw.items()}


def _best(evaluations: list[dict[str, Any]]) -> dict[str, dict[str, Any] | None]:
    """The fastest set with overshoot <= 5 %, the flattest with settling <= 0.45 s, and the
    one nearest the goal's corner (largest shortfall, each relative to its goal, least)."""
    ran = [e for e in evaluations if held(e["metrics"]) and e["metrics"]["settling_time_s"]]

    def s(e: dict[str, Any]) -> float:
        return float(e["metrics"]["settling_time_s"])

    def o(e: dict[str, Any]) -> float:
        return float(e["metrics"]["overshoot_pct"] or 0.0)

    by_settling = [e for e in ran if o(e) <= OVERSHOOT_GOAL_PCT]
    by_overshoot = [e for e in ran if s(e) <= SETTLE_GOAL_S]
    nearest = min(ran, key=lambda e: max(s(e) / SETTLE_GOAL_S, o(e) / OVERSHOOT_GOAL_PCT),
                  default=None)  # fmt: skip
    return {
        "fastest_within_overshoot": min(by_settling, key=s, default=None),
        "flattest_within_settling": min(by_overshoot, key=o, default=None),
        "nearest_the_goal": nearest,
    }


def _screen(evaluations: list[dict[str, Any]], k: int, seed: int) -> list[dict[str, Any]]:
    """The ``k`` held sets nearest the nominal goals, and ``k`` more drawn from the rest of
    the held ones (the most robust set need not be nominally good)."""
    import random

    ran = [e for e in evaluations if held(e["metrics"]) and e["metrics"]["settling_time_s"]]

    def shortfall(e: dict[str, Any]) -> float:
        m = e["metrics"]
        return max(
            m["settling_time_s"] / SETTLE_GOAL_S, (m["overshoot_pct"] or 0.0) / OVERSHOOT_GOAL_PCT
        )

    ran.sort(key=shortfall)
    rest = ran[k:]
    return ran[:k] + random.Random(seed).sample(rest, min(k, len(rest)))


def _print(r: dict[str, Any]) -> None:
    print(f"{r['evaluations']} evaluations ({r['refused_before_running']} sets refused by the "
          f"firmware before running, {r['errors']} errors), {r['held_runs']} held within +-2 mm "
          f"and clean; wall {r['wall_s']['all']} s, load {r['load_average_end']}")  # fmt: skip
    print(f"nominal goals (settling <= {SETTLE_GOAL_S} s, overshoot <= {OVERSHOOT_GOAL_PCT} %, "
          f"within +-2 mm): met by {r['goals_met_nominal']} sets")  # fmt: skip
    for label, b in r["best"].items():
        if b is None:
            print(f"  {label}: none")
            continue
        m = b["metrics"]
        rob = r["robust"].get(label) or {}
        print(f"  {label}: {b['gains']}: settling {m['settling_time_s']} s, overshoot "
              f"{m['overshoot_pct']} %; robust: {rob.get('within_2mm_fraction')} within +-2 mm, "
              f"{rob.get('all_goals_fraction')} all goals")  # fmt: skip
    print(
        "front (settling s, overshoot %):",
        ", ".join(f"({p['settling_time_s']:.2f}, {p['overshoot_pct']:.1f})" for p in r["front"]),
    )


if __name__ == "__main__":
    main()
