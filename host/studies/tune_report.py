"""A tune run end to end and what it leaves: tune.json, the plots, the gains files, the summary.

:func:`tune_and_report` opens the engine, shows a progress bar (evaluations
done, best cost so far), runs the optimiser (:mod:`host.studies.tune`), then runs the
starting and the best set once more in-process, with their traces, into
``start/`` and ``best/`` (so the best is a bench run like any other), and
writes:

- ``tune.json``: the space, the weights, the optimiser, the best set (raw and
  physical), its cost components and metrics, the starting set's, and every
  evaluation with its gains, cost and metrics (refused ones with the reason);
- ``convergence.png``, ``pareto.png`` (first-step settling against
  overshoot, the Pareto front of the held runs and the goal's corner), and
  ``comparison.png`` (start and best on one axis);
- ``best-gains.json`` (``pneubench gains load`` / ``run --gains`` take it) and
  ``best-gains.toml`` (a ``[gains]`` block for a scenario).

Ctrl-C stops the optimiser cleanly and keeps the best found so far.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any, TypedDict

from rich.console import Console
from rich.markup import escape
from rich.progress import (
    BarColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table

from firmware_model.params import Params
from host.analysis.plots import plot_comparison, plot_convergence, plot_pareto
from host.base.errors import BenchError
from host.base.jsonfile import write_json, write_text
from host.base.outdir import writes_into
from host.bench import engines
from host.bench.lockstep import BenchOptions, BenchResult
from host.gains import save
from host.gains.units import format_physical, physical, resolve, short_name
from host.scenarios.scenario import Scenario
from host.studies.engine import open_client
from host.studies.evaluation import Candidate, EvalResult, evaluation_metrics, options
from host.studies.tune import (
    REFUSED_COST,
    Dimension,
    DimensionJson,
    OptimizerJson,
    StopReason,
    TuneEntry,
    TuneLog,
    Tuner,
    TuneSettings,
    Weights,
    cost_of,
    dims_json,
    gains_block,
    run_tune,
    weights_json,
)

GOAL_SETTLING_S = 0.5
GOAL_OVERSHOOT_PCT = 5.0


class BetterRun(TypedDict):
    """A run better than the best set on both plotted goals (tune.json's
    ``better_on_both_plotted_goals``)."""

    evaluation: int
    gains: dict[str, float]
    gains_raw: dict[str, int]
    settling_time_s: float
    overshoot_pct: float | None
    ise_m2s: float | None
    cost: float


class StartEntry(TypedDict):
    """tune.json's ``start``: the starting set, its cost and the evaluation's metrics."""

    gains_raw_all: dict[str, int]
    gains_raw: dict[str, int]
    gains: dict[str, float]
    cost: float
    components: dict[str, float]
    metrics: EvalResult


class BestEntry(TypedDict):
    """tune.json's ``best``: the lowest-cost set and the evaluation it came from."""

    gains_raw: dict[str, int]
    gains: dict[str, float]
    cost: float
    components: dict[str, float]
    metrics: EvalResult
    evaluation: int


class TuneReport(TypedDict, total=False):
    """tune.json, as :func:`tune_and_report` writes it (``out`` and ``plots`` last)."""

    better_on_both_plotted_goals: list[BetterRun]
    scenario: str
    controller: str
    space: dict[str, DimensionJson]
    weights: dict[str, float]
    engine: str
    bench_engine: dict[str, str | None]
    wall_s: float
    interrupted: bool
    stopped: StopReason
    optimizer: OptimizerJson
    evaluations_run: int
    refused: int
    repeats: int
    start: StartEntry
    best: BestEntry | None
    evaluations: list[TuneEntry]
    out: str
    plots: list[str]


@writes_into("out")
def tune_and_report(
    sc: Scenario,
    dims: list[Dimension],
    weights: Weights,
    settings: TuneSettings,
    out: Path,
    *,
    workers: int | None,
    scheduler: str | None,
    quiet: bool,
    bench_engine: str = engines.DEFAULT,
    firmware: str | None = None,
) -> TuneReport:
    out.mkdir(parents=True, exist_ok=True)
    start_raw = Params(**sc.gains).as_dict()
    bench = engines.resolve(bench_engine, firmware, options(Candidate(sc), out))
    engines.say(bench)
    with open_client(workers=workers, scheduler=scheduler) as engine:
        bar, update = _progress(settings.budget, quiet)
        tuner = Tuner(sc, dims, weights, engine, progress=update, bench=bench)
        try:
            if bar is not None:
                with bar:
                    info = run_tune(tuner, settings)
            else:
                info = run_tune(tuner, settings)
        finally:
            engine_text = engine.description
    log = tuner.log
    # the starting set once, with its trace (start/): its metrics are the evaluation's
    start_run = engines.run(_traced(sc, out / "start", bench), bench.engine)
    report: TuneReport = {
        "better_on_both_plotted_goals": [],
        "scenario": sc.name,
        "controller": sc.controller,
        "space": dims_json(dims),
        "weights": weights_json(weights),
        "engine": engine_text,
        "bench_engine": bench.as_json(),
        **info,
        "evaluations_run": sum(
            1 for e in log.evaluations if "metrics" in e and not e.get("repeat")
        ),
        "refused": log.refused,
        "repeats": log.repeats,
        "start": _start_entry(start_run, start_raw, dims, weights),
        "best": None,
        "evaluations": log.evaluations,
    }
    plots: list[Path] = []
    if log.best is not None:
        plots += _report_best(report, log, log.best, sc, start_run, start_raw, dims, out, bench)
    plots += _tune_plots(log.evaluations, out, title=f"tune {sc.name}: {sc.controller.upper()}")
    report["out"] = str(out)
    report["plots"] = [str(p) for p in plots]
    write_json(out / "tune.json", report)
    if not quiet:
        print_tune(report, out)
    return report


def _start_entry(
    start_run: BenchResult, start_raw: dict[str, int], dims: list[Dimension], weights: Weights
) -> StartEntry:
    """tune.json's ``start``: the starting set (all of it raw, the tuned ones also physical),
    its cost, the cost's components and the evaluation's metrics."""
    start_result = evaluation_metrics(start_run.metrics)
    start_cost, start_parts = cost_of(start_result, weights)
    return {
        "gains_raw_all": start_raw,
        "gains_raw": {d.name: start_raw[d.name] for d in dims},
        "gains": {short_name(d.param): _physical(d, start_raw[d.name]) for d in dims},
        "cost": start_cost,
        "components": start_parts,
        "metrics": start_result,
    }


def _report_best(
    report: TuneReport,
    log: TuneLog,
    best_entry: TuneEntry,
    sc: Scenario,
    start_run: BenchResult,
    start_raw: dict[str, int],
    dims: list[Dimension],
    out: Path,
    bench: engines.Resolved,
) -> list[Path]:
    """The best set into the report, run with its trace beside the start (its plots returned),
    the set that beats the start on both plotted goals, and the gains files."""
    full = Params(**{**start_raw, **best_entry["gains_raw"]})
    report["best"] = {
        "gains_raw": best_entry["gains_raw"],
        "gains": best_entry["gains"],
        "cost": best_entry["cost"],
        "components": best_entry["components"],
        "metrics": best_entry["metrics"],
        "evaluation": best_entry["n"],
    }
    plots = _compare_with_best(sc, start_run, full, out, bench)
    report["better_on_both_plotted_goals"] = dominating(log.evaluations, best_entry)
    if report["better_on_both_plotted_goals"]:
        point = report["better_on_both_plotted_goals"][0]
        save(out / "pareto-gains.json", Params(**{**start_raw, **point["gains_raw"]}))

    save(out / "best-gains.json", full)
    write_text(out / "best-gains.toml", gains_block(full, [d.name for d in dims]))
    return plots


def _tune_plots(evaluations: list[TuneEntry], out: Path, *, title: str) -> list[Path]:
    """convergence.png and pareto.png."""
    costs = [{"n": e["n"], "cost": e["cost"]} for e in evaluations]  # what it plots
    plots = plot_convergence(costs, out, title=title, refused_cost=REFUSED_COST)
    plots += plot_pareto(
        _pareto_points(evaluations),
        out,
        title=title,
        goal=(GOAL_SETTLING_S, GOAL_OVERSHOOT_PCT),
    )
    return plots


def _physical(d: Dimension, raw: int) -> float:
    return float(physical(d.param, raw))


def _progress(budget: int, quiet: bool) -> tuple[Any, Any]:
    if quiet:
        return None, None
    bar = Progress(
        TextColumn("[bold]tune"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} evaluations"),
        TextColumn("best cost {task.fields[best]}"),
        TimeElapsedColumn(),
        TextColumn("at most"),
        TimeRemainingColumn(),
        transient=True,
    )
    task = bar.add_task("tune", total=budget, best="-")
    best = [float("inf")]

    def update(entry: TuneEntry) -> None:
        best[0] = min(best[0], entry["cost"])
        shown = f"{best[0]:.4g}" if best[0] < REFUSED_COST else "-"
        bar.update(task, advance=1, best=shown)

    return bar, update


def dominating(evaluations: Sequence[TuneEntry], best: TuneEntry) -> list[BetterRun]:
    """Runs better than the best set on both goals ``pareto.png`` plots (first-step settling
    and overshoot), held within +-2 mm and clean, fewest cost first (at most 5): the cost
    weighs ISE and the summed settling too, so it may pick a set these beat on both."""
    bm = best["metrics"]
    b_settle, b_os = bm.get("settling_time_s"), float(bm.get("overshoot_pct") or 0.0)
    if b_settle is None:
        return []
    out: list[BetterRun] = []
    for e in evaluations:
        m = e.get("metrics") or {}
        settle = m.get("settling_time_s")
        if e.get("repeat") or "refused" in m or "error" in m or settle is None:
            continue
        if not (m.get("tracking_within_2mm") and m.get("clean")):
            continue
        if settle < b_settle and float(m.get("overshoot_pct") or 0.0) < b_os:
            out.append(
                {
                    "evaluation": e["n"],
                    "gains": e["gains"],
                    "gains_raw": e["gains_raw"],
                    "settling_time_s": settle,
                    "overshoot_pct": m.get("overshoot_pct"),
                    "ise_m2s": m.get("ise_m2s"),
                    "cost": e["cost"],
                }
            )
    return sorted(out, key=lambda d: d["cost"])[:5]


def goals_met(metrics: EvalResult) -> list[tuple[str, bool]]:
    """The summary's goals, each met or not by a run's metrics."""
    ise, settle = metrics.get("ise_m2s"), metrics.get("settling_time_s")
    return [
        ("ISE <= 0.0044 m^2 s (the paper's ILC)", ise is not None and ise <= 0.0044),
        (
            f"first step 2 % settling <= {GOAL_SETTLING_S} s",
            settle is not None and settle <= GOAL_SETTLING_S,
        ),
        (
            f"first step overshoot <= {GOAL_OVERSHOOT_PCT:g} %",
            float(metrics.get("overshoot_pct") or 0.0) <= GOAL_OVERSHOOT_PCT,
        ),
        ("within +-2 mm after every step", bool(metrics.get("tracking_within_2mm"))),
        ("clean run", bool(metrics.get("clean"))),
    ]


def _pareto_points(evaluations: list[TuneEntry]) -> list[tuple[float, float, bool]]:
    pts = []
    for e in evaluations:
        m = e.get("metrics") or {}
        if "refused" in m or "error" in m or not m:
            continue
        settling = m.get("settling_time_s")
        pts.append(
            (
                settling if settling is not None else float("inf"),
                float(m.get("overshoot_pct") or 0.0),
                bool(m.get("tracking_within_2mm")),
            )
        )
    return pts


def _traced(sc: Scenario, out: Path, bench: engines.Resolved) -> BenchOptions:
    """A run of the tune's own with its trace and plots, on the tune's engine and firmware."""
    return BenchOptions(scenario=sc, out_dir=out, plots=True, firmware=bench.firmware)


def _compare_with_best(
    sc: Scenario, start: BenchResult, best: Params, out: Path, bench: engines.Resolved
) -> list[Path]:
    """The best set as a bench run with its trace (best/), beside the starting run, on one plot."""
    runs = []
    best_run = engines.run(
        _traced(sc.replace(gains=best.as_dict()), out / "best", bench), bench.engine
    )
    for label, res in (("start", start), ("best", best_run)):
        if res.series is None:
            raise BenchError(f"the {label} run recorded no frames")
        runs.append((f"{label} (ISE {res.metrics['ise_m2s']:.3g})", res.series))
    return plot_comparison(runs, out, title=f"{sc.name}: starting and tuned gains")


def print_tune(report: TuneReport, out: Path) -> None:
    console = Console()
    if not console.is_terminal:
        console = Console(width=100)
    console.print(
        f"[bold]tune {report['scenario']}: {report['controller'].upper()}[/bold] "
        f"({report['bench_engine']['engine']} engine, {report['bench_engine']['firmware']} "
        f"firmware, {report['engine']}, {report['wall_s']:.1f} s"
        + (", INTERRUPTED" if report["interrupted"] else "")
        + ")"
    )
    console.print(
        f"{report['evaluations_run']} runs, {report['refused']} candidates refused by "
        f"the firmware's validation (not run), {report['repeats']} repeats"
    )
    console.print(escape(f"stopped: {report['stopped']['text']}"))
    best, start = report["best"], report["start"]
    if best is None:
        console.print("[red]no candidate could be run[/red]")
        return
    table = Table(box=None, pad_edge=False)
    for col in ("", "start", "best", "goal", "best meets"):
        table.add_column(escape(col), justify="right" if col else "left")
    for name in best["gains"]:
        p = resolve(name)
        table.add_row(
            f"{name} [{p.unit}]",
            format_physical(p, start["gains_raw"][p.name])
            if "gains_raw" in start
            else f"{start['gains'][name]:g}",
            format_physical(p, best["gains_raw"][p.name]),
            "",
            "",
        )
    sm, bm = start["metrics"], best["metrics"]
    met = dict(goals_met(bm))
    rows = (
        ("cost", start["cost"], best["cost"], ".4g", "", None),
        ("ISE [m^2 s]", sm.get("ise_m2s"), bm.get("ise_m2s"), ".3g", "<= 0.0044",
         "ISE <= 0.0044 m^2 s (the paper's ILC)"),
        ("first step 2 % settling [s]", sm.get("settling_time_s"), bm.get("settling_time_s"),
         ".2f", f"<= {GOAL_SETTLING_S}", f"first step 2 % settling <= {GOAL_SETTLING_S} s"),
        ("first step overshoot [%]", sm.get("overshoot_pct"), bm.get("overshoot_pct"), ".1f",
         f"<= {GOAL_OVERSHOOT_PCT:g}", f"first step overshoot <= {GOAL_OVERSHOOT_PCT:g} %"),
        ("max |error| [mm]", _mm(sm.get("max_abs_error_m")), _mm(bm.get("max_abs_error_m")),
         ".2f", "", None),
    )  # fmt: skip
    for label, a, b, spec, goal, key in rows:
        table.add_row(
            escape(label),
            "-" if a is None else format(a, spec),
            "-" if b is None else format(b, spec),
            escape(goal),
            "" if key is None else _met(met[key]),
        )
    for label in ("within +-2 mm after every step", "clean run"):
        key = "tracking_within_2mm" if label.startswith("within") else "clean"
        table.add_row(label, _yes(sm.get(key)), _yes(bm.get(key)), "yes", _met(met[label]))
    console.print(table)
    n_met = sum(met.values())
    missed = [g for g, ok in met.items() if not ok]
    console.print(
        f"the best set meets {n_met} of {len(met)} goals"
        + (escape(f"; not: {', '.join(missed)}") if missed else "")
    )
    parts = ", ".join(f"{k} {v:.3g}" for k, v in best["components"].items())
    console.print(f"best cost = {parts}")
    _print_dominating(console, report)
    console.print(
        f"wrote {out / 'tune.json'}, {out / 'best-gains.json'} (pneubench run "
        f"--gains), {out / 'best-gains.toml'}, convergence.png, pareto.png, "
        "comparison.png" + (", pareto-gains.json" if report.get("better_on_both_plotted_goals")
                            else "")
    )  # fmt: skip


def _print_dominating(console: Console, report: TuneReport) -> None:
    better = report.get("better_on_both_plotted_goals") or []
    best = report["best"]
    if not better or best is None:  # a run beats the best only where there is a best
        return
    b = best["metrics"]
    d = better[0]
    gains = ", ".join(
        f"{k} {format_physical(resolve(k), d['gains_raw'][resolve(k).name])}" for k in d["gains"]
    )
    console.print(
        escape(
            f"{len(better)} run(s) beat the best on both goals pareto.png plots; the cheapest, "
            f"evaluation {d['evaluation']} ({gains}): settling {d['settling_time_s']:.2f} s, "
            f"overshoot {d['overshoot_pct']:.1f} % against {b['settling_time_s']:.2f} s, "
            f"{b['overshoot_pct']:.1f} %, at a cost of {d['cost']:.4g} against "
            f"{best['cost']:.4g} (ISE {d['ise_m2s']:.3g} against "
            f"{b['ise_m2s']:.3g}; the cost also sums every step's settling): its set is "
            "pareto-gains.json (pneubench run --gains)"
        )
    )


def _met(ok: bool) -> str:
    return "[green]yes[/green]" if ok else "[red]no[/red]"


def _mm(x: float | None) -> float | None:
    return None if x is None else x * 1e3


def _yes(x: Any) -> str:
    return "yes" if x else "no"
