"""``pneubench learn``: the learning ILC over N trials of a scenario's cycle, held to its goals.

:func:`run_learning` runs the bench (lock-step, on the compiled kernel by default,
:mod:`host.bench.engines`) on the
scenario's first trial played N times (:func:`host.scenarios.scenario.with_trials`),
with the learning ILC, and then, from that run alone:

- the learning curve: RMS and largest error of every trial (metrics.json's
  ``trials``) and the trials the firmware did not learn from (FaultFlags
  bit 5 in CONTROLLER_STATUS during the trial);
- the goals (:func:`goals`), each met, not met, or not evaluated when the
  run has too few trials to tell:

  * the RMS error at least :data:`REDUCTION` times lower than in trial 0
    within the first :data:`HORIZON` trials (:data:`REDUCTION_ROBUST` times
    when ``payload_kg`` puts another payload on the rod than the scenario's,
    the plant the gains were not designed on);
  * no growth: from trial :data:`HORIZON` on, no trial's RMS error and no
    trial's largest error more than :data:`GROWTH` above the best of the
    trials since :data:`HORIZON` (the learning has had the first HORIZON
    trials to converge; the excess over the best of all trials, the first
    trials' transient included, is reported beside it);
  * the design check (:mod:`host.design.learning`): ``||Q((1 - f) - z^l L P)||_inf
    < 1`` on the loop identified from this run's trials 1-6;

- ``learning.png`` (the curve, log scale), ``trials.png`` (the error of the
  first, a middle and the last trial over the cycle) and ``learn.json``.

A run that was not clean (a SAFE entry, a refused change, a silent node, lost
data) is never called good, whatever its goals say: its figures are not the
learning ILC's alone (``good`` in learn.json, :attr:`LearnResult.good`).

Across processes (``LearnOptions.processes``: :func:`host.bench.processes.run_processes`,
every node its own process on the wall clock) the firmware keeps the rule an MCU
has: it sees only late frames, and freezes the trial they fall in.  The bench knows
more: a trial in which the bench's side missed (a node process not scheduled, the
machine, the bus relay: metrics.json's ``timing.bench_missed_s``) is *disturbed*
(:func:`disturbed_trials`), and the goals are judged on the undisturbed trials
only, so a trial the bench spoilt is neither the learning's success nor its
failure.  learn.json's ``bench`` says which trials were disturbed and why, and
which frozen trials the bench froze and which the firmware froze by itself.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

from dbc import PERIOD_S
from dbc.enums import FaultFlag
from firmware_model.params import PARAMS
from host.analysis.artifacts import write_artifacts
from host.analysis.expect import RunFrames
from host.analysis.judge import judge
from host.analysis.metrics import BAND_2MM_M, Series
from host.analysis.metrics_types import (
    DesignCheck,
    LearnBench,
    LearnGoal,
    LearnReport,
    as_metrics,
)
from host.analysis.plots import plot_trial_errors, plot_trials
from host.analysis.results import RunResult
from host.analysis.verdict import Check, Judgement, Verdict
from host.base.argtypes import Number, count
from host.base.errors import UsageError
from host.base.jsonfile import write_json
from host.base.options import check_options, option
from host.base.outdir import writes_into
from host.bench import engines
from host.bench.lockstep import BenchOptions, BenchResult, RunInterrupted
from host.bench.processes import ProcessOptions, run_processes
from host.bench.wiring import BusConfig
from host.design import learning as ilc_design
from host.gains.rules import learning_warning
from host.gains.units import format_physical
from host.scenarios.scenario import (
    Expectations,
    Scenario,
    initial_params,
    trial_samples,
    with_trials,
)

HORIZON = 20
"""Trials within which the error must have fallen (trials 0 .. HORIZON - 1)."""
REDUCTION = 10.0
"""RMS error of trial 0 over the best RMS within :data:`HORIZON`, on the scenario's own payload."""
REDUCTION_ROBUST = 5.0
"""The same with another payload than the scenario's (the plant the design did not see)."""
GROWTH = 0.05
"""From trial :data:`HORIZON` on, no trial's RMS or largest error 5 % above the best since."""
LEARN_JSON = "learn.json"


DEFAULT_TRIALS = 30
"""Enough to evaluate every goal (the growth goals need more than 20 trials)."""


@dataclass
class LearnOptions:
    scenario: Scenario
    """As loaded; its first trial is the cycle that is repeated."""
    out_dir: Path
    trials: int = option(
        DEFAULT_TRIALS, "--trials", "number of trials", type=count(1, 10000), metavar="N"
    )
    payload_kg: float | None = option(
        None,
        "--payload",
        "a constant payload instead of the scenario's (a robustness run)",
        type=Number(0.0, 1000.0, unit="kg"),
        metavar="KG",
    )
    """A constant payload instead of the scenario's profile (a robustness run)."""
    epoch_s: float = 0.0
    progress: Callable[[int, int], None] | None = None
    """Called with (ticks done, ticks in all) as the bench runs."""
    processes: ProcessOptions | None = None
    """Run every node as its own process on the wall clock with these options (None: the
    lock-step bench)."""
    engine: str = engines.DEFAULT
    """The bench engine asked for (:func:`host.bench.engines.resolve`)."""
    firmware: str | None = None
    """The firmware's implementation (``--firmware``; None: the engine's default)."""
    bus_kwargs: BusConfig | None = None
    """The bus the nodes share (python-can options); None: a private one (lock-step) or a
    bus server of the run's own (``processes``)."""

    def __post_init__(self) -> None:
        check_options(self)


@dataclass
class LearnResult:
    report: LearnReport
    """What learn.json holds."""
    metrics: dict[str, Any]
    paths: list[Path] = field(default_factory=list)
    interrupted: bool = False

    @property
    def good(self) -> bool:
        """A clean run that met every goal."""
        return bool(self.report["good"])


def learning_scenario(opts: LearnOptions) -> Scenario:
    """The scenario as ``learn`` runs it: N trials, the learning ILC, the payload override.

    Raises ValueError when the firmware's trial length (lilc_trial_len, from
    the scenario's [gains] or the default) is not the scenario's trial, or
    when the learning ILC would not learn with the starting set (it diverges
    at DC, :func:`firmware_model.controllers.learning_dc_ok`).
    """
    sc = with_trials(opts.scenario.replace(controller="learning_ilc"), opts.trials)
    if opts.payload_kg is not None:
        if not (math.isfinite(opts.payload_kg) and 0.0 <= opts.payload_kg <= 1000.0):
            raise UsageError(f"--payload must be in [0, 1000] kg, got {opts.payload_kg:g}")
        sc = sc.replace(payload=((0.0, float(opts.payload_kg)),))
    problem = trial_length_problem(sc)
    if problem is not None:
        raise UsageError(problem)

    warning = learning_warning(initial_params(sc))
    if warning is not None:
        raise UsageError(f"{sc.name}: {warning}")
    return sc


def trial_length_problem(sc: Scenario) -> str | None:
    """Why the firmware's learning trial does not match the scenario's trial, or None."""
    n = trial_samples(sc)
    fw = initial_params(sc).lilc_trial_len
    if fw == n:
        return None
    return (
        f"{sc.name}: a trial is {n} samples ({n * PERIOD_S:g} s) but the firmware learns over "
        f"lilc_trial_len = {fw} samples: set [gains] lilc_trial_len = {n} in the scenario"
    )


@writes_into("opts.out_dir")
def run_learning(opts: LearnOptions) -> LearnResult:
    """Run the trials on the bench and write learn.json, learning.png and trials.png."""

    sc = learning_scenario(opts)
    bench = BenchOptions(
        scenario=sc,
        out_dir=opts.out_dir,
        plots=False,
        progress=opts.progress,
        epoch_s=opts.epoch_s,
        firmware=opts.firmware or "python",
        bus_kwargs=opts.bus_kwargs,
    )
    if opts.processes is not None:
        bench.clock = "realtime"
    resolved = engines.resolve(
        "bus" if opts.processes is not None else opts.engine, opts.firmware, bench
    )
    engines.say(resolved)
    bench = dataclasses.replace(bench, firmware=resolved.firmware)
    interrupted = False
    try:
        if opts.processes is None:
            res = engines.simulate(bench, resolved.engine)
        else:  # the processes' runner writes its files as it ends; the judgement follows
            res = run_processes(bench, opts.processes).run
    except RunInterrupted as stopped:
        res = stopped.result.run if isinstance(stopped.result, BenchResult) else stopped.result
        interrupted = True
    m = res.metrics
    report = build_report(sc, opts, m, res.series)
    report["interrupted"] = interrupted
    verdict = learning_judgement(res, report)
    m["judgement"] = report["judgement"] = verdict.to_json()
    m["verdict"] = report["verdict"] = verdict.verdict.name
    report["bench_engine"] = resolved.as_json()
    out = Path(opts.out_dir)
    files = write_artifacts(res, out, plots=False)
    paths = [p for p in (res.trace_path, files.metrics_path) if p is not None]
    path = out / LEARN_JSON
    write_json(path, report)
    paths.append(path)
    paths += _plots(sc, report, res.series, out)
    return LearnResult(report, m, paths, interrupted)


def learning_judgement(res: RunResult, report: LearnReport) -> Judgement:
    """One verdict on the learning goals: the run clean, each goal met (not evaluated:
    INCONCLUSIVE); the tracking and trial 0's error (before any learning) as notes."""
    base = judge(RunFrames.of(res), Expectations(clean=True))
    goals = [
        Check(
            g["goal"],
            Verdict.PASS
            if g["met"] is True
            else Verdict.FAIL
            if g["met"] is False
            else Verdict.INCONCLUSIVE,
            g["measured"],
        )
        for g in report["goals"]
    ]
    notes: list[Check] = []
    rms, peak = report["rms_error_m"], report["max_abs_error_m"]
    if rms:
        notes.append(
            Check(
                "trial 0 (before any learning)",
                Verdict.PASS,
                f"RMS error {rms[0] * 1e3:.2f} mm, largest {peak[0] * 1e3:.2f} mm",
                rms[0],
                unit="m",
                note=True,
            )
        )
    return Judgement(base.judged + tuple(goals) + base.notes + tuple(notes))


TRIAL_EDGE_TICKS = 5
"""How far the firmware's trial may start after the bench's schedule in real time (its
TrialStart's way through the relay and its own period): 5 periods, 50 ms."""


def build_report(
    sc: Scenario, opts: LearnOptions, m: Mapping[str, object], series: Series | None
) -> LearnReport:
    """learn.json: the curve, the goals, the design check, the run's cleanliness."""
    m = as_metrics(m)
    trials = m.get("trials") or []
    rms = [tr["rms_error_m"] for tr in trials]
    peak = [tr["max_abs_error_m"] for tr in trials]
    n = trial_samples(sc)
    robust = opts.payload_kg is not None and opts.payload_kg != opts.scenario.payload_at(0.0)
    frozen = frozen_trials(series, n) if series is not None else []
    design = design_check(sc, series)
    disturbed = disturbed_trials(sc, m, series) if m.get("processes") else {}
    goal_list = goals(rms, peak, robust=robust, design=design, skip=set(disturbed))
    params = initial_params(sc)
    nodes = cast("dict[str, Any]", m.get("nodes") or {})  # free-form JSON to the types
    firmware = nodes.get("firmware") or {}
    return {
        "scenario": sc.name,
        "trials": opts.trials,
        "trial_samples": n,
        "payload_kg": opts.payload_kg,
        "design_payload_kg": opts.scenario.payload_at(0.0),
        "robust": robust,
        "params": {
            p.name: format_physical(p, getattr(params, p.name))
            for p in PARAMS
            if p.name.startswith("lilc_")
        },
        "rms_error_m": rms,
        "max_abs_error_m": peak,
        "frozen_trials": frozen,
        "firmware_learning": firmware.get("learning"),
        "bench": (
            bench_report(m, disturbed, frozen, len(sc.trial_starts), measured=len(rms))
            if m.get("processes")
            else None
        ),
        "goals": goal_list,
        "all_goals_met": all(g["met"] is True for g in goal_list),
        "good": bool(m.get("clean")) and all(g["met"] is True for g in goal_list),
        "design_check": design,
        "run": {
            "clean": bool(m.get("clean")),
            "problems": list(m.get("problems") or []),
            "metrics": "metrics.json",
        },
    }


def disturbed_trials(
    sc: Scenario, m: Mapping[str, object], series: Series | None = None
) -> dict[int, str]:
    """Trials in which the bench's side missed, each with the first thing it missed.

    The bench's side missed in a trial when a frame the bench made late reached a node
    late (missing in its period, a period late, or rejected as stale): what the firmware
    and the plant computed was then not what the experiment asked.  A deadline the bench
    missed with every frame still in time changed nothing, and does not disturb.  Each
    trial is read against :data:`RULES` in their order; the first that says why it was
    disturbed gives its reason.  From metrics.json's ``timing`` (``bench_disturbed_s``,
    ``late_frames``), its firmware events and trials, and with the run's ``series`` the
    positions at each trial's start.
    """
    run = _Disturbances.of(sc, m, series)
    out: dict[int, str] = {}
    for trial in _trials(sc):
        why = next((w for rule in RULES if (w := rule(trial, run, out)) is not None), None)
        if why is not None:
            out[trial.index] = why
    return out


@dataclass(frozen=True)
class _Trial:
    """A trial as the rules see it: its index, its first tick, and its window in scenario
    seconds widened by :data:`TRIAL_EDGE_TICKS` each side (the firmware's trial is the
    bench's shifted by its TrialStart's way to it: a miss within the edge of a boundary may
    have fallen in either trial, so it disturbs both)."""

    index: int
    first_tick: int
    start_s: float
    end_s: float

    def overlaps(self, span: tuple[float, float]) -> bool:
        return span[0] < self.end_s and span[1] >= self.start_s


def _trials(sc: Scenario) -> list[_Trial]:
    starts = list(sc.trial_starts) + [sc.n_ticks]
    edge = TRIAL_EDGE_TICKS * PERIOD_S
    return [
        _Trial(i, k0, k0 * PERIOD_S - edge, k1 * PERIOD_S + edge)
        for i, (k0, k1) in enumerate(zip(starts[:-1], starts[1:], strict=True))
    ]


@dataclass(frozen=True)
class _Disturbances:
    """What the rules read from a run (metrics.json's free-form ``timing`` as JSON)."""

    spans: list[tuple[float, float]]
    """``timing.bench_disturbed_s``: the spans in which the bench's side missed."""
    frames: list[dict[str, Any]]
    """``timing.late_frames`` on the bench's side (not a node's own late send or start)."""
    safe: list[tuple[float, float]]
    """The SAFE spans the bench's misses caused (:func:`safe_after_bench`)."""
    late_starts: dict[int, str]
    """The trials whose TrialStart came late (:func:`late_trial_starts`)."""
    series: Series | None

    @classmethod
    def of(cls, sc: Scenario, m: Mapping[str, object], series: Series | None) -> _Disturbances:
        m = as_metrics(m)
        timing = cast("dict[str, Any]", m.get("timing") or {})  # free-form JSON to the types
        spans = [(float(a), float(b)) for a, b in timing.get("bench_disturbed_s") or []]
        frames = [
            f
            for f in timing.get("late_frames") or []
            if f.get("side") in ("bench", "unknown")
            and not str(f.get("what", "")).startswith(("late_send", "late_start"))
        ]
        return cls(spans, frames, safe_after_bench(m, spans), late_trial_starts(sc, m), series)


Rule = Callable[[_Trial, _Disturbances, Mapping[int, str]], str | None]
"""Why a trial was disturbed, or None: from the trial, the run, and the trials before it
already found disturbed (trial index -> why)."""


def _bench_missed(trial: _Trial, run: _Disturbances, found: Mapping[int, str]) -> str | None:
    """The bench's side missed in the trial's window: the first late frame in it, with its
    cause, or the first moment of the miss."""
    hits = [span for span in run.spans if trial.overlaps(span)]
    if not hits:
        return None
    first = next((f for f in run.frames if trial.start_s <= f["t_s"] < trial.end_s), None)
    if first is None:
        return f"the bench missed at {max(hits[0][0], trial.start_s):.2f} s"
    return (
        f"{first['frame']} {first['what']} at the {first['at']} at {first['t_s']:.2f} s: "
        f"{first['cause']}"
    )


def _safe_after_miss(trial: _Trial, run: _Disturbances, found: Mapping[int, str]) -> str | None:
    """The firmware was in SAFE, sent there by the bench's miss, during the trial."""
    held = next((span for span in run.safe if trial.overlaps(span)), None)
    if held is None:
        return None
    return (
        f"the firmware was out of control from {held[0]:.2f} to {held[1]:.2f} s: "
        "SAFE after the bench's miss, then its re-arm"
    )


def _late_start(trial: _Trial, run: _Disturbances, found: Mapping[int, str]) -> str | None:
    """The trial's TrialStart reached the bus late (:func:`late_trial_starts`)."""
    return run.late_starts.get(trial.index)


def _started_off_path(trial: _Trial, run: _Disturbances, found: Mapping[int, str]) -> str | None:
    """A trial after a disturbed one that began with the cylinder off the experiment's path:
    in the periods just before its start the position was more than the +-2 mm band from
    the setpoint (or not seen).  A trial starts from the state the last one left, so the
    bench's miss carried into it (measured in CI: a 0.44 s stall of every node in trial 6
    left the cylinder 16.7 mm short at trial 7's start, the valve saturated on 54 of its
    170 samples and the firmware froze it by its own rule; the run's other trials began
    within 1.4 mm).  A disturbed trial that ends back on the path passes nothing on.
    """
    i = trial.index
    if run.series is None or i - 1 not in found:
        return None
    r, y, k = run.series.setpoint_m, run.series.position_m, trial.first_tick
    errors = [
        abs(r[j] - y[j])
        for j in range(max(0, k - TRIAL_EDGE_TICKS), min(k, len(r)))
        if not (math.isnan(r[j]) or math.isnan(y[j]))
    ]
    worst = max(errors, default=math.nan)
    if math.isnan(worst):
        return f"it began after disturbed trial {i - 1} with no position seen at its start"
    if worst > BAND_2MM_M:
        return (
            f"it began {worst * 1e3:.1f} mm off the setpoint, where disturbed trial "
            f"{i - 1} left the cylinder (more than the +-2 mm band)"
        )
    return None


RULES: tuple[Rule, ...] = (_bench_missed, _safe_after_miss, _late_start, _started_off_path)
"""What disturbs a trial, in precedence: the bench's miss in it, a SAFE that miss caused,
a late TrialStart, a start off the path a disturbed trial left."""


SAFE_AFTER_MISS_S = 0.2
"""A SAFE entry this soon after a span the bench disturbed is that span's: the firmware's
input timeouts (30-50 ms) fired on the frames the bench did not deliver."""


def safe_after_bench(
    m: Mapping[str, object], spans: list[tuple[float, float]]
) -> list[tuple[float, float]]:
    """(entry, exit + the edge) of each SAFE entry the bench's misses caused (within
    :data:`SAFE_AFTER_MISS_S` of a disturbed span): until the firmware is back, every trial
    it overlaps ran without control, which the bench's miss did (measured: a 0.4 s stall
    in trial 10 sent it to SAFE until 19.45 s, and it 'froze' trial 11).  A SAFE entry of
    the firmware's own, away from any miss, is not in it."""
    events = [e for e in as_metrics(m).get("events") or [] if e.get("node") == "firmware"]
    out: list[tuple[float, float]] = []
    for e in events:
        if e["kind"] != "safe_entry":
            continue
        t = float(e["t_s"])
        if not any(a <= t <= b + SAFE_AFTER_MISS_S for a, b in spans):
            continue
        back = next(
            (float(x["t_s"]) for x in events if x["kind"] == "safe_exit" and x["t_s"] > t),
            math.inf,
        )
        out.append((t, back + TRIAL_EDGE_TICKS * PERIOD_S))
    return out


def late_trial_starts(sc: Scenario, m: Mapping[str, object]) -> dict[int, str]:
    """Trials whose TrialStart reached the bus a period or more after the bench's schedule
    (the host fell behind and caught up, or carried a start it had skipped): the firmware
    started that trial late, and the next TrialStart, on time, cut it short, so it could
    not learn from it.  From the trace's trials (metrics.json's ``trials``, each at the tick
    its TrialStart was seen), each matched to the nearest scheduled start."""
    starts = list(sc.trial_starts)
    if not starts:
        return {}
    out: dict[int, str] = {}
    for trial in as_metrics(m).get("trials") or []:
        seen = round(float(trial["t_s"]) / PERIOD_S)
        i = min(range(len(starts)), key=lambda j: abs(starts[j] - seen))
        late = seen - starts[i]
        if late >= 1:
            out[i] = (
                f"its TrialStart reached the bus {late} period(s) late, at "
                f"{seen * PERIOD_S:.2f} s: the firmware's trial was cut short"
            )
    return out


def bench_report(
    m: Mapping[str, object],
    disturbed: dict[int, str],
    frozen: list[int],
    trials: int,
    *,
    measured: int | None = None,
) -> LearnBench:
    """learn.json's ``bench``: the scheduling, the disturbed trials, who froze which trial.

    ``trials``: the scenario's trials (those :func:`disturbed_trials` looked at);
    ``measured``: how many of them the trace marked (a bench that lost the host's
    SETPOINT frames loses trial starts), kept beside it.
    """
    m = as_metrics(m)
    sched = m.get("scheduling") or {}
    return {
        "scheduling": sched.get("note"),
        "real_time": sched.get("real_time"),
        "load_average": m.get("load_average"),
        "disturbed_trials": sorted(disturbed),
        "disturbed_why": {str(k): v for k, v in sorted(disturbed.items())},
        "disturbed_fraction": round(len(disturbed) / trials, 4) if trials else None,
        "frozen_by_bench": [k for k in frozen if k in disturbed],
        "frozen_by_firmware": [k for k in frozen if k not in disturbed],
        "undisturbed_trials": trials - len(disturbed),
        "trials_measured": measured if measured is not None else trials,
    }


def frozen_trials(series: Series, trial_samples: int) -> list[int]:
    """Trials during which the firmware flagged its learning frozen (FaultFlags bit 5).

    The flag is the trial in progress's, in the firmware's own trial: that starts when its
    TrialStart arrives, up to :data:`TRIAL_EDGE_TICKS` after the bench's schedule. So a
    flag that runs on from the end of one trial into the first samples of the next, and
    stops there, is the earlier trial's, not the next one's.
    """
    flags = [
        not math.isnan(v) and bool(int(v) & FaultFlag.LEARNING_FROZEN) for v in series.fault_flags
    ]
    out: set[int] = set()
    for k, flagged in enumerate(flags):
        if not flagged:
            continue
        i, j = divmod(k, trial_samples)
        carried = (
            i > 0
            and j < TRIAL_EDGE_TICKS
            and all(flags[k - j - 1 : k + 1])  # flagged since the previous trial's end
            and not all(flags[k - j : k - j + TRIAL_EDGE_TICKS + 1])  # and cleared soon
        )
        out.add(i - 1 if carried else i)
    return sorted(out)


def design_check(sc: Scenario, series: Series | None) -> DesignCheck:
    """The monotonic-convergence condition on the loop identified from this run."""

    if series is None:
        return {"done": False, "reason": "no trace to identify the loop from"}
    try:
        model = ilc_design.identify(
            series.position_m, series.valve_v, list(sc.trial_starts[: ilc_design.IDENT_PAIRS + 2])
        )
    except ValueError as exc:
        return {"done": False, "reason": str(exc)}
    conv = ilc_design.convergence(initial_params(sc), model.tf())
    return {
        "done": True,
        "model_fit": round(model.fit, 4),
        "model_trials": [f"{k}-{k + 1}" for k in model.trials],
        "loop_stable": conv.loop_stable,
        "norm": round(conv.norm, 4),
        "norm_at_hz": round(conv.at_hz, 2),
        "norm_at_dc": round(conv.dc, 4),
        "converges": conv.converges,
    }


def goals(
    rms: list[float],
    peak: list[float],
    *,
    robust: bool,
    design: DesignCheck,
    skip: set[int] | None = None,
) -> list[LearnGoal]:
    """The goals of the module docstring on a learning curve; ``met`` None: not evaluated.

    ``skip``: trials the bench disturbed, left out of every goal (their indices kept).
    """
    skip = skip or set()
    ratio_goal = REDUCTION_ROBUST if robust else REDUCTION
    out = [_reduction(rms, ratio_goal, skip)]
    word = "bounded" if robust else "no growth"
    out.append(_growth(rms, f"{word}: RMS error", "RMS", skip))
    out.append(_growth(peak, f"{word}: largest error", "largest error", skip))
    if skip:
        for g in out:
            g["measured"] += f" (on the {len(rms) - len(skip & set(range(len(rms))))} trials "
            g["measured"] += "the bench did not disturb)"
    if design.get("done"):
        out.append(
            {
                "goal": "design check: ||Q((1-f) - z^l L P)||inf < 1 on the identified loop",
                "measured": f"{design['norm']:.2f} at {design['norm_at_hz']:.1f} Hz "
                f"(model fit {design['model_fit'] * 100:.0f} %, trials "
                f"{', '.join(design['model_trials'])})",
                "met": bool(design["converges"]),
            }
        )
    else:
        out.append(
            {
                "goal": "design check: ||Q((1-f) - z^l L P)||inf < 1 on the identified loop",
                "measured": f"not done: {design['reason']}",
                "met": None,
            }
        )
    return out


def _reduction(rms: list[float], ratio_goal: float, skip: set[int]) -> LearnGoal:
    goal = f"RMS error {ratio_goal:g}x lower than trial 0 within {HORIZON} trials"
    if 0 in skip and rms:
        return {"goal": goal, "measured": "not evaluated: the bench disturbed trial 0", "met": None}
    window = [(k, v) for k, v in enumerate(rms[1:HORIZON], start=1) if k not in skip]
    if not window or rms[0] <= 0:
        return {"goal": goal, "measured": "not evaluated: fewer than 2 trials", "met": None}
    k, best = min(window, key=lambda kv: kv[1])
    ratio = rms[0] / best if best > 0 else math.inf
    met: bool | None = ratio >= ratio_goal
    measured = f"{ratio:.1f}x ({rms[0] * 1e3:.2f} -> {best * 1e3:.3f} mm at trial {k})"
    if met:
        first = next(j for j, v in enumerate(rms) if v * ratio_goal <= rms[0] and j not in skip)
        measured += f"; {ratio_goal:g}x from trial {first}"
    if not met and len(rms) < HORIZON:
        met = None
        measured += f"; only {len(rms)} trials run"
    return {"goal": goal, "measured": measured, "met": met, "ratio": ratio}


def _growth(values: list[float], goal: str, what: str, skip: set[int]) -> LearnGoal:
    """From trial HORIZON on, each trial against the best of the trials since HORIZON.

    The learning is given the first HORIZON trials to converge (the reduction
    goal's horizon); growth after that is what this measures.  The excess over
    the best of *all* earlier trials, the first trials' transient included, is
    reported beside it (``worst_excess_all``) but does not decide.
    """
    goal = (
        f"{goal} <= {GROWTH * 100:g} % above the best since trial {HORIZON}, "
        f"on every trial from {HORIZON} on"
    )
    if len(values) <= HORIZON:
        return {
            "goal": goal,
            "measured": f"not evaluated: needs more than {HORIZON} trials, ran {len(values)}",
            "met": None,
        }
    kept = [k for k in range(HORIZON, len(values)) if k not in skip]
    if not kept:
        return {"goal": goal, "measured": "not evaluated: the bench disturbed every trial "
                f"from {HORIZON} on", "met": None}  # fmt: skip
    early = [v for k, v in enumerate(values[:HORIZON]) if k not in skip] or values[:HORIZON]
    worst, at, worst_all = 0.0, kept[0], 0.0
    best, best_all = math.inf, min(early)
    for k in kept:
        best, best_all = min(best, values[k]), min(best_all, values[k])
        if best > 0 and values[k] / best - 1.0 > worst:
            worst, at = values[k] / best - 1.0, k
        if best_all > 0:
            worst_all = max(worst_all, values[k] / best_all - 1.0)
    return {
        "goal": goal,
        "measured": f"worst {worst * 100:.1f} % (trial {at}); {what} "
        f"{values[kept[0]] * 1e3:.3f} mm at trial {kept[0]}, {values[kept[-1]] * 1e3:.3f} mm at "
        f"trial {kept[-1]}; {worst_all * 100:.1f} % above the best of all trials",
        "met": worst <= GROWTH,
        "worst_excess": worst,
        "worst_excess_all": worst_all,
    }


def _plots(sc: Scenario, report: LearnReport, series: Series | None, out: Path) -> list[Path]:
    title = f"{sc.name}: learning ILC, {report['trials']} trials"
    if report.get("payload_kg") is not None:
        title += f", payload {report['payload_kg']:g} kg"
    pairs = zip(report["rms_error_m"], report["max_abs_error_m"], strict=True)
    trials = [
        {"trial": k, "rms_error_m": r, "max_abs_error_m": p} for k, (r, p) in enumerate(pairs)
    ]
    rms = report["rms_error_m"]
    goal = rms[0] / (REDUCTION_ROBUST if report["robust"] else REDUCTION) if rms else None
    paths = plot_trials(trials, out, title=title, frozen=report["frozen_trials"], goal_rms_m=goal)
    if series is None or not rms:
        return paths
    n = report["trial_samples"]
    count = len(rms)
    picks = sorted({0, count // 2, count - 1})
    errors = {
        k: [
            r - y
            for r, y in zip(
                series.setpoint_m[k * n : (k + 1) * n],
                series.position_m[k * n : (k + 1) * n],
                strict=True,
            )
        ]
        for k in picks
    }
    paths += plot_trial_errors(errors, out, title=title, reference_m=list(sc.reference[:n]))
    return paths
