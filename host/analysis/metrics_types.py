"""The shapes of the JSON documents host/ writes, as types (metrics.json first).

``Metrics`` mirrors the top-level properties of ``metrics.schema.json`` (a
test holds the two key for key); the nested objects whose shape the schema
fixes and the code reads (steps, trials, events, gain changes, kills, the
judgement) have their own TypedDicts. What the schema leaves open, or nests
too deep to be worth a type of its own (timing, nodes, faults, the DAQ
measurement), is ``JsonObject``: free-form JSON, not ``Any``.

Types only: the documents stay plain dicts at run time.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Literal, TypeAlias, TypedDict, cast

JsonScalar: TypeAlias = str | int | float | bool | None
JsonValue: TypeAlias = "JsonScalar | list[JsonValue] | dict[str, JsonValue]"
JsonObject: TypeAlias = "dict[str, JsonValue]"

VerdictName: TypeAlias = Literal["PASS", "FAIL", "INCONCLUSIVE", "ERROR"]


class Percentiles(TypedDict):
    """A latency's or a period error's spread (``#/$defs/percentiles``)."""

    n: int
    p50: float
    p99: float
    max: float


class StepMetrics(TypedDict):
    """One setpoint step's response (``#/$defs/step``)."""

    t_s: float
    from_m: float
    to_m: float
    rise_time_s: float | None
    overshoot_pct: float
    settling_time_s: float | None
    settled_2mm_s: float | None
    within_2mm: bool
    max_abs_error_second_half_m: float | None


class TrialMetrics(TypedDict):
    """One trial of a repetitive run (``#/$defs/trial``)."""

    trial: int
    t_s: float
    ise_m2s: float
    rms_error_m: float
    max_abs_error_m: float


class ExperimentId(TypedDict):
    """The experiment the trace names (``experiment``)."""

    name: str | None
    hash: str | None


class _GainChangeRequired(TypedDict):
    t_s: float
    tick: int
    gains_raw: dict[str, int]
    applied: bool


class GainChangeRecord(_GainChangeRequired, total=False):
    """One gain push and its outcome (``#/$defs/gain_change``)."""

    written: list[str]
    rejected: str
    error: str
    note: str
    source: str


class KillRecord(TypedDict):
    """A node process killed on purpose (``#/$defs/kill``)."""

    node: Literal["plant", "firmware", "host"]
    t_s: float
    scheduled_t_s: float


class EventRecord(TypedDict):
    """One thing a node reported (``#/$defs/event``)."""

    t_s: float
    node: str
    kind: str
    detail: str


class CheckRecord(TypedDict):
    """One expectation judged, or one note (``#/$defs/check``)."""

    name: str
    verdict: VerdictName
    detail: str
    measured: float | None
    limit: str | None
    unit: str
    t_s: float | None
    note: bool


class JudgementRecord(TypedDict):
    """The run's verdict and the checks behind it (``#/$defs/judgement``)."""

    verdict: VerdictName | None
    checks: list[CheckRecord]
    notes: list[CheckRecord]


class Metrics(TypedDict, total=False):
    """metrics.json: one shape for ``run`` (any clock), ``run --processes``, ``report``.

    total=False: the trace's metrics come before the runner's (results.py
    merges them), and several keys exist only for some runs (engine,
    time_scale, faults, measurement, ...). The schema says which are required.
    """

    scenario: str | None
    controller: str | None
    sim_time_s: float
    rise_time_s: float | None
    overshoot_pct: float | None
    settling_time_s: float | None
    ise_m2s: float
    max_abs_error_m: float | None
    within_2mm: bool
    steps: list[StepMetrics]
    trials: list[TrialMetrics]
    frames_logged: int
    frames_lost: int
    ticks_missing: dict[str, int]
    clock: Literal["lockstep", "realtime"] | None
    engine: Literal["bus", "kernel"]
    processes: bool
    wall_time_s: float | None
    realtime_factor: float | None
    time_scale: float
    deadline_misses: int
    interrupted: bool
    gain_changes: list[GainChangeRecord]
    kills: list[KillRecord]
    timing: JsonObject | None
    firmware_trigger: Literal["timer", "frame"]
    bus: JsonObject | None
    source: str
    nodes: JsonObject | None
    experiment: ExperimentId | None
    tracking_within_2mm: bool
    events: list[EventRecord]
    clean: bool
    verdict: VerdictName | None
    problems: list[str]
    warnings: list[str]
    valve_at_limit_s: float
    faults: JsonObject
    measurement: MeasurementSummary
    trace_error: str
    judgement: JudgementRecord
    scheduling: JsonObject
    start_up_s: dict[str, float | None]
    load_average: list[float]
    machine: JsonObject


class MeasurementList(TypedDict):
    """One DAQ list of the measurement (``measurement.lists``)."""

    name: str
    event: int
    prescaler: int
    dtos_per_sample: int | None
    samples: int
    samples_missing: int


class VariableRange(TypedDict):
    """A measured variable's range in physical units (``measurement.ranges``)."""

    unit: str
    min: float | None
    max: float | None


class _MeasurementRequired(TypedDict):
    file: str
    variables: list[str]
    lists: list[MeasurementList]
    dtos_sent: int | None
    dtos_received: int | None
    dtos_lost: int | None
    bitrate: int
    daq_frames_per_s: float
    daq_bus_load_pct: float
    bus_load_pct: float | None
    ranges: dict[str, VariableRange]


class MeasurementSummary(_MeasurementRequired, total=False):
    """The XCP DAQ measurement of a run (``#/$defs/measurement``; ``problems``, which the
    schema requires, is set last, so the type leaves it optional)."""

    problems: list[str]
    dto_send_errors: int
    daq_frames_per_s_measured: float | None
    pid_integrator_at_clamp_s: float


class _LearnGoalRequired(TypedDict):
    goal: str
    measured: str
    met: bool | None


class LearnGoal(_LearnGoalRequired, total=False):
    """One learning goal judged on the curve (learn.json's ``goals``; ``met`` None: not
    evaluated)."""

    ratio: float
    worst_excess: float
    worst_excess_all: float


class DesignCheck(TypedDict, total=False):
    """The monotonic-convergence check on the identified loop (learn.json's
    ``design_check``): ``done`` and ``reason``, or ``done`` and the figures."""

    done: bool
    reason: str
    model_fit: float
    model_trials: list[str]
    loop_stable: bool
    norm: float
    norm_at_hz: float
    norm_at_dc: float
    converges: bool


class LearnBench(TypedDict):
    """Across processes: the scheduling and the trials the bench disturbed (learn.json's
    ``bench``)."""

    scheduling: JsonValue
    real_time: JsonValue
    load_average: list[float] | None
    disturbed_trials: list[int]
    disturbed_why: dict[str, str]
    disturbed_fraction: float | None
    frozen_by_bench: list[int]
    frozen_by_firmware: list[int]
    undisturbed_trials: int
    trials_measured: int


class FirmwareLearning(TypedDict):
    """The firmware's learning ILC counters (its node's figures, ``learning``)."""

    trials: int
    updates: int
    frozen: bool | int


class LearnRun(TypedDict):
    """The run behind learn.json: clean or not, and why."""

    clean: bool
    problems: list[str]
    metrics: str


class _LearnReportRequired(TypedDict):
    scenario: str
    trials: int
    trial_samples: int
    payload_kg: float | None
    design_payload_kg: float
    robust: bool
    params: dict[str, str]
    rms_error_m: list[float]
    max_abs_error_m: list[float]
    frozen_trials: list[int]
    firmware_learning: FirmwareLearning | None
    bench: LearnBench | None
    goals: list[LearnGoal]
    all_goals_met: bool
    good: bool
    design_check: DesignCheck
    run: LearnRun


class LearnReport(_LearnReportRequired, total=False):
    """learn.json (``pneubench learn``): the learning curve, the goals, the design check; the
    verdict and the engine are added once the run is judged."""

    interrupted: bool
    judgement: dict[str, object]
    verdict: str
    bench_engine: dict[str, str | None]


def as_metrics(m: Mapping[str, object]) -> Metrics:
    """``m`` read as metrics.json (a typed view, not a check: the same object comes back).

    For the readers whose callers still hold metrics.json as a plain mapping (the runner's
    result, a file read back): they take ``Mapping[str, object]`` and read it through this
    view, so each key they read has the schema's type. ``metrics.schema.json`` is what checks
    the document itself (results.py, tests/helpers/schema.py).
    """
    return cast(Metrics, m)
