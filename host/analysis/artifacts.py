"""A run's files, written once after it has been computed: metrics.json and the plots.

Compute, then write: a runner returns a :class:`~host.analysis.results.RunResult`
(the metrics and the series they came from; its trace was streamed to disk while it
ran, so nothing logged is lost on a crash), and :func:`write_artifacts` writes the rest
of the run's folder from it, once.  ``pneubench run`` (both runners) and ``pneubench
report`` write through here; an evaluation on a worker writes nothing.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from host.analysis.metrics import Series
from host.analysis.plots import plot_run, plot_timing, plot_trials
from host.analysis.results import Metrics, RunResult
from host.analysis.summary import title
from host.jsonfile import write_json

METRICS_NAME = "metrics.json"


@dataclass(frozen=True)
class Artifacts:
    """What :func:`write_artifacts` wrote."""

    metrics_path: Path
    plot_paths: list[Path] = field(default_factory=list)


def write_artifacts(result: RunResult, out_dir: Path, *, plots: bool = True) -> Artifacts:
    """Write ``metrics.json`` and (``plots``) the run's PNG plots into ``out_dir``."""
    out = Path(out_dir)
    metrics_path = out / METRICS_NAME
    write_json(metrics_path, result.metrics)
    paths: list[Path] = []
    if plots and result.series is not None:
        paths = plot_results(result.series, result.metrics, out, title=title(result.metrics))
        if result.timing_samples is not None:
            round_trip, feedback_phase = result.timing_samples
            paths += plot_timing(
                round_trip, feedback_phase, out, title=title(result.metrics), metrics=result.metrics
            )
    return Artifacts(metrics_path, paths)


def plot_results(series: Series, m: Metrics, out: Path, *, title: str) -> list[Path]:
    """``tracking.png`` (events marked, verdict in its title); ``learning.png`` with trials."""
    return plot_run(series, out, title=title, metrics=m) + plot_trials(
        m.get("trials", []), out, title=title
    )
