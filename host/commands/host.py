"""``pneubench host``: the host's setpoint sender as its own process on a CAN bus."""

from __future__ import annotations

import argparse

from host.commands import HelpFormatter, add_scenario_options
from host.interfaces.busopts import bus_kwargs
from host.nodes.cli import add_node_options, clock_of, end_of, epoch_of, node_filters, run_node
from host.nodes.host import GAINS_CHECK_LEAD_S, SETPOINT_PHASE_S, HostProgram
from host.scenarios.scenario import load


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "host",
        help="send a scenario's setpoints on a CAN bus (the host node)",
        description="Send a scenario's SETPOINT frames at 100 Hz on the wall clock from "
        "--epoch on, watch CONTROLLER_STATUS (re-arming the firmware after SAFE), push "
        "scheduled gain changes over XCP, and stop at the scenario's end. Record the bus "
        "with `pneubench log` beside it.",
        epilog=(
            "example:\n"
            "  pneubench host --scenario paper-disturbance -i remote -c ws://127.0.0.1:54701/"
        ),
        formatter_class=HelpFormatter,
    )
    add_scenario_options(p)
    p.add_argument(
        "--no-rearm", action="store_true", help="leave the firmware in SAFE (do not toggle Enable)"
    )
    p.add_argument(
        "--no-gains-check",
        action="store_true",
        help="do not read the firmware's active set over XCP before the start (by default the "
        "host warns when it is not the scenario's starting set: its [gains] over the table's "
        "defaults); for a firmware booted from an NVM image on purpose",
    )

    add_node_options(p, phase_ms=None)
    p.set_defaults(func=_do_host)


def _do_host(args: argparse.Namespace) -> int:
    sc = load(args.scenario, duration_s=None)
    if args.controller:
        sc = sc.replace(controller=args.controller)
    epoch, end = epoch_of(args), end_of(args)
    if args.epoch is None and not args.no_gains_check:
        epoch += GAINS_CHECK_LEAD_S  # time to read the firmware's gains before tick 0

    def make(bus, stop, stats):  # type: ignore[no-untyped-def]
        return HostProgram(
            bus,
            sc,
            clock_of(args, SETPOINT_PHASE_S),
            epoch=epoch,
            bus_kwargs=bus_kwargs(args, default={}),
            rearm=not args.no_rearm,
            check_gains=not args.no_gains_check,
            stop=stop,
            stats=stats,
            end_t=end,
        )

    return run_node(args, make, bus_extra=node_filters(args, "host"))
