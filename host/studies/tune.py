"""``pneubench tune``: gains found by simulation, with scipy's differential evolution on the engine.

Every evaluation is a whole lock-step bench run of the scenario with the
candidate's starting gains (:func:`host.studies.evaluation.evaluate`: on the
compiled kernel with the C firmware by default, or on the bus path, the same
frames as ``pneubench run``), on the Dask engine (:mod:`host.studies.engine`).  The optimiser is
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
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, TypedDict, cast

from firmware_model.params import PARAM_BY_NAME, ParamDef, Params
from host.base.argtypes import SEED, WEIGHT, Number, count
from host.base.errors import UsageError
from host.base.options import check_options, option
from host.bench.engines import Resolved
from host.gains.units import format_physical, physical, resolve, short_name, to_raw
from host.scenarios.scenario import Scenario
from host.studies.engine import Engine, Stopped
from host.studies.evaluation import Candidate, EvalResult, evaluate, refusal

REFUSED_COST = 1e3
"""The cost of a candidate the firmware would refuse (never run)."""


class DimensionJson(TypedDict):
    """One tuned parameter's range in tune.json's ``space`` (physical units)."""

    lo: float
    hi: float
    unit: str


class StopReason(TypedDict):
    """Why the search ended: ``reason`` a word (interrupted, stalled, converged, budget),
    ``text`` the sentence."""

    reason: str
    text: str


class OptimizerJson(TypedDict):
    """The optimiser and its settings, as tune.json records them."""

    name: str
    strategy: str
    popsize: int
    population: int
    generations: int
    generations_run: int
    seed: int
    budget: int
    tol: float
    patience: int
    min_improvement: float
    message: str | None


class TuneEntry(TypedDict, total=False):
    """One evaluation of a tune (tune.json's ``evaluations``): the candidate, and its cost
    and metrics once run; ``refused`` (not run: the firmware would refuse the set) or
    ``repeat`` (a set already run: its figures again)."""

    n: int
    gains: dict[str, float]
    gains_raw: dict[str, int]
    cost: float
    refused: str
    repeat: bool
    components: dict[str, float]
    metrics: EvalResult


class TuneRun(TypedDict):
    """What :func:`run_tune` tells of the search (merged into tune.json)."""

    wall_s: float
    interrupted: bool
    stopped: StopReason
    optimizer: OptimizerJson


DEFAULT_SPACES: dict[str, dict[str, tuple[float, float]]] = {
    "ilc": {"ilc_m0": (1.0, 60.0), "ilc_m1": (-60.0, 60.0), "ilc_alpha": (0.0, 0.95)},
    "pid": {
        "pid_kp": (10.0, 3000.0),
        "pid_ki": (0.0, 3000.0),
        "pid_kd": (0.0, 50.0),
        "pid_tf": (0.01, 0.5),
    },
    "it2_fuzzy": {
        "it2_k1": (-60.0, 60.0),
        "it2_k2": (-60.0, 60.0),
        "it2_g1": (-60.0, 60.0),
        "it2_g2": (-60.0, 60.0),
    },
    "ts_observer": {
        "tso_k1": (-60.0, 60.0),
        "tso_k2": (-60.0, 60.0),
        "tso_a": (0.0, 1.0),
        "tso_b": (0.0, 0.005),
        "tso_l": (0.0, 1.0),
    },
}
"""The parameters tuned when ``--params`` is not given, physical ranges (the fuzzy laws' and
the observer's: the whole of their table rows, the firmware's own bounds)."""


@dataclass(frozen=True)
class Weights:
    """The cost's weights (see the module docstring); SI units as named; ``tune``'s options."""

    overshoot_per_pct: float = option(
        2e-4,
        "--w-overshoot",
        "per %% of first-step overshoot above --overshoot-limit",
        type=WEIGHT,
        metavar="W",
    )
    overshoot_limit_pct: float = option(
        5.0,
        "--overshoot-limit",
        "overshoot allowed without penalty [%%]",
        type=Number(0.0, 1000.0, unit="%"),
        metavar="PCT",
    )
    settling_per_s: float = option(
        5e-4,
        "--w-settling",
        "per s of 2 %% settling summed over the steps",
        type=WEIGHT,
        metavar="W",
    )
    unheld_per_step: float = option(
        1e-2, "--w-unheld", "per step not held within +-2 mm", type=WEIGHT, metavar="W"
    )
    saturation_per_s: float = option(
        1e-4, "--w-saturation", "per s with the valve at +-12 V", type=WEIGHT, metavar="W"
    )
    unclean: float = option(
        1.0, "--w-unclean", "for a run that was not clean", type=WEIGHT, metavar="W"
    )

    def __post_init__(self) -> None:
        check_options(self)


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


def cost_of(result: EvalResult, weights: Weights) -> tuple[float, dict[str, float]]:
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
    total = sum(parts.values())
    if not math.isfinite(total):  # a candidate no cost can be said of is no candidate
        return REFUSED_COST, {"not_finite": REFUSED_COST}
    return total, parts


@dataclass
class TuneLog:
    """Every evaluation of a tune, in the order the optimiser asked for them."""

    dims: list[Dimension]
    evaluations: list[TuneEntry] = field(default_factory=list)
    refused: int = 0
    repeats: int = 0
    cache: dict[tuple[int, ...], TuneEntry] = field(default_factory=dict)

    @property
    def best(self) -> TuneEntry | None:
        """The lowest cost of the candidates that ran and were costed (None if none was)."""
        ran = [e for e in self.evaluations if costed(e)]
        return min(ran, key=lambda e: e["cost"]) if ran else None


def costed(entry: Mapping[str, object]) -> bool:
    """An evaluation that ran to its end and has a finite cost (not refused, failed or NaN)."""
    metrics = entry.get("metrics")
    return (
        isinstance(metrics, dict)
        and "refused" not in metrics
        and "error" not in metrics
        and "not_finite" not in cast("Mapping[str, float]", entry.get("components", {}))
        and math.isfinite(cast(float, entry["cost"]))
    )


class Tuner:
    """The optimiser's objective over the engine: refuse, deduplicate, run, cost, log."""

    def __init__(
        self,
        scenario: Scenario,
        dims: list[Dimension],
        weights: Weights,
        engine: Engine,
        *,
        progress: Callable[[TuneEntry], None] | None = None,
        bench: Resolved | None = None,
    ):
        self.scenario = scenario
        self.dims = dims
        self.weights = weights
        self.engine = engine
        self.progress = progress
        self.bench = bench if bench is not None else Resolved("bus", "python", "bus")
        self.log = TuneLog(dims)

    def map(self, func: Callable[..., float], xs: Sequence[Sequence[float]]) -> list[float]:
        """scipy's ``workers`` protocol: the costs of a generation, in order (``func`` unused)."""
        entries: list[TuneEntry] = []
        todo: list[tuple[int, dict[str, int]]] = []
        for x in xs:
            raw = raw_of(self.dims, x)
            entry: TuneEntry = {
                "n": len(self.log.evaluations) + len(entries),
                "gains": {
                    short_name(d.param): float(physical(d.param, raw[d.name])) for d in self.dims
                },
                "gains_raw": raw,
            }
            why = refusal({**self.scenario.gains, **raw})
            key = tuple(raw.values())
            if why is not None:
                entry.update({"cost": REFUSED_COST, "refused": why})
                self.log.refused += 1
            elif key in self.log.cache:
                entry.update(self.log.cache[key])
                entry["repeat"] = True
                self.log.repeats += 1
            else:
                todo.append((len(entries), raw))
            entries.append(entry)
        bench = self.bench
        tasks = [
            Candidate(self.scenario, gains=raw, engine=bench.engine, firmware=bench.firmware)
            for _, raw in todo
        ]

        def done(i: int, result: EvalResult) -> None:
            entry = entries[todo[i][0]]
            cost, parts = cost_of(result, self.weights)
            entry.update({"cost": cost, "components": parts, "metrics": result})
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
    """How hard the optimiser searches and when it stops; ``tune``'s options."""

    budget: int = option(
        600, "--budget", "evaluations at most", type=count(1, 1_000_000), metavar="N"
    )
    seed: int = option(
        1,
        "--seed",
        "the optimiser's seed: the same seed gives the same result",
        type=SEED,
        metavar="K",
    )
    popsize: int = option(
        10, "--popsize", "population per parameter", type=count(2, 1000), metavar="P"
    )
    """Population per dimension (scipy's ``popsize``): the population is popsize x dims."""
    tol: float = option(
        0.01,
        "--tol",
        "scipy's convergence: stop when the population's costs spread less than T times "
        "their mean (0: never)",
        type=Number(0.0, 1.0),
        metavar="T",
    )
    """scipy's relative tolerance: stop when the population's costs spread less than this
    times their mean (``std <= tol * |mean|``; scipy's default)."""
    patience: int = option(
        5,
        "--patience",
        "stop when the best cost improved by less than --min-improvement over G "
        "generations (0: never)",
        type=count(0, 10_000),
        metavar="G",
    )
    """Stop when the best cost improved by less than :attr:`min_improvement` over this many
    generations (0: never)."""
    min_improvement: float = option(
        0.01,
        "--min-improvement",
        "relative improvement that counts",
        type=Number(0.0, 1.0),
        metavar="R",
    )
    """Relative improvement of the best cost that counts (1 %)."""

    def __post_init__(self) -> None:
        check_options(self)


@dataclass
class Stall:
    """The best cost after each generation, and whether it stopped improving."""

    patience: int
    min_improvement: float
    best: list[float] = field(default_factory=list)

    def __call__(self, intermediate_result: Any) -> bool:
        """scipy's callback (after each generation): True stops the search."""
        self.best.append(float(intermediate_result.fun))
        if self.patience <= 0 or len(self.best) <= self.patience:
            return False
        before, now = self.best[-1 - self.patience], self.best[-1]
        return now > before * (1.0 - self.min_improvement)


def run_tune(tuner: Tuner, settings: TuneSettings) -> TuneRun:
    """Run differential evolution until it converges, stalls, spends the budget, or Ctrl-C;
    ``stopped`` says which, in words."""
    from scipy.optimize import differential_evolution  # deferred: scipy.optimize loads slowly

    dims = tuner.dims
    pop = settings.popsize * len(dims)
    generations = max(settings.budget // pop - 1, 1)
    stall = Stall(settings.patience, settings.min_improvement)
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
            tol=settings.tol,
            atol=0.0,
            callback=stall,
        )
    except Stopped:
        stopped = True
    return {
        "wall_s": round(time.perf_counter() - t0, 2),
        "interrupted": stopped,
        "stopped": _why_stopped(stopped, result, stall, settings, generations),
        "optimizer": {
            "name": "scipy.optimize.differential_evolution",
            "strategy": "best1bin",
            "popsize": settings.popsize,
            "population": pop,
            "generations": generations,
            "generations_run": len(stall.best),
            "seed": settings.seed,
            "budget": settings.budget,
            "tol": settings.tol,
            "patience": settings.patience,
            "min_improvement": settings.min_improvement,
            "message": None if result is None else str(result.message),
        },
    }


def _why_stopped(
    interrupted: bool, result: Any, stall: Stall, settings: TuneSettings, generations: int
) -> StopReason:
    """Why the search ended: interrupted, stalled, converged (scipy's tol) or the budget."""
    done = len(stall.best)
    if interrupted or result is None:
        return {"reason": "interrupted", "text": "interrupted (Ctrl-C): the best so far is kept"}
    if (
        settings.patience > 0
        and done > settings.patience
        and stall.best[-1] > stall.best[-1 - settings.patience] * (1.0 - settings.min_improvement)
    ):
        a, b = stall.best[-1 - settings.patience], stall.best[-1]
        return {
            "reason": "stalled",
            "text": f"the best cost improved by {100 * (a - b) / a:.2f} % (< "
            f"{100 * settings.min_improvement:g} %) over the last {settings.patience} "
            f"generations ({a:.6g} -> {b:.6g}), after {done} of {generations}",
        }
    if done < generations and bool(getattr(result, "success", False)):
        return {
            "reason": "converged",
            "text": f"converged after {done} generations: the population's costs spread less "
            f"than scipy's tol = {settings.tol:g} of their mean",
        }
    return {
        "reason": "budget",
        "text": f"the budget was spent (--budget {settings.budget}: the initial population "
        f"and {generations} generation(s)) before the search converged or stalled",
    }


def gains_block(params: Params, names: Sequence[str]) -> str:
    """A scenario's ``[gains]`` block for the named parameters (physical values, short names)."""

    lines = ["[gains]"]
    for name in names:
        p = PARAM_BY_NAME[name]
        lines.append(f"{short_name(p)} = {format_physical(p, getattr(params, name))}")
    return "\n".join(lines) + "\n"


def dims_json(dims: Sequence[Dimension]) -> dict[str, DimensionJson]:
    return {d.name: {"lo": d.lo, "hi": d.hi, "unit": d.param.unit} for d in dims}


def weights_json(w: Weights) -> dict[str, float]:
    return asdict(w)
