"""The shapes of the JSON documents host/ writes, as types (metrics.json first).

``Metrics`` mirrors the top-level properties of ``metrics.schema.json`` (a
test holds the two key for key); the nested objects whose shape the schema
fixes and the code reads (steps, trials, events, gain changes, kills, the
judgement) have their own TypedDicts. What the schema leaves open, or nests
too deep to be worth a type of its own (timing, nodes, faults, the DAQ
measurement), is ``JsonObject``: free-form JSON, not ``Any``.

Types only: nothing here runs; the documents stay plain dicts at run time.
"""

from __future__ import annotations

from typing import Literal, TypeAlias, TypedDict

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
    measurement: JsonObject
    trace_error: str
    judgement: JudgementRecord
    scheduling: JsonObject
    start_up_s: dict[str, float | None]
    load_average: list[float]
    machine: JsonObject
