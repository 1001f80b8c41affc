"""``pneubench tune``: find gains by simulation (differential evolution over bench runs on Dask)."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path
from typing import Any

from firmware_model.params import PARAM_BY_NAME, Params
from host import gains
from host.base.errors import UsageError
from host.base.options import add_options, from_options
from host.commands import (
    HelpFormatter,
    add_scenario_options,
    add_study_output_options,
    scenario_label,
)
from host.interfaces.busopts import add_bus_options, bus_kwargs, open_bus
from host.scenarios.scenario import load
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
    add_options(
        p,
        TuneSettings,
        "tol",
        "patience",
        "min_improvement",
        title="when to stop (before the budget)",
    )
    add_options(p, Weights, title="cost weights (the cost is ISE [m^2 s] plus these)")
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
    add_options(p, TuneSettings, "budget", "seed", "popsize")


def _do_tune(args: argparse.Namespace) -> int:
    sc = load(args.scenario)
    if args.controller:
        sc = sc.replace(controller=args.controller)
    dims = parse_space(args.params, sc.controller)
    weights = from_options(Weights, args)
    settings = from_options(TuneSettings, args)
    push_kwargs = _push_bus(args.push) if args.push is not None else None
    out = args.out or Path("runs") / f"tune-{scenario_label(args.scenario, sc)}-{sc.controller}"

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
