"""metrics.json: one shape for every run, whichever runner made it.

:func:`assemble` joins what the trace determines (:func:`host.analysis.metrics.compute`)
with what the runner knows (clock, wall time, the nodes' counters, timing,
gain pushes, kills); the in-process bench, ``run --processes`` and
``report`` all call it.  The shape is written down as a JSON Schema in
``metrics.schema.json`` beside this module (:data:`SCHEMA_PATH`), and the
tests validate every mode's output against it.

Top-level keys beyond the trace metrics:

- ``scenario``, ``controller``, ``clock`` (``lockstep`` | ``realtime`` | null
  for a report), ``processes`` (one process per node);
- ``wall_time_s``, ``realtime_factor`` (simulated over wall time);
- ``deadline_misses``: ticks that started more than 2 ms late (real time);
- ``interrupted``: the run was stopped before the scenario's end;
- ``gain_changes``: one entry per scheduled XCP push (``applied``, and the
  firmware's reason when refused);
- ``kills``: nodes SIGKILLed on purpose (``--kill``);
- ``timing``: null in lock-step; per clock owner (each node process, or
  ``bench`` for the one loop of the in-process bench) its period error
  p50/p99/max in ms and overruns, and in ``--processes`` the bus's view;
- ``nodes``: per node (``plant``, ``firmware``, ``host``, and ``log`` in
  ``--processes``) its counters;
- ``events``: every event of the run (:mod:`host.analysis.events`), and the verdict
  they allow: ``clean``, ``within_2mm`` (tracking and control
  uninterrupted), ``verdict`` ("pass" or "fail"), ``problems``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from host.analysis import events, metrics
from host.analysis.metrics import Series
from host.analysis.trace import Record
from host.scenario import Scenario

SCHEMA_PATH = Path(__file__).with_name("metrics.schema.json")

Metrics = dict[str, Any]
"""metrics.json as it flows in memory (its shape: ``metrics.schema.json``)."""


@dataclass
class RunResult:
    """What a run computed: its metrics and the series they came from; nothing written yet.

    :func:`host.analysis.artifacts.write_artifacts` writes it out.
    """

    metrics: Metrics
    series: Series | None
    """The per-tick signals the metrics came from; None for a run without frames."""
    trace_path: Path | None = None
    """The trace streamed while the run ran (None: no trace)."""
    plant_note: str | None = None
    """Why the plant ran in pure Python though compiled was asked for ("auto"), else None."""
    timing_samples: tuple[list[tuple[float, float]], list[tuple[float, float]]] | None = None
    """A process run's per-period round trip and feedback phase (``timing.png``)."""
    records: list[Record] = field(default_factory=list)
    """Every frame of the run, as recorded (what expectations are judged on)."""
    t0: float = 0.0
    """The records' time of tick 0."""


def assemble(
    sc: Scenario | None,
    records: list[Record],
    *,
    clock: str | None,
    processes: bool,
    wall_s: float | None,
    nodes: dict[str, Any] | None,
    timing: dict[str, Any] | None = None,
    deadline_misses: int = 0,
    interrupted: bool = False,
    gain_changes: list[dict[str, Any]] | None = None,
    kills: list[dict[str, Any]] | None = None,
    t0: float | None = None,
    extra: dict[str, Any] | None = None,
) -> tuple[dict[str, Any], metrics.Series | None]:
    """The run's metrics dict (metrics.json) and the per-tick series it was computed from.

    ``records``: the run's frames; ``t0``: time of tick 0 (default: from the
    frames, :func:`host.analysis.metrics.experiment_window`); only the experiment's
    ticks count (a live bench's pre-roll is left out).  ``sc`` None (a
    report of a trace alone): the controller is the one the trace's SETPOINT
    selected.  ``extra`` adds runner-specific keys (``bus``, ``firmware_trigger``...).
    """
    m: dict[str, Any] = {"scenario": sc.name if sc is not None else None}
    series = None
    trace_events: list[dict[str, Any]] = []
    if records:
        n = sc.n_ticks if sc is not None else None
        if t0 is None:
            t0, found = metrics.experiment_window(records)
            n = found if n is None else n
        records = metrics.window(records, t0, n)
    if records:
        series = metrics.decode(records, t0=t0, n=n)
        m.update(metrics.compute(records, series))
        trace_events = events.from_trace(series)
    if sc is not None:
        m["controller"] = sc.controller
    m.setdefault("controller", None)
    m["clock"] = clock
    m["processes"] = processes
    m["wall_time_s"] = round(wall_s, 4) if wall_s is not None else None
    sim = m.get("sim_time_s")
    m["realtime_factor"] = round(sim / wall_s, 2) if sim and wall_s else None
    m["deadline_misses"] = deadline_misses
    m["interrupted"] = interrupted
    m["gain_changes"] = list(gain_changes or [])
    m["kills"] = list(kills or [])
    m["timing"] = timing
    m.update(extra or {})
    m["nodes"] = nodes
    runner_events = events.from_runner(
        gain_changes=m["gain_changes"],
        kills=m["kills"],
        nodes=nodes,
        interrupted=interrupted,
        sim_time_s=m.get("sim_time_s"),
    )
    m["events"] = events.merge(trace_events, runner_events)
    m.update(events.verdict(m["events"], bool(m.get("tracking_within_2mm"))))
    return m, series
