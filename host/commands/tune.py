"""``pneubench tune``: find gains by simulation (differential evolution over bench runs on Dask)."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path
from typing import Any

from firmware_model.params import PARAM_BY_NAME, Params
from host import gains
from host.commands import (
    SEED,
    WEIGHT,
    HelpFormatter,
    Number,
    add_scenario_options,
    add_study_output_options,
    count,
    scenario_label,
)
from host.errors import UsageError
from host.interfaces.busopts import add_bus_options, bus_kwargs, open_bus
from host.scenario import load
from host.studies.tune import DEFAULT_SPACES, TuneSettings, Weights, parse_space
from host.studies.tune_report import TuneReport, tune_and_report


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    spaces = "; ".join(
        f"{c}: " + ", ".join(f"{n}={lo:g}:{hi:g}" for n, (lo, hi) in s.items())
        for c, s in DEFAULT_SPACES.items()
    )
    p = subparsers.add_parser(
        "tune",
        help="find gains by simulation: an optimiser over lock-step bench runs on Dask",
        description="Tune the firmware's gains for a scenario: scipy's differential evolution "
        "proposes parameter sets, each is run as a whole lock-step bench run (on the compiled "
        "kernel, or with --engine bus on the python-can path `pneubench run` uses: the same "
        "frames) on a Dask cluster, and scored by a cost of ISE plus penalties. Sets "
        "the firmware would refuse are not run. Writes tune.json, convergence.png, pareto.png, "
        "the best and the starting runs side by side, and the best set as a gains file and a "
        f"[gains] block. Default parameters: {spaces}.",
        epilog="examples:\n"
        "  pneubench tune --scenario paper-tracking --controller pid --budget 400\n"
        "  pneubench tune --controller ilc --params ilc_m0=20:60 --params ilc_alpha=0:0.9\n"
        "  pneubench tune --controller pid --scheduler tcp://127.0.0.1:8786\n"
        "  pneubench tune --controller pid --push '-i remote -c ws://127.0.0.1:54701/'",
        formatter_class=HelpFormatter,
    )
    add_scenario_options(p)
    _add_search_options(p)
    _add_stop_options(p.add_argument_group("when to stop (before the budget)"))
    _add_cost_options(p.add_argument_group("cost weights (the cost is ISE [m^2 s] plus these)"))
    p.add_argument(
        "--push",
        default=None,
        metavar="BUS-OPTIONS",
        help="write the best set to a live firmware over XCP on this bus (python-can "
        "options in one string), commit, read back and verify",
    )
    add_study_output_options(p, "runs/tune-SCENARIO-CONTROLLER", dask=True)
    p.set_defaults(func=_do_tune)


def _add_search_options(p: argparse.ArgumentParser) -> None:
    """What the optimiser searches and how hard: --params, --budget, --seed, --popsize."""
    p.add_argument(
        "--params",
        action="append",
        default=[],
        metavar="NAME=LO:HI",
        help="a parameter to tune and its physical range (repeatable; default: the "
        "controller's own set)",
    )
    p.add_argument(
        "--budget",
        type=count(1, 1_000_000),
        default=TuneSettings.budget,
        metavar="N",
        help="evaluations at most",
    )
    p.add_argument(
        "--seed",
        type=SEED,
        default=TuneSettings.seed,
        metavar="K",
        help="the optimiser's seed: the same seed gives the same result",
    )
    p.add_argument(
        "--popsize",
        type=count(2, 1000),
        default=TuneSettings.popsize,
        metavar="P",
        help="population per parameter",
    )


def _add_stop_options(c: argparse._ArgumentGroup) -> None:
    """The stop rules that may end a tune before its budget."""
    c.add_argument(
        "--tol",
        type=Number(0.0, 1.0),
        default=TuneSettings.tol,
        metavar="T",
        help="scipy's convergence: stop when the population's costs spread less than T times "
        "their mean (0: never)",
    )
    c.add_argument(
        "--patience",
        type=count(0, 10_000),
        default=TuneSettings.patience,
        metavar="G",
        help="stop when the best cost improved by less than --min-improvement over G "
        "generations (0: never)",
    )
    c.add_argument(
        "--min-improvement",
        type=Number(0.0, 1.0),
        default=TuneSettings.min_improvement,
        metavar="R",
        help="relative improvement that counts",
    )


def _add_cost_options(g: argparse._ArgumentGroup) -> None:
    """The cost's weights beside the ISE, at Weights' defaults."""
    w = Weights()
    g.add_argument(
        "--w-overshoot",
        type=WEIGHT,
        default=w.overshoot_per_pct,
        metavar="W",
        help="per %% of first-step overshoot above --overshoot-limit",
    )
    g.add_argument(
        "--overshoot-limit",
        type=Number(0.0, 1000.0, unit="%"),
        default=w.overshoot_limit_pct,
        metavar="PCT",
        help="overshoot allowed without penalty [%%]",
    )
    g.add_argument(
        "--w-settling",
        type=WEIGHT,
        default=w.settling_per_s,
        metavar="W",
        help="per s of 2 %% settling summed over the steps",
    )
    g.add_argument(
        "--w-unheld",
        type=WEIGHT,
        default=w.unheld_per_step,
        metavar="W",
        help="per step not held within +-2 mm",
    )
    g.add_argument(
        "--w-saturation",
        type=WEIGHT,
        default=w.saturation_per_s,
        metavar="W",
        help="per s with the valve at +-12 V",
    )
    g.add_argument(
        "--w-unclean",
        type=WEIGHT,
        default=w.unclean,
        metavar="W",
        help="for a run that was not clean",
    )


def _do_tune(args: argparse.Namespace) -> int:
    sc = load(args.scenario)
    if args.controller:
        sc = sc.replace(controller=args.controller)
    dims = parse_space(args.params, sc.controller)
    if args.budget < 1 or args.popsize < 2:
        raise UsageError("--budget must be >= 1 and --popsize >= 2")
    if not (0 <= args.tol < 1e6) or args.patience < 0 or not (0 <= args.min_improvement < 1):
        raise UsageError(
            "--tol must be >= 0, --patience >= 0 and --min-improvement in [0, 1), got "
            f"{args.tol:g}, {args.patience}, {args.min_improvement:g}"
        )
    weights = Weights(
        args.w_overshoot,
        args.overshoot_limit,
        args.w_settling,
        args.w_unheld,
        args.w_saturation,
        args.w_unclean,
    )
    if any(
        v < 0
        for v in (
            args.w_overshoot,
            args.w_settling,
            args.w_unheld,
            args.w_saturation,
            args.w_unclean,
        )
    ):
        raise UsageError("cost weights must be >= 0")
    push_kwargs = _push_bus(args.push) if args.push is not None else None
    out = args.out or Path("runs") / f"tune-{scenario_label(args.scenario, sc)}-{sc.controller}"
    settings = TuneSettings(
        args.budget, args.seed, args.popsize, args.tol, args.patience, args.min_improvement
    )

    report = tune_and_report(
        sc,
        dims,
        weights,
        settings,
        out,
        workers=args.workers,
        scheduler=args.scheduler,
        quiet=args.quiet,
        bench_engine=args.engine,
        firmware=args.firmware,
    )
    if report["interrupted"]:
        return 130
    if report.get("best") is None:  # tune.json says what each candidate was and why
        print(
            f"error: no candidate could be run and costed ({report['refused']} refused by the "
            f"firmware's validation, {report['evaluations_run']} run): no best set, nothing "
            "written to push",
            file=sys.stderr,
        )
        return 1
    if push_kwargs is not None:
        _push(push_kwargs, Params(**sc.gains), report)
    return 0


def _push_bus(text: str) -> dict[str, Any]:
    """``"-i remote -c ws://..."`` -> can.Bus keyword arguments (checked before tuning)."""

    parser = argparse.ArgumentParser(prog="--push", add_help=False, exit_on_error=False)
    add_bus_options(parser)
    try:
        ns, extra = parser.parse_known_args(shlex.split(text))
    except (argparse.ArgumentError, ValueError) as exc:
        raise UsageError(f"--push: not python-can bus options: {exc}") from None
    if extra:
        raise UsageError(f"--push: not python-can bus options: {' '.join(extra)}")
    return bus_kwargs(ns) or {}


def _push(kwargs: dict[str, Any], start: Params, report: TuneReport) -> None:
    best = report["best"]
    assert best is not None  # checked by the caller: no best, no push
    bus = open_bus(kwargs)
    try:  # the whole set the tune ran: the scenario's starting set with the tuned values
        result = gains.push(bus, gains.merged(start, best["gains_raw"]))
    finally:
        bus.shutdown()
    for name in best["gains_raw"]:
        p = PARAM_BY_NAME[name]
        old = gains.format_physical(p, getattr(result.before, name))
        new = gains.format_physical(p, getattr(result.after, name))
        print(f"pushed {name}: {old} -> {new} {p.unit} (verified)")
    print("the best set is active on the firmware (read back and compared)", file=sys.stderr)
