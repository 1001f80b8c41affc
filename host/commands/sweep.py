"""``pneubench sweep``: a Monte Carlo or grid robustness sweep of a scenario over varied plants."""

from __future__ import annotations

import argparse
from pathlib import Path

from host.commands import (
    SEED,
    HelpFormatter,
    add_scenario_options,
    add_study_output_options,
    count,
    scenario_label,
)
from host.gains import load as load_gains
from host.scenarios.scenario import load
from host.studies.sweep import parse_vary, points
from host.studies.sweep_report import sweep_and_report


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "sweep",
        help="robustness: run a scenario over varied plant parameters and payloads on Dask",
        description="Run a scenario, with its gains or a gains file, over varied plant "
        "parameters (any PlantParams field) and payload (kg added to the whole profile): a "
        "Latin hypercube (--samples), plain random (--random) or a grid (--grid) of points, "
        "each a lock-step bench run on a Dask cluster. Prints each metric's distribution, the "
        "fraction of runs within +-2 mm after every step, and the worst case with the command "
        "that reproduces it; writes sweep.json and plots.",
        epilog="examples:\n"
        "  pneubench sweep --vary payload=5:15 --vary supply_pressure_pa=6.3e5:7.7e5\n"
        "  pneubench sweep --gains runs/tune-paper-tracking-pid/best-gains.json "
        "--vary payload=5:15 --samples 200\n"
        "  pneubench sweep --vary initial_p_a_pa=1e5:3e5 --grid 5 --workers 2",
        formatter_class=HelpFormatter,
    )
    add_scenario_options(p)
    p.add_argument(
        "--gains",
        type=Path,
        default=None,
        metavar="FILE",
        help="starting gains from a `gains save` / `tune` file instead of the scenario's [gains]",
    )
    p.add_argument(
        "--vary",
        action="append",
        default=[],
        metavar="NAME=LO:HI",
        help="a plant parameter (or 'payload', kg) and its range (repeatable)",
    )
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--samples",
        type=count(1, 1_000_000),
        default=None,
        metavar="N",
        help="points of a Latin hypercube",
    )
    g.add_argument(
        "--grid",
        type=count(1, 1000),
        default=None,
        metavar="N",
        help="a full grid of N values per parameter",
    )
    p.add_argument(
        "--random", action="store_true", help="plain random points instead of a Latin hypercube"
    )
    p.add_argument("--seed", type=SEED, default=1, metavar="K", help="seed of the points")
    add_study_output_options(p, "runs/sweep-SCENARIO-CONTROLLER", dask=True)
    p.set_defaults(func=_do_sweep)


def _do_sweep(args: argparse.Namespace) -> int:
    sc = load(args.scenario)
    if args.controller:
        sc = sc.replace(controller=args.controller)
    gains: dict[str, int] = {}
    if args.gains is not None:
        gains = load_gains(args.gains)
    axes = parse_vary(args.vary, sc)
    pts = points(axes, samples=args.samples, grid=args.grid, seed=args.seed, random=args.random)
    out = args.out or Path("runs") / f"sweep-{scenario_label(args.scenario, sc)}-{sc.controller}"

    report = sweep_and_report(
        sc,
        gains,
        axes,
        pts,
        out,
        workers=args.workers,
        scheduler=args.scheduler,
        quiet=args.quiet,
        bench_engine=args.engine,
        firmware=args.firmware,
        gains_file=args.gains,
        seed=args.seed,
    )
    return 130 if report["interrupted"] else 0
