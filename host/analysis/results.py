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
- ``measurement`` (``--measure``): the XCP DAQ measurement's figures
  (:meth:`host.analysis.measurement.Measurement.summary`): variables, lists,
  DTOs sent and decoded, the DAQ's frames per second and bus load, ranges;
- ``events``: every event of the run (:mod:`host.analysis.events`), and what they
  say: ``clean``, ``within_2mm`` (tracking and control uninterrupted), ``problems``;
- ``judgement``: the scenario's declared expectations judged (:mod:`host.analysis.judge`):
  ``verdict`` (PASS, FAIL, INCONCLUSIVE or ERROR; null for a report that only
  describes), ``checks`` and ``notes``; ``verdict`` at the top level is the same.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from host.analysis import events, metrics
from host.analysis.expect import RunFrames
from host.analysis.frames import Frames, FrameTable
from host.analysis.judge import described, judge
from host.analysis.measurement import Measurement
from host.analysis.metrics import Series
from host.analysis.metrics_types import EventRecord
from host.analysis.trace import Record
from host.scenarios.scenario import Expectations, Scenario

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
    measurement: Measurement | None = None
    """The run's XCP DAQ measurement (``--measure``), None without one."""
    measurement_path: Path | None = None
    """Where it was written already (a process run's DAQ master writes its own); None: by
    :func:`~host.analysis.artifacts.write_artifacts`."""
    records_epoch_s: float = 0.0
    """The Unix time the records' timestamps count from (0: they are Unix times; a process
    run's are relative to its epoch), to put the measurement on their time axis."""


def assemble(
    sc: Scenario | None,
    records: Frames,
    *,
    clock: str | None,
    processes: bool,
    wall_s: float | None,
    nodes: Mapping[str, object] | None,
    timing: Mapping[str, object] | None = None,
    deadline_misses: int = 0,
    interrupted: bool = False,
    gain_changes: Sequence[Mapping[str, object]] | None = None,
    kills: Sequence[Mapping[str, object]] | None = None,
    t0: float | None = None,
    extra: Mapping[str, object] | None = None,
    trace_error: str | None = None,
    expectations: Expectations | None = None,
    judged: bool = True,
) -> tuple[dict[str, Any], metrics.Series | None]:
    """The run's metrics dict (metrics.json) and the per-tick series it was computed from.

    ``records``: the run's frames (records, or their :class:`~host.analysis.frames.FrameTable`:
    the kernel engine's arrays); ``t0``: time of tick 0 (default: from the
    frames, :func:`host.analysis.metrics.experiment_window`); only the experiment's
    ticks count (a live bench's pre-roll is left out).  ``sc`` None (a
    report of a trace alone): the controller is the one the trace's SETPOINT
    selected.  ``extra`` adds runner-specific keys (``bus``, ``firmware_trigger``...).
    ``trace_error``: the trace file could not be written to the end (why, and what it
    holds): kept as ``trace_error`` and told as a ``truncated`` event.
    ``expectations``: what the run is judged on (default: the scenario's ``expect``; with
    no scenario, clean alone); ``judged`` False: every check a note, no verdict.
    """
    m: dict[str, Any] = {"scenario": sc.name if sc is not None else None}
    series = None
    trace_events: list[EventRecord] = []
    if records:
        records, t0, n, cut = _experiment_frames(sc, records, t0, interrupted=interrupted)
        if cut is not None:
            trace_events.append(cut)
    if records:
        series = metrics.decode(records, t0=t0, n=n)
        m.update(metrics.compute(records, series))
        trace_events += events.from_trace(series, ours=sc is not None)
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
    if trace_error is not None:
        m["trace_error"] = trace_error
    runner_events = events.from_runner(
        gain_changes=m["gain_changes"],
        kills=m["kills"],
        nodes=nodes,
        interrupted=interrupted,
        sim_time_s=m.get("sim_time_s"),
        measurement=m.get("measurement"),
        trace_error=trace_error,
    )
    m["events"] = events.merge(trace_events, runner_events)
    told = events.verdict(m["events"], bool(m.get("tracking_within_2mm")))
    m.update({k: v for k, v in told.items() if k != "verdict"})
    if expectations is None and sc is not None:
        expectations = sc.expect
    frames = RunFrames(records, t0 or 0.0, float(m.get("sim_time_s") or 0.0), m, series)
    _judge_into(m, frames, expectations, judged=judged)
    return m, series


def _judge_into(
    m: dict[str, Any], frames: RunFrames, expectations: Expectations | None, *, judged: bool
) -> None:
    """``judgement`` and ``verdict`` into the metrics ``m``: the run's frames judged on the
    expectations (``judged`` False: every check a note, the verdict None)."""
    judgement = judge(frames, expectations)
    if not judged:
        judgement = described(judgement)
    m["judgement"] = judgement.to_json()
    m["verdict"] = m["judgement"]["verdict"] = judgement.verdict.name if judged else None


def _experiment_frames(
    sc: Scenario | None, records: Frames, t0: float | None, *, interrupted: bool
) -> tuple[FrameTable, float, int | None, EventRecord | None]:
    """The experiment's frames, its tick 0 and ticks, and a ``truncated`` event or None.

    The experiment lasts the scenario's ticks (a run), else what the trace's
    EXPERIMENT_INFO announces, else up to its last EXPERIMENT tick (a trace
    alone).  A trace whose frames end before that is cut there and told as
    truncated (the nodes did not all fall silent: the trace stopped).
    """
    n = sc.n_ticks if sc is not None else None
    if t0 is None:
        t0, found = metrics.experiment_window(records)
        n = n if n is not None else metrics.declared_ticks(records) or found
    covered = metrics.covered_ticks(records, t0, n)
    cut = None
    if n is not None and covered < n:
        if not interrupted:
            kept = metrics.window(records, t0, covered)
            cut = events.truncated(covered * metrics.PERIOD_S, covered, n, len(kept))
        n = covered
    return metrics.window(records, t0, n), t0, n, cut
