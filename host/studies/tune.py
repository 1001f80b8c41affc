"""``pneubench tune``: gains found by simulation, with scipy's differential evolution on the engine.

Every evaluation is a whole lock-step bench run of the scenario with the
candidate's starting gains (:func:`host.studies.evaluation.evaluate`: the fixed-point
firmware model through the DBC frames, exactly what ``pneubench run`` runs),
on the Dask engine (:mod:`host.studies.engine`).  The optimiser is
``scipy.optimize.differential_evolution`` with ``updating="deferred"`` and the
engine as its ``workers`` map; with the same seed it proposes the same
candidates whatever the number of workers, and the results come back in
order, so a tune is reproducible on one machine or a cluster.

The search space is the physical values of named parameters
(``--params ilc_m0=1:60``); each candidate is rounded to the firmware's raw
LSB before it is judged, so the set that is run is the set that is stored.
A candidate the firmware would refuse (its commit validation: the table's
ranges, eq. 52 rho and sigma, the saturation bound) is not run: it is
counted and given :data:`REFUSED_COST`.  Raw sets seen before are not run
again.

Cost (each weight an option; every component is reported)::

    cost = ISE                                   [m^2 s]
         + w_overshoot  * max(0, OS_1 - OS_lim)  [per % of first-step overshoot above the limit]
         + w_settling   * sum_i T_s,i            [per s of 2 % settling, summed over the steps;
                                                  a step that never settles counts its whole length]
         + w_unheld     * N_unheld               [per step not held within +-2 mm]
         + w_saturation * T_sat                  [per s with the valve at +-12 V]
         + w_unclean    * (run not clean)        [a SAFE entry, FAULT, lost/rejected frame...]
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

from firmware_model.params import PARAM_BY_NAME, ParamDef, Params
from host.errors import UsageError
from host.gains.units import format_physical, physical, resolve, short_name, to_raw
from host.studies.engine import Stopped
from host.studies.evaluation import Candidate, evaluate, refusal

REFUSED_COST = 1e3
"""The cost of a candidate the firmware would refuse (never run)."""

DEFAULT_SPACES: dict[str, dict[str, tuple[float, float]]] = {
    "ilc": {"ilc_m0": (1.0, 60.0), "ilc_m1": (-60.0, 60.0), "ilc_alpha": (0.0, 0.95)},
    "pid": {
        "pid_kp": (10.0, 3000.0),
        "pid_ki": (0.0, 3000.0),
        "pid_kd": (0.0, 50.0),
        "pid_tf": (0.01, 0.5),
    },
}
"""The parameters tuned when ``--params`` is not given, physical ranges."""


@dataclass(frozen=True)
class Weights:
    """The cost's weights (see the module docstring); SI units as named."""

    overshoot_per_pct: float = 2e-4
    overshoot_limit_pct: float = 5.0
    settling_per_s: float = 5e-4
    unheld_per_step: float = 1e-2
    saturation_per_s: float = 1e-4
    unclean: float = 1.0


@dataclass(frozen=True)
class Dimension:
    """One tuned parameter: its table row and physical range."""

    param: ParamDef
    lo: float
    hi: float

    @property
    def name(self) -> str:
        return self.param.name


def parse_space(items: Sequence[str], controller: str) -> list[Dimension]:
    """``["ilc_m0=1:60", ...]`` (or the controller's default space) -> dimensions."""
    if not items:
        if controller not in DEFAULT_SPACES:
            raise UsageError(
                f"no default parameters to tune for controller {controller!r}: "
                "give them with --params NAME=LO:HI"
            )
        pairs = {name: rng for name, rng in DEFAULT_SPACES[controller].items()}
    else:
        pairs = {}
        for item in items:
            name, sep, rng = item.partition("=")
            lo_s, sep2, hi_s = rng.partition(":")
            if not (sep and sep2):
                raise UsageError(f"--params expects NAME=LO:HI, got {item!r}")
            try:
                lo, hi = float(lo_s), float(hi_s)
            except ValueError:
                raise UsageError(f"--params {item}: LO and HI must be numbers") from None
            pairs[name.strip()] = (lo, hi)
    dims = []
    for name, (lo, hi) in pairs.items():
        p = resolve(name)
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise UsageError(f"--params {name}: need LO < HI, got {lo:g}:{hi:g}")
        plo, phi = float(physical(p, p.min_raw)), float(physical(p, p.max_raw))
        if lo < plo or hi > phi:
            raise UsageError(
                f"--params {name}: {lo:g}:{hi:g} leaves the table's range "
                f"[{plo:g}, {phi:g}] {p.unit}"
            )
        dims.append(Dimension(p, lo, hi))
    return dims


def raw_of(dims: Sequence[Dimension], x: Sequence[float]) -> dict[str, int]:
    """The raw set a point of the space is: each value rounded to its LSB."""
    return {d.name: to_raw(d.param, repr(float(v))) for d, v in zip(dims, x, strict=True)}


def cost_of(result: dict[str, Any], weights: Weights) -> tuple[float, dict[str, float]]:
    """The cost of an evaluation and its components (see the module docstring)."""
    if "refused" in result:
        return REFUSED_COST, {"refused": REFUSED_COST}
    if "error" in result:
        return REFUSED_COST, {"error": REFUSED_COST}
    steps = result.get("steps") or []
    sim = float(result.get("sim_time_s") or 0.0)
    settling = 0.0
    for i, st in enumerate(steps):
        end = steps[i + 1]["t_s"] if i + 1 < len(steps) else sim
        t_s = st["settling_time_s"]
        settling += t_s if t_s is not None else end - st["t_s"]
    os1 = float(result.get("overshoot_pct") or 0.0)
    parts = {
        "ise": float(result["ise_m2s"]),
        "overshoot": weights.overshoot_per_pct * max(0.0, os1 - weights.overshoot_limit_pct),
        "settling": weights.settling_per_s * settling,
        "unheld": weights.unheld_per_step * sum(1 for s in steps if not s["within_2mm"]),
        "saturation": weights.saturation_per_s * float(result.get("valve_at_limit_s") or 0.0),
        "unclean": 0.0 if result.get("clean") else weights.unclean,
    }
    return sum(parts.values()), parts


@dataclass
class TuneLog:
    """Every evaluation of a tune, in the order the optimiser asked for them."""

    dims: list[Dimension]
    evaluations: list[dict[str, Any]] = field(default_factory=list)
    refused: int = 0
    repeats: int = 0
    cache: dict[tuple[int, ...], dict[str, Any]] = field(default_factory=dict)

    @property
    def best(self) -> dict[str, Any] | None:
        ran = [e for e in self.evaluations if "metrics" in e]
        return min(ran, key=lambda e: e["cost"]) if ran else None


class Tuner:
    """The optimiser's objective over the engine: refuse, deduplicate, run, cost, log."""

    def __init__(
        self,
        scenario: Any,
        dims: list[Dimension],
        weights: Weights,
        engine: Any,
        *,
        progress: Callable[[dict[str, Any]], None] | None = None,
    ):
        self.scenario = scenario
        self.dims = dims
        self.weights = weights
        self.engine = engine
        self.progress = progress
        self.log = TuneLog(dims)

    def map(self, func: Callable[..., float], xs: Sequence[Sequence[float]]) -> list[float]:
        """scipy's ``workers`` protocol: the costs of a generation, in order (``func`` unused)."""
        entries: list[dict[str, Any]] = []
        todo: list[tuple[int, dict[str, int]]] = []
        for x in xs:
            raw = raw_of(self.dims, x)
            entry: dict[str, Any] = {
                "n": len(self.log.evaluations) + len(entries),
                "gains": {
                    short_name(d.param): float(physical(d.param, raw[d.name])) for d in self.dims
                },
                "gains_raw": raw,
            }
            why = refusal({**self.scenario.gains, **raw})
            key = tuple(raw.values())
            if why is not None:
                entry.update(cost=REFUSED_COST, refused=why)
                self.log.refused += 1
            elif key in self.log.cache:
                entry.update(self.log.cache[key], repeat=True)
                self.log.repeats += 1
            else:
                todo.append((len(entries), raw))
            entries.append(entry)
        tasks = [Candidate(self.scenario, gains=raw) for _, raw in todo]

        def done(i: int, result: dict[str, Any]) -> None:
            entry = entries[todo[i][0]]
            cost, parts = cost_of(result, self.weights)
            entry.update(cost=cost, components=parts, metrics=result)
            self.log.cache[tuple(todo[i][1].values())] = {
                "cost": cost,
                "components": parts,
                "metrics": result,
            }
            if self.progress is not None:
                self.progress(entry)

        try:
            self.engine.map(evaluate, tasks, progress=done)
        finally:
            self.log.evaluations.extend(e for e in entries if "cost" in e)
        for e in entries:
            if "cost" in e and "metrics" not in e and self.progress is not None:
                self.progress(e)
        return [e["cost"] for e in entries]


@dataclass(frozen=True)
class TuneSettings:
    budget: int = 600
    seed: int = 1
    popsize: int = 10
    """Population per dimension (scipy's ``popsize``): the population is popsize x dims."""


def run_tune(tuner: Tuner, settings: TuneSettings) -> dict[str, Any]:
    """Run differential evolution until the budget is spent (or it converges, or Ctrl-C)."""
    from scipy.optimize import differential_evolution

    dims = tuner.dims
    pop = settings.popsize * len(dims)
    generations = max(settings.budget // pop - 1, 1)
    t0 = time.perf_counter()
    stopped = False
    result = None
    try:
        result = differential_evolution(
            lambda x: 0.0,
            [(d.lo, d.hi) for d in dims],
            maxiter=generations,
            popsize=settings.popsize,
            seed=settings.seed,
            polish=False,
            init="latinhypercube",
            updating="deferred",
            workers=tuner.map,
            tol=0.0,
            atol=0.0,
        )
    except Stopped:
        stopped = True
    return {
        "wall_s": round(time.perf_counter() - t0, 2),
        "interrupted": stopped,
        "optimizer": {
            "name": "scipy.optimize.differential_evolution",
            "strategy": "best1bin",
            "popsize": settings.popsize,
            "population": pop,
            "generations": generations,
            "seed": settings.seed,
            "budget": settings.budget,
            "message": None if result is None else str(result.message),
        },
    }


def gains_block(params: Params, names: Sequence[str]) -> str:
    """A scenario's ``[gains]`` block for the named parameters (physical values, short names)."""

    lines = ["[gains]"]
    for name in names:
        p = PARAM_BY_NAME[name]
        lines.append(f"{short_name(p)} = {format_physical(p, getattr(params, name))}")
    return "\n".join(lines) + "\n"


def dims_json(dims: Sequence[Dimension]) -> dict[str, Any]:
    return {d.name: {"lo": d.lo, "hi": d.hi, "unit": d.param.unit} for d in dims}


def weights_json(w: Weights) -> dict[str, float]:
    return asdict(w)
