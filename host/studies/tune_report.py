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

from pathlib import Path
from typing import Any

from firmware_model.params import Params
from host.analysis.plots import plot_comparison, plot_convergence, plot_pareto
from host.bench.lockstep import BenchOptions, BenchResult, run
from host.errors import BenchError
from host.gains import save
from host.gains.units import physical, resolve, short_name
from host.jsonfile import write_json, write_text
from host.scenario import Scenario
from host.studies.engine import open_client
from host.studies.evaluation import evaluation_metrics
from host.studies.tune import (
    REFUSED_COST,
    Dimension,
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
) -> dict[str, Any]:
    out.mkdir(parents=True, exist_ok=True)
    start_raw = Params(**sc.gains).as_dict()
    with open_client(workers=workers, scheduler=scheduler) as engine:
        bar, update = _progress(settings.budget, quiet)
        tuner = Tuner(sc, dims, weights, engine, progress=update)
        try:
            if bar is not None:
                with bar:
                    info = run_tune(tuner, settings)
            else:
                info = run_tune(tuner, settings)
        finally:
            engine_text = engine.description
    log = tuner.log
    best_entry = log.best
    # the starting set once, with its trace (start/): its metrics are the evaluation's
    start_run = run(BenchOptions(scenario=sc, out_dir=out / "start", plots=True))
    start_result = evaluation_metrics(start_run.metrics)
    start_cost, start_parts = cost_of(start_result, weights)
    report: dict[str, Any] = {
        "scenario": sc.name,
        "controller": sc.controller,
        "space": dims_json(dims),
        "weights": weights_json(weights),
        "engine": engine_text,
        **info,
        "evaluations_run": sum(
            1 for e in log.evaluations if "metrics" in e and not e.get("repeat")
        ),
        "refused": log.refused,
        "repeats": log.repeats,
        "start": {
            "gains_raw_all": start_raw,
            "gains": {short_name(d.param): _physical(d, start_raw[d.name]) for d in dims},
            "cost": start_cost,
            "components": start_parts,
            "metrics": start_result,
        },
        "best": None,
        "evaluations": log.evaluations,
    }
    plots: list[Path] = []
    if best_entry is not None:
        full = Params(**{**start_raw, **best_entry["gains_raw"]})
        report["best"] = {
            "gains_raw": best_entry["gains_raw"],
            "gains": best_entry["gains"],
            "cost": best_entry["cost"],
            "components": best_entry["components"],
            "metrics": best_entry["metrics"],
            "evaluation": best_entry["n"],
        }
        plots += _compare_with_best(sc, start_run, full, out)

        save(out / "best-gains.json", full)
        write_text(out / "best-gains.toml", gains_block(full, [d.name for d in dims]))

    title = f"tune {sc.name}: {sc.controller.upper()}"
    plots += plot_convergence(log.evaluations, out, title=title, refused_cost=REFUSED_COST)
    plots += plot_pareto(
        _pareto_points(log.evaluations),
        out,
        title=title,
        goal=(GOAL_SETTLING_S, GOAL_OVERSHOOT_PCT),
    )
    report["out"] = str(out)
    report["plots"] = [str(p) for p in plots]
    write_json(out / "tune.json", report)
    if not quiet:
        print_tune(report, out)
    return report


def _physical(d: Dimension, raw: int) -> float:
    return float(physical(d.param, raw))


def _progress(budget: int, quiet: bool) -> tuple[Any, Any]:
    if quiet:
        return None, None
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    bar = Progress(
        TextColumn("[bold]tune"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} evaluations"),
        TextColumn("best cost {task.fields[best]}"),
        TimeElapsedColumn(),
        transient=True,
    )
    task = bar.add_task("tune", total=budget, best="-")
    best = [float("inf")]

    def update(entry: dict[str, Any]) -> None:
        best[0] = min(best[0], entry["cost"])
        shown = f"{best[0]:.4g}" if best[0] < REFUSED_COST else "-"
        bar.update(task, advance=1, best=shown)

    return bar, update


def _pareto_points(evaluations: list[dict[str, Any]]) -> list[tuple[float, float, bool]]:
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


def _compare_with_best(sc: Scenario, start: BenchResult, best: Params, out: Path) -> list[Path]:
    """The best set as a bench run with its trace (best/), beside the starting run, on one plot."""
    runs = []
    best_run = run(BenchOptions(scenario=sc.replace(gains=best.as_dict()), out_dir=out / "best"))
    for label, res in (("start", start), ("best", best_run)):
        if res.series is None:
            raise BenchError(f"the {label} run recorded no frames")
        runs.append((f"{label} (ISE {res.metrics['ise_m2s']:.3g})", res.series))
    return plot_comparison(runs, out, title=f"{sc.name}: starting and tuned gains")


def print_tune(report: dict[str, Any], out: Path) -> None:
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    console = Console()
    if not console.is_terminal:
        console = Console(width=100)
    console.print(
        f"[bold]tune {report['scenario']}: {report['controller'].upper()}[/bold] "
        f"({report['engine']}, {report['wall_s']:.1f} s"
        + (", INTERRUPTED" if report["interrupted"] else "")
        + ")"
    )
    console.print(
        f"{report['evaluations_run']} runs, {report['refused']} candidates refused by "
        f"the firmware's validation (not run), {report['repeats']} repeats"
    )
    best, start = report["best"], report["start"]
    if best is None:
        console.print("[red]no candidate could be run[/red]")
        return
    table = Table(box=None, pad_edge=False)
    for col in ("", "start", "best", "goal"):
        table.add_column(escape(col), justify="right" if col else "left")
    for name in best["gains"]:
        p = resolve(name)
        table.add_row(
            f"{name} [{p.unit}]",
            f"{start['gains'][name]:g}",
            f"{best['gains'][name]:g}",
            "",
        )
    sm, bm = start["metrics"], best["metrics"]
    rows = (
        ("cost", start["cost"], best["cost"], ".4g", ""),
        ("ISE [m^2 s]", sm.get("ise_m2s"), bm.get("ise_m2s"), ".3g", "<= 0.0044"),
        (
            "first step 2 % settling [s]",
            sm.get("settling_time_s"),
            bm.get("settling_time_s"),
            ".2f",
            f"<= {GOAL_SETTLING_S}",
        ),
        (
            "first step overshoot [%]",
            sm.get("overshoot_pct"),
            bm.get("overshoot_pct"),
            ".1f",
            f"<= {GOAL_OVERSHOOT_PCT:g}",
        ),
        (
            "max |error| [mm]",
            _mm(sm.get("max_abs_error_m")),
            _mm(bm.get("max_abs_error_m")),
            ".2f",
            "",
        ),
    )
    for label, a, b, spec, goal in rows:
        table.add_row(
            escape(label),
            "-" if a is None else format(a, spec),
            "-" if b is None else format(b, spec),
            escape(goal),
        )
    table.add_row(
        "within +-2 mm after every step",
        _yes(sm.get("tracking_within_2mm")),
        _yes(bm.get("tracking_within_2mm")),
        "yes",
    )
    table.add_row("clean run", _yes(sm.get("clean")), _yes(bm.get("clean")), "yes")
    console.print(table)
    parts = ", ".join(f"{k} {v:.3g}" for k, v in best["components"].items())
    console.print(f"best cost = {parts}")
    console.print(
        f"wrote {out / 'tune.json'}, {out / 'best-gains.json'} (pneubench run "
        f"--gains), {out / 'best-gains.toml'}, convergence.png, pareto.png, "
        "comparison.png"
    )


def _mm(x: float | None) -> float | None:
    return None if x is None else x * 1e3


def _yes(x: Any) -> str:
    return "yes" if x else "no"
