"""``pneubench sweep``: how robust a set of gains is: a scenario run over varied plants, on Dask.

Each ``--vary NAME=LO:HI`` names a plant parameter (a field of
:class:`sim_bridge.params.PlantParams`) or ``payload`` (kg added to every
entry of the scenario's payload profile, so a profile keeps its steps; a
constant payload becomes the value's offset from it) and its range.  The
points are a Latin hypercube (``--samples N``, scipy.stats.qmc, seeded), plain
random (``--random``), or a full grid of ``--grid N`` values per parameter.
Each point is one lock-step bench run (:func:`host.studies.evaluation.evaluate`, on
the compiled kernel by default) on the engine (:mod:`host.studies.engine`).

The result: each metric's distribution (percentiles), the fraction of runs
within +-2 mm after every step (and clean), the worst case with its
parameters and a scenario file that reproduces it exactly with
``pneubench run --scenario FILE``, ``sweep.json``, and plots of each metric
against each varied parameter and their histograms.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NotRequired, TypedDict, cast

from host.base.errors import UsageError
from host.bench.engines import Resolved
from host.scenarios.scenario import Scenario
from host.studies.evaluation import Candidate, EvalResult
from sim_bridge.params import PlantParams

PAYLOAD = "payload"
METRICS = ("ise_m2s", "max_abs_error_m", "overshoot_pct", "settling_time_s", "valve_at_limit_s")
PERCENTILES = (5, 25, 50, 75, 95)


@dataclass(frozen=True)
class Axis:
    name: str
    lo: float
    hi: float


def parse_vary(items: Sequence[str], sc: Scenario) -> list[Axis]:
    """``["payload=5:15", "supply_pressure_pa=6.3e5:7.7e5"]`` -> axes; one-line errors."""

    if not items:
        raise UsageError("give at least one --vary NAME=LO:HI")
    fields = set(PlantParams().to_dict())
    axes = []
    for item in items:
        name, sep, rng = item.partition("=")
        lo_s, sep2, hi_s = rng.partition(":")
        name = name.strip()
        if not (sep and sep2):
            raise UsageError(f"--vary expects NAME=LO:HI, got {item!r}")
        if name != PAYLOAD and name not in fields:
            raise UsageError(
                f"--vary {name}: not a plant parameter nor 'payload' "
                "(plant parameters are sim_bridge.params.PlantParams' fields)"
            )
        try:
            lo, hi = float(lo_s), float(hi_s)
        except ValueError:
            raise UsageError(f"--vary {item}: LO and HI must be numbers") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
            raise UsageError(f"--vary {name}: need LO <= HI, got {lo_s}:{hi_s}")
        if name == PAYLOAD and lo < 0:
            raise UsageError(f"--vary payload: the payload cannot be negative, got {lo:g}")
        axes.append(Axis(name, lo, hi))
    if len({a.name for a in axes}) != len(axes):
        raise UsageError("--vary names a parameter twice")
    return axes


def points(
    axes: Sequence[Axis], *, samples: int | None, grid: int | None, seed: int, random: bool = False
) -> list[dict[str, float]]:
    """The sweep's points, each a value per axis."""
    import numpy as np
    from scipy.stats import qmc

    if grid is not None:
        if grid < 1 or grid ** len(axes) > 100_000:
            raise UsageError(f"--grid {grid}: 1 or more, and at most 100000 points in all")
        values = [np.linspace(a.lo, a.hi, grid) if grid > 1 else [a.lo] for a in axes]
        return [
            {a.name: float(v) for a, v in zip(axes, combo, strict=True)}
            for combo in itertools.product(*values)
        ]
    n = samples if samples is not None else 200
    if not 1 <= n <= 100_000:
        raise UsageError(f"--samples must be in 1..100000, got {n}")
    if random:
        unit = np.random.default_rng(seed).random((n, len(axes)))
    else:
        unit = qmc.LatinHypercube(d=len(axes), seed=seed).random(n)
    lo = np.array([a.lo for a in axes])
    hi = np.array([a.hi for a in axes])
    scaled = lo + unit * (hi - lo)
    return [{a.name: float(v) for a, v in zip(axes, row, strict=True)} for row in scaled]


def candidate(
    sc: Scenario, point: dict[str, float], gains: dict[str, int], bench: Resolved | None = None
) -> Candidate:
    """The bench run of one point: plant overrides and the payload shift, on ``bench``'s engine."""
    base_payload = sc.payload[0][1]
    plant = {k: v for k, v in point.items() if k != PAYLOAD}
    shift = point[PAYLOAD] - base_payload if PAYLOAD in point else 0.0
    if bench is None:
        return Candidate(sc, gains=gains, plant=plant, payload_shift_kg=shift)
    return Candidate(
        sc, gains=gains, plant=plant, payload_shift_kg=shift, engine=bench.engine,
        firmware=bench.firmware,
    )  # fmt: skip


class SweepWorst(TypedDict):
    """The sweep's worst run: its point, its metrics, the command that runs it again."""

    point: dict[str, float]
    metrics: EvalResult
    command: NotRequired[str]


class SweepSummary(TypedDict):
    """A sweep's statistics (sweep.json): percentiles per metric, fractions, the worst."""

    runs: int
    failed: int
    within_2mm_fraction: float | None
    clean_fraction: float | None
    distribution: dict[str, dict[str, float] | None]
    worst: SweepWorst | None


def summarize(pts: list[dict[str, float]], results: list[EvalResult]) -> SweepSummary:
    """Percentiles of each metric, the fractions held and clean, and the worst case."""
    import numpy as np

    ran = [
        (p, r) for p, r in zip(pts, results, strict=True) if "error" not in r and "refused" not in r
    ]
    dist: dict[str, dict[str, float] | None] = {}
    for key in METRICS:
        values = [cast(float, v) for _, r in ran if (v := r.get(key)) is not None]
        dist[key] = (
            (
                {f"p{q}": float(np.percentile(values, q)) for q in PERCENTILES}
                | {"max": float(max(values)), "n": len(values)}
            )
            if values
            else None
        )
    held = sum(1 for _, r in ran if r.get("within_2mm"))
    clean = sum(1 for _, r in ran if r.get("clean"))
    worst: SweepWorst | None = None
    if ran:
        # the worst: a run that failed the +-2 mm criterion, largest error first
        def badness(pr: tuple[dict[str, float], EvalResult]) -> tuple[int, float]:
            r = pr[1]
            return (0 if r.get("within_2mm") else 1, float(r.get("max_abs_error_m") or 0.0))

        wp, wr = max(ran, key=badness)
        worst = {"point": wp, "metrics": wr}
    return {
        "runs": len(results),
        "failed": len(results) - len(ran),
        "within_2mm_fraction": held / len(ran) if ran else None,
        "clean_fraction": clean / len(ran) if ran else None,
        "distribution": dist,
        "worst": worst,
    }
