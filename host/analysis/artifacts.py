"""A run's files, written once after it has been computed: metrics.json, the plots, the measurement.

Compute, then write: a runner returns a :class:`~host.analysis.results.RunResult`
(the metrics and the series they came from; its trace was streamed to disk while it
ran, so nothing logged is lost on a crash), and :func:`write_artifacts` writes the rest
of the run's folder from it, once.  ``pneubench run`` (both runners) and ``pneubench
report`` write through here; an evaluation on a worker writes nothing.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from host.analysis.measurement import MF4_NAME
from host.analysis.metrics import Series
from host.analysis.plots import plot_measurement, plot_run, plot_timing, plot_trials
from host.analysis.results import Metrics, RunResult
from host.analysis.summary import title
from host.base.jsonfile import write_json

METRICS_NAME = "metrics.json"


@dataclass(frozen=True)
class Artifacts:
    """What :func:`write_artifacts` wrote."""

    metrics_path: Path
    plot_paths: list[Path] = field(default_factory=list)
    measurement_path: Path | None = None
    """The XCP DAQ measurement (MF4) of a ``--measure`` run, None without one."""


def write_artifacts(result: RunResult, out_dir: Path, *, plots: bool = True) -> Artifacts:
    """Write ``metrics.json``, (``plots``) the run's PNG plots and a measurement's MF4 file
    (unless its runner wrote it already) into ``out_dir``."""
    out = Path(out_dir)
    metrics_path = out / METRICS_NAME
    write_json(metrics_path, result.metrics)
    measured = result.measurement
    measurement_path = result.measurement_path
    if measured is not None and measured.groups and measurement_path is None:
        measurement_path = measured.write_mf4(out / MF4_NAME)
    paths: list[Path] = []
    if plots and result.series is not None:
        paths = plot_results(result.series, result.metrics, out, title=title(result.metrics))
        if result.timing_samples is not None:
            round_trip, feedback_phase = result.timing_samples
            paths += plot_timing(
                round_trip, feedback_phase, out, title=title(result.metrics), metrics=result.metrics
            )
        if measured is not None and measured.names:
            t0_abs = result.records_epoch_s + result.series.t0
            paths += plot_measurement(
                result.series, measured, out, title=title(result.metrics),
                metrics=result.metrics, t0_abs=t0_abs,
            )  # fmt: skip
    return Artifacts(metrics_path, paths, measurement_path)


def plot_results(series: Series, m: Metrics, out: Path, *, title: str) -> list[Path]:
    """``tracking.png`` (events marked, verdict in its title); ``learning.png`` with trials."""
    return plot_run(series, out, title=title, metrics=m) + plot_trials(
        m.get("trials", []), out, title=title
    )
