"""A sweep end to end and what it leaves: sweep.json, the worst case as a runnable scenario, plots.

:func:`sweep_and_report` runs every point on the engine (progress bar:
runs done, runs within +-2 mm so far), then writes ``sweep.json`` (the axes,
the points with their metrics, the distributions, the fractions, the worst
case), ``worst-case.json`` (the worst point's scenario with every override
applied: ``pneubench run --scenario worst-case.json`` reproduces it exactly,
and the summary prints that command) and the plots.  Ctrl-C stops it and
keeps what finished.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, TypedDict

from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from host.analysis.plots import plot_sweep
from host.base.jsonfile import write_json
from host.base.outdir import writes_into
from host.bench import engines
from host.scenarios.scenario import Scenario, freeze
from host.studies.engine import Stopped, open_client
from host.studies.evaluation import Candidate, EvalResult, evaluate, options
from host.studies.sweep import Axis, SweepSummary, candidate, summarize


class SweepPoint(TypedDict):
    point: dict[str, float]
    metrics: EvalResult


class SweepReport(SweepSummary):
    """sweep.json: the sweep's set-up, its statistics (:class:`host.studies.sweep.SweepSummary`,
    whose keys it takes) and every point's result."""

    scenario: str
    controller: str
    gains_file: str | None
    axes: dict[str, dict[str, float]]
    seed: int
    engine: str
    bench_engine: dict[str, str | None]
    wall_s: float
    runs_per_s: float | None
    interrupted: bool
    points: list[SweepPoint]


@writes_into("out")
def sweep_and_report(
    sc: Scenario,
    gains: dict[str, int],
    axes: list[Axis],
    pts: list[dict[str, float]],
    out: Path,
    *,
    workers: int | None,
    scheduler: str | None,
    quiet: bool,
    gains_file: Path | None,
    seed: int,
    bench_engine: str = engines.DEFAULT,
    firmware: str | None = None,
) -> SweepReport:
    import time

    out.mkdir(parents=True, exist_ok=True)
    probe = candidate(sc, pts[0], gains) if pts else Candidate(sc, gains=gains)
    bench = engines.resolve(bench_engine, firmware, options(probe, out))
    engines.say(bench)
    tasks = [candidate(sc, p, gains, bench) for p in pts]
    results: list[EvalResult | None] = [None] * len(tasks)
    interrupted = False
    with open_client(workers=workers, scheduler=scheduler) as engine:
        engine_text = engine.description
        t0 = time.perf_counter()  # the runs' throughput, without the cluster's start
        bar, update = _progress(len(tasks), quiet)

        def done(i: int, result: EvalResult) -> None:
            results[i] = result
            if update is not None:
                update(result)

        try:
            if bar is not None:
                with bar:
                    engine.map(evaluate, tasks, progress=done)
            else:
                engine.map(evaluate, tasks, progress=done)
        except Stopped:
            interrupted = True
        wall = time.perf_counter() - t0
    finished = [(p, r) for p, r in zip(pts, results, strict=True) if r is not None]
    summary = summarize([p for p, _ in finished], [r for _, r in finished])
    report: SweepReport = {
        "scenario": sc.name,
        "controller": sc.controller,
        "gains_file": str(gains_file) if gains_file else None,
        "axes": {a.name: {"lo": a.lo, "hi": a.hi} for a in axes},
        "seed": seed,
        "engine": engine_text,
        "bench_engine": bench.as_json(),
        "wall_s": round(wall, 2),
        "runs_per_s": round(len(finished) / wall, 3) if wall > 0 else None,
        "interrupted": interrupted,
        **summary,
        "points": [{"point": p, "metrics": r} for p, r in finished],
    }
    worst = summary["worst"]
    if worst is not None:
        path = freeze(candidate(sc, worst["point"], gains).resolved(), out / "worst-case.json")
        worst["command"] = (  # the same object as report["worst"]
            f"pneubench run --scenario {path} --out {path.with_name('worst-case-run')}"
        )
    write_json(out / "sweep.json", report)

    plot_sweep(
        [p for p, _ in finished],
        [r for _, r in finished],
        [a.name for a in axes],
        out,
        title=f"sweep {sc.name}: {sc.controller.upper()}",
    )
    if not quiet:
        print_sweep(report, out)
    return report


def _progress(total: int, quiet: bool) -> tuple[Any, Any]:
    if quiet:
        return None, None
    bar = Progress(
        TextColumn("[bold]sweep"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} runs"),
        TextColumn("{task.fields[held]} within +-2 mm"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        transient=True,
    )
    task = bar.add_task("sweep", total=total, held=0)
    held = [0]

    def update(result: EvalResult) -> None:
        held[0] += 1 if result.get("within_2mm") else 0
        bar.update(task, advance=1, held=held[0])

    return bar, update


def print_sweep(report: SweepReport, out: Path) -> None:
    console = Console()
    if not console.is_terminal:
        console = Console(width=100)
    frac = report["within_2mm_fraction"]
    console.print(
        f"[bold]sweep {report['scenario']}: {report['controller'].upper()}[/bold] "
        f"{report['runs']} runs ({report['bench_engine']['engine']} engine, "
        f"{report['engine']}, {report['wall_s']:.1f} s, "
        f"{report['runs_per_s']} runs/s)" + (", INTERRUPTED" if report["interrupted"] else "")
    )
    clean = report["clean_fraction"]  # None exactly when frac is (no run finished)
    if frac is not None and clean is not None:
        colour = "green" if frac >= 0.95 else "red"
        console.print(
            f"[{colour}]within +-2 mm after every step (and uninterrupted): "
            f"{frac * 100:.1f} %[/{colour}]; clean: "
            f"{clean * 100:.1f} %; failed to run: "
            f"{report['failed']}"
        )
    table = Table(box=None, pad_edge=False)
    for col in ("metric", "p5", "p50", "p95", "max"):
        table.add_column(col, justify="left" if col == "metric" else "right")
    for key, d in report["distribution"].items():
        if d is None:
            continue
        table.add_row(escape(key), *(f"{d[q]:.4g}" for q in ("p5", "p50", "p95", "max")))
    console.print(table)
    worst = report.get("worst")
    if worst:
        point = ", ".join(f"{k}={v:.6g}" for k, v in worst["point"].items())
        m = worst["metrics"]
        console.print(
            f"worst case: {point}: max |error| "
            f"{(m.get('max_abs_error_m') or 0) * 1e3:.2f} mm, within +-2 mm: "
            f"{'yes' if m.get('within_2mm') else 'no'}"
        )
        print(f"  reproduce it: {worst['command']}", flush=True)  # whole, to copy
    console.print(f"wrote {out / 'sweep.json'}, sweep.png, sweep_hist.png")
