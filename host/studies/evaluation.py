"""One candidate evaluated: a whole lock-step bench run, as a picklable task for the engine.

:func:`evaluate` is what tuning and sweeps run on the workers: it takes plain
data (a :class:`Candidate`: the scenario, the starting gains, plant
overrides) and runs exactly what ``pneubench run`` runs (the fixed-point
firmware model through the DBC frames, lock-step, the same code path), so a
candidate's metrics are the ones ``pneubench run`` gives for the same
scenario and gains, to the last digit.  :func:`refusal` is the firmware's own
commit validation, applied before anything runs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from firmware_model.calibration import validate
from firmware_model.params import Params
from host.analysis.results import Metrics
from host.bench.lockstep import BenchOptions, simulate
from host.errors import PneubenchError
from host.scenario import Scenario
from sim_bridge.params import PlantParamError
from sim_bridge.plant import PlantIntegrationError

KEYS = (
    "rise_time_s", "overshoot_pct", "settling_time_s", "ise_m2s", "max_abs_error_m",
    "tracking_within_2mm", "within_2mm", "clean", "verdict", "problems", "valve_at_limit_s",
    "sim_time_s",
)  # fmt: skip
"""The metrics a task returns (with its steps' settling and +-2 mm verdicts)."""


@dataclass(frozen=True)
class Candidate:
    """A scenario to run with these starting gains (raw, by table name) and plant overrides."""

    scenario: Scenario
    gains: dict[str, int] = field(default_factory=dict)
    plant: dict[str, Any] = field(default_factory=dict)
    payload_shift_kg: float = 0.0
    """Added to every entry of the scenario's payload profile (a sweep's ``payload``)."""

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


def evaluate(candidate: Candidate) -> dict[str, Any]:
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
        res = simulate(BenchOptions(scenario=sc, out_dir=Path("."), plots=False, trace_name=None))
    except (PlantParamError, PlantIntegrationError, PneubenchError) as exc:
        return {"error": f"{type(exc).__name__}: {exc}"}
    return evaluation_metrics(res.metrics)


def evaluation_metrics(m: Metrics) -> dict[str, Any]:
    """A run's metrics as an evaluation returns them (:data:`KEYS`, and per-step results)."""
    out: dict[str, Any] = {k: m.get(k) for k in KEYS}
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
