"""One candidate evaluated: a whole lock-step bench run, as a picklable task for the engine.

:func:`evaluate` is what tuning and sweeps run on the workers: it takes plain
data (a :class:`Candidate`: the scenario, the starting gains, plant
overrides, the bench engine and firmware its study resolved,
:func:`host.bench.engines.resolve`) and runs it lock-step, on the compiled
kernel or on the bus path; the two give the frames ``pneubench run`` gives
(the kernel with the C firmware, the model's twin bit for bit), so a
candidate's metrics are the ones ``pneubench run`` gives for the same
scenario and gains, to the last digit.  :func:`refusal` is the firmware's own
commit validation, applied before anything runs.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypedDict, cast

from firmware_model.calibration import validate
from firmware_model.params import Params
from host.analysis.metrics_types import as_metrics
from host.base.errors import PneubenchError
from host.bench import engines
from host.bench.lockstep import BenchOptions
from host.scenarios.scenario import Scenario
from sim_bridge.params import PlantParamError
from sim_bridge.plant import PlantIntegrationError

KEYS = (
    "rise_time_s", "overshoot_pct", "settling_time_s", "ise_m2s", "max_abs_error_m",
    "tracking_within_2mm", "within_2mm", "clean", "verdict", "problems", "valve_at_limit_s",
    "sim_time_s",
)  # fmt: skip
"""The metrics a task returns (with its steps' settling and +-2 mm verdicts)."""


class EvalStep(TypedDict):
    """One step of an evaluated run, as much of it as the cost needs."""

    t_s: float
    settling_time_s: float | None
    within_2mm: bool
    overshoot_pct: float


class EvalResult(TypedDict, total=False):
    """What :func:`evaluate` returns: the run's :data:`KEYS` and its steps, or ``refused``
    (the firmware would refuse the set: nothing ran), or ``error`` (the run broke).

    The metric keys carry metrics.json's types (:class:`host.analysis.metrics_types.Metrics`);
    a key the run's metrics lacked is None.
    """

    rise_time_s: float | None
    overshoot_pct: float | None
    settling_time_s: float | None
    ise_m2s: float
    max_abs_error_m: float | None
    tracking_within_2mm: bool
    within_2mm: bool
    clean: bool
    verdict: str | None
    problems: list[str]
    valve_at_limit_s: float
    sim_time_s: float
    steps: list[EvalStep]
    refused: str
    error: str


@dataclass(frozen=True)
class Candidate:
    """A scenario to run with these starting gains (raw, by table name) and plant overrides."""

    scenario: Scenario
    gains: dict[str, int] = field(default_factory=dict)
    plant: dict[str, float] = field(default_factory=dict)
    payload_shift_kg: float = 0.0
    """Added to every entry of the scenario's payload profile (a sweep's ``payload``)."""
    engine: str = "bus"
    """The bench engine (:data:`host.bench.engines.ENGINES`), as the study resolved it."""
    firmware: str = "python"
    """The firmware (``python`` or ``c``), as the study resolved it."""

    def resolved(self) -> Scenario:
        """The scenario as it runs: gains, plant overrides and payload applied."""
        sc = self.scenario
        payload = sc.payload
        if self.payload_shift_kg:
            payload = tuple((t, max(kg + self.payload_shift_kg, 0.0)) for t, kg in payload)
        return sc.replace(
            gains={**sc.gains, **self.gains}, plant={**sc.plant, **self.plant}, payload=payload
        )


def refusal(gains: dict[str, int]) -> str | None:
    """Why the firmware would refuse this starting set (its commit validation), or None."""
    try:
        rejection = validate(Params(**gains))
    except (KeyError, OverflowError) as exc:
        return str(exc)
    return None if rejection is None else str(rejection)


def options(candidate: Candidate, out_dir: Path = Path(".")) -> BenchOptions:
    """The bench options a candidate runs with: no trace, no plots, its firmware."""
    return BenchOptions(
        scenario=candidate.resolved(),
        out_dir=out_dir,
        plots=False,
        trace_name=None,
        firmware=candidate.firmware,
    )


def evaluate(candidate: Candidate) -> EvalResult:
    """Run the candidate; its metrics (:data:`KEYS` and per-step results), or why it was refused.

    A plant that cannot be integrated with the candidate's parameters is a
    result too (``error``), not an exception: a sweep reports it.
    """

    sc = candidate.resolved()
    why = refusal(sc.gains)
    if why is not None:
        return {"refused": why}
    try:
        # no trace and no files: the metrics from the frames in memory, the traced run's
        res = engines.simulate(options(candidate), candidate.engine, keep_records=False)
    except (PlantParamError, PlantIntegrationError, PneubenchError) as exc:
        return {"error": f"{type(exc).__name__}: {exc}"}
    return evaluation_metrics(res.metrics)


def evaluation_metrics(m: Mapping[str, object]) -> EvalResult:
    """A run's metrics as an evaluation returns them (:data:`KEYS`, and per-step results)."""
    out = cast(EvalResult, {k: m.get(k) for k in KEYS})  # the keys of EvalResult's metrics
    m = as_metrics(m)
    out["steps"] = [
        {
            "t_s": s["t_s"],
            "settling_time_s": s["settling_time_s"],
            "within_2mm": s["within_2mm"],
            "overshoot_pct": s["overshoot_pct"],
        }
        for s in m.get("steps", [])
    ]
    return out
