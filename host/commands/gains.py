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

from firmware_model.params import PARAM_BY_NAME, PARAMS, Params
from host import gains
from host.base.errors import UsageError
from host.commands import TIMEOUT, HelpFormatter
from host.gains.rules import accepted_range, advisories, learning_warning
from host.gains.units import format_physical, short_name
from host.interfaces.busopts import add_bus_options, bus_kwargs, open_bus

BUS = "-i remote -c ws://127.0.0.1:54701/"
"""The bus of the examples: a bench's bus server (`pneubench bus-server`)."""


def parameter_table() -> str:
    """Every calibration parameter: its name, unit, the range the firmware's commit accepts
    (at the other defaults), the default, and why a range is narrower than the table's."""

    rows, notes = [], []
    for p in PARAMS:
        lo, hi, why = accepted_range(p)
        mark = ""
        if why:
            notes.append(why)
            mark = " " + "*" * len(notes)
        rows.append(
            (
                short_name(p),
                p.unit,
                f"{'> 0' if lo == 1 and p.min_raw == 0 else format_physical(p, lo)} .. "
                f"{format_physical(p, hi)}{mark}",
                format_physical(p, p.default_raw),
            )
        )
    head = ("name", "unit", "accepted", "default")
    w = [max(len(r[i]) for r in [head, *rows]) for i in range(4)]
    lines = [f"  {head[0]:<{w[0]}}  {head[1]:<{w[1]}}  {head[2]:<{w[2]}}  {head[3]}"]
    lines += [f"  {a:<{w[0]}}  {b:<{w[1]}}  {c:<{w[2]}}  {d}" for a, b, c, d in rows]
    lines += [f"  {'*' * (i + 1)} {why}" for i, why in enumerate(notes)]
    return "\n".join(lines)


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "gains",
        help="read or change the firmware's calibration over XCP",
        description="Read, change, save and load calibration parameters of a running "
        "firmware through XCP on CAN (pyxcp). Every change is written to the working page, "
        "committed (the firmware validates the whole set at once), waited for and read back.",
        epilog=f"examples:\n  pneubench gains get {BUS}\n  pneubench gains set ilc_m0=50 "
        f"ilc_m1=50 {BUS}\n  pneubench gains save gains.json {BUS}",
        formatter_class=HelpFormatter,
    )
    sub = p.add_subparsers(dest="gains_command", metavar="ACTION")
    sub.required = True
    _add_get(sub)
    _add_set(sub)
    _add_save(sub)
    _add_load(sub)
    p.set_defaults(func=_do_gains)


def _action(
    sub: argparse._SubParsersAction,
    name: str,
    help: str,
    description: str,
    example: str,
    table: bool = False,
) -> argparse.ArgumentParser:
    """The parser of ``gains NAME``, its example (and with ``table`` the parameters) below."""
    epilog = f"example:\n  pneubench gains {name} {example}"
    if table:
        epilog = f"parameters (physical values, in their unit):\n{parameter_table()}\n\n{epilog}"
    parser: argparse.ArgumentParser = sub.add_parser(
        name,
        help=help,
        description=description,
        epilog=epilog,
        formatter_class=HelpFormatter,
    )
    return parser


def _add_xcp_options(q: argparse.ArgumentParser) -> None:
    """What every action takes: the XCP timeout and the bus."""
    q.add_argument(
        "--timeout",
        type=TIMEOUT,
        default=0.5,
        metavar="S",
        help="XCP response timeout per command [s]",
    )
    add_bus_options(q)


def _add_commit_options(q: argparse.ArgumentParser) -> None:
    """What a change takes (``set``, ``load``): --store and the wait for its tick."""
    q.add_argument(
        "--store",
        action="store_true",
        help="also write the new set to NVM, and check that it was written",
    )
    q.add_argument(
        "--apply-timeout",
        type=TIMEOUT,
        default=1.0,
        metavar="S",
        help="longest wait for the firmware tick that applies the commit",
    )


def _add_get(sub: argparse._SubParsersAction) -> None:
    g = _action(
        sub,
        "get",
        "print the active parameter set",
        "Print the set the firmware runs on (its active page), physical and raw.",
        BUS,
    )
    g.add_argument("--json", action="store_true", help="print JSON instead of a table")
    _add_xcp_options(g)


def _add_set(sub: argparse._SubParsersAction) -> None:
    s = _action(
        sub,
        "set",
        "write, commit and verify parameters",
        "Change parameters of the running firmware: write them, commit the whole set "
        "(refused sets change nothing and say why), wait for the tick that applies it, "
        "read the active set back. --store then writes it to the firmware's NVM and "
        "checks that it did.",
        f"ilc_m0=50 ilc_m1=50 --store {BUS}",
        table=True,
    )
    s.add_argument(
        "assignments",
        nargs="+",
        metavar="NAME=VALUE",
        help="physical value in the table's unit (raw integer with --raw)",
    )
    s.add_argument("--raw", action="store_true", help="VALUEs are raw integers")
    _add_commit_options(s)
    _add_xcp_options(s)


def _add_save(sub: argparse._SubParsersAction) -> None:
    v = _action(
        sub,
        "save",
        "save the active set to a JSON file",
        "Read the active set and write it to FILE (raw values authoritative, physical "
        "values and units beside them).",
        f"gains.json {BUS}",
    )
    v.add_argument("file", metavar="FILE")
    _add_xcp_options(v)


def _add_load(sub: argparse._SubParsersAction) -> None:
    ld = _action(
        sub,
        "load",
        "push a set saved by 'gains save'",
        "Push every parameter of a saved set, as `gains set` does.",
        f"gains.json --store {BUS}",
    )
    ld.add_argument("file", metavar="FILE")
    _add_commit_options(ld)
    _add_xcp_options(ld)


def value_table(values: Params) -> str:
    """The set as ``gains get`` prints it: one name per parameter (the one ``set``, ``tune``
    and the scenario's [gains] take), the value at its resolution, its unit, the raw value;
    columns aligned, numbers right-aligned on their decimal point."""
    rows = [
        (
            short_name(p),
            format_physical(p, getattr(values, p.name)),
            p.unit,
            str(getattr(values, p.name)),
        )
        for p in PARAMS
    ]
    head = ("name", "value", "unit", "raw")
    whole = [r[1].split(".")[0] for r in rows]
    frac = [r[1].partition(".")[2] for r in rows]
    wi, wf = max(len(x) for x in whole), max(len(x) for x in frac)
    values_col = [
        f"{a:>{wi}}{'.' if b else ' '}{b:<{wf}}" for a, b in zip(whole, frac, strict=True)
    ]
    wn = max(len(head[0]), *(len(r[0]) for r in rows))
    wv = max(len(head[1]), *(len(v) for v in values_col))
    wu = max(len(head[2]), *(len(r[2]) for r in rows))
    lines = [f"{head[0]:<{wn}}  {head[1]:>{wv}}  {head[2]:<{wu}}  {head[3]:>12}"]
    for r, v in zip(rows, values_col, strict=True):
        lines.append(f"{r[0]:<{wn}}  {v:>{wv}}  {r[2]:<{wu}}  {r[3]:>12}")
    return "\n".join(lines)


def _do_gains(args: argparse.Namespace) -> int:
    if args.timeout <= 0:
        raise UsageError("--timeout must be > 0")
    # Parse and check everything the user typed before touching the bus.
    changes: dict[str, int] | None = None
    if args.gains_command == "set":
        changes = gains.parse_assignments(args.assignments, raw=args.raw)
    elif args.gains_command == "load":
        changes = gains.load(args.file)
    if changes is not None:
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
                print(value_table(values))
            return 0
        if args.gains_command == "save":
            values = gains.read_active(bus, timeout=args.timeout)
            gains.save(args.file, values)
            print(f"saved {len(values.as_dict())} parameters to {args.file}")
            return 0
        assert changes is not None
        result = gains.push(bus, changes, timeout=args.timeout, apply_timeout=args.apply_timeout)
        _print_changes(changes, result)

        warning = learning_warning(result.after)
        if warning is not None:
            print(f"warning: {warning}", file=sys.stderr)
        if args.store:
            with gains.GainsClient(bus, timeout=args.timeout) as client:
                st = client.store(timeout=args.apply_timeout)
            print(f"stored to NVM (the firmware reports its image written, store {st.stores})")
    finally:
        bus.shutdown()
    return 0


def _print_changes(changes: dict[str, int], result: Any) -> None:
    if result.note:
        print(f"note: an error came on the way ({result.note}); the set was read back")
    changed = [n for n in changes if getattr(result.before, n) != getattr(result.after, n)]
    if not changed:
        print("no change: the active set already had these values (verified)")
    for name in changed:
        p = PARAM_BY_NAME[name]
        old = gains.format_physical(p, getattr(result.before, name))
        new = gains.format_physical(p, getattr(result.after, name))
        print(f"{short_name(p)}: {old} -> {new} {p.unit} (verified)", flush=True)
