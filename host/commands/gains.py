"""``pneubench gains``: read, change, save and load the firmware's calibration over XCP.

``gains get`` prints the active set; ``gains set NAME=VALUE ...`` writes,
commits and verifies (values physical, in the table's unit, unless
``--raw``; NAME is the table name or its short form without the
``_q16`` / ``_mv`` / ``_um`` suffix); ``gains save FILE`` writes the
active set as JSON; ``gains load FILE`` pushes a saved set.  The bus is
python-can's (``-i/-c/-b/--bus-kwargs`` or python-can's configuration
when none are given).  A running firmware applies a commit at its next
tick; the command waits for it (``--apply-timeout``) and reads the
active set back.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from host.busopts import add_bus_options, bus_kwargs, open_bus


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "gains",
        help="read or change the firmware's calibration over XCP",
        description="Read, change, save and load calibration parameters of a running "
        "firmware through XCP on CAN (pyxcp).",
    )
    sub = p.add_subparsers(dest="gains_command", metavar="ACTION")
    sub.required = True

    def common(q: argparse.ArgumentParser) -> None:
        q.add_argument(
            "--timeout",
            type=float,
            default=0.5,
            metavar="S",
            help="XCP response timeout per command (default 0.5 s)",
        )
        add_bus_options(q)

    g = sub.add_parser("get", help="print the active parameter set")
    g.add_argument("--json", action="store_true", help="print JSON instead of a table")
    common(g)

    s = sub.add_parser("set", help="write, commit and verify parameters")
    s.add_argument(
        "assignments",
        nargs="+",
        metavar="NAME=VALUE",
        help="physical value in the table's unit (raw integer with --raw)",
    )
    s.add_argument("--raw", action="store_true", help="VALUEs are raw integers")
    s.add_argument("--store", action="store_true", help="also write the new set to NVM")
    s.add_argument(
        "--apply-timeout",
        type=float,
        default=1.0,
        metavar="S",
        help="longest wait for the firmware tick that applies the commit",
    )
    common(s)

    v = sub.add_parser("save", help="save the active set to a JSON file")
    v.add_argument("file", metavar="FILE")
    common(v)

    ld = sub.add_parser("load", help="push a set saved by 'gains save'")
    ld.add_argument("file", metavar="FILE")
    ld.add_argument("--store", action="store_true", help="also write the new set to NVM")
    ld.add_argument(
        "--apply-timeout",
        type=float,
        default=1.0,
        metavar="S",
        help="longest wait for the firmware tick that applies the commit",
    )
    common(ld)

    p.set_defaults(func=_do_gains)


def _print_table(values: Any) -> None:
    from firmware_model.params import PARAMS
    from host.gains import format_physical

    width = max(len(p.name) for p in PARAMS)
    for p in PARAMS:
        raw = getattr(values, p.name)
        print(f"{p.name:<{width}}  {format_physical(p, raw):>14} {p.unit:<9} raw {raw}")


def _do_gains(args: argparse.Namespace) -> int:
    from host import gains

    if args.timeout <= 0:
        raise ValueError("--timeout must be > 0")
    # Parse and check everything the user typed before touching the bus.
    changes: dict[str, int] | None = None
    if args.gains_command == "set":
        changes = gains.parse_assignments(args.assignments, raw=args.raw)
    elif args.gains_command == "load":
        changes = gains.load(args.file)
    if changes is not None:
        from host.gains.rules import advisories

        for line in advisories(changes):
            print(f"warning: {line}", file=sys.stderr)

    bus = open_bus(bus_kwargs(args))
    try:
        if args.gains_command == "get":
            values = gains.read_active(bus, timeout=args.timeout)
            if args.json:
                json.dump(gains.to_json(values), sys.stdout, indent=2)
                print()
            else:
                _print_table(values)
            return 0
        if args.gains_command == "save":
            values = gains.read_active(bus, timeout=args.timeout)
            gains.save(args.file, values)
            print(f"saved {len(values.as_dict())} parameters to {args.file}")
            return 0
        assert changes is not None
        result = gains.push(
            bus, changes, timeout=args.timeout, apply_timeout=args.apply_timeout, store=args.store
        )
    finally:
        bus.shutdown()

    from firmware_model.params import PARAM_BY_NAME

    if result.note:
        print(f"note: an error came on the way ({result.note}); the set was read back")
    changed = [n for n in changes if getattr(result.before, n) != getattr(result.after, n)]
    if not changed:
        print("no change: the active set already had these values (verified)")
    for name in changed:
        p = PARAM_BY_NAME[name]
        old = gains.format_physical(p, getattr(result.before, name))
        new = gains.format_physical(p, getattr(result.after, name))
        print(f"{name}: {old} -> {new} {p.unit} (verified)")
    if args.store:
        print("stored to NVM")
    return 0
