"""``pneubench faults``: a scenario run with seeded faults beside the fault-free run."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.markup import escape
from rich.table import Table

from host.analysis.summary import verdict_lines
from host.base.errors import UsageError
from host.commands import (
    DURATION,
    SEED,
    HelpFormatter,
    add_firmware_option,
    add_scenario_options,
    check_firmware,
    scenario_label,
    verdict_status,
)
from host.interfaces.faultspec import KINDS, parse
from host.scenarios.scenario import load
from host.studies.faults.run import FaultsReport, run_faults


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "faults",
        help="run a scenario with seeded faults beside the fault-free run, and compare",
        description="Run the scenario twice on the in-process bench with the same seed, "
        "clean and with faults on the nodes' bus connections, and report what was "
        "injected, detected and refused (by reason), SAFE entries and the time to SAFE, "
        "and the tracking-error cost; writes faults.json and faults.png to --out. "
        f"Faults: {', '.join(KINDS)} (host/interfaces/faultspec.py, docs/faults.md).",
        formatter_class=HelpFormatter,
    )
    add_scenario_options(p)
    add_firmware_option(p)
    p.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="NAME[:K=V,...]",
        help="a fault, e.g. drop:p=0.1,ids=0x100 or silent:at=100,for=0.05 (repeatable; "
        "added to the scenario's [[fault]] tables)",
    )
    p.add_argument("--seed", type=SEED, default=None, help="seed (default: the scenario's, 0)")
    p.add_argument("--duration", type=DURATION, default=None, metavar="S", help="override")
    p.add_argument("--out", type=Path, default=None, metavar="DIR", help="output directory")
    p.add_argument(
        "--clock", choices=("lockstep", "realtime"), default="lockstep", help="the bench's clock"
    )
    p.add_argument("--no-plots", action="store_true", help="skip faults.png")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("--quiet", action="store_true", help="print nothing (faults.json is written)")
    p.set_defaults(func=_do_faults)


def _do_faults(args: argparse.Namespace) -> int:
    scenario = load(args.scenario, duration_s=args.duration)
    if args.controller:
        scenario = scenario.replace(controller=args.controller)
    faults = tuple(scenario.faults) + tuple(parse(text) for text in args.fault)
    if not faults:
        raise UsageError("no fault given: --fault NAME[:key=value,...] or a [[fault]] table")
    check_firmware(args.firmware)
    seed = scenario.seed if args.seed is None else args.seed
    out = (
        args.out
        or Path("runs") / f"faults-{scenario_label(args.scenario, scenario)}-{faults[0].name}"
    )
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} exists and is not a directory")
    report = run_faults(
        scenario,
        faults,
        seed=seed,
        out_dir=out,
        clock=args.clock,
        plots=not args.no_plots,
        firmware=args.firmware,
    )
    if args.json:
        json.dump(report, sys.stdout, indent=2)
        print()
    elif not args.quiet:
        print_report(report)
        print(f"report {out / 'faults.json'}", file=sys.stderr)
    return verdict_status(report, say=args.quiet or args.json)


def print_report(r: FaultsReport) -> None:
    console = Console()
    for style, text in verdict_lines(r):
        console.print(f"[{style}]{escape(text)}[/{style}]" if style else escape(text))
    table = Table(
        title=f"{r['scenario']}: {r['controller']}, {r['firmware']} firmware, seed {r['seed']}"
    )
    table.add_column("fault")
    table.add_column("windows", justify="right")
    table.add_column("injected")
    for name, entry in r["injected"].items():
        what = ", ".join(f"{k} {v}" for k, v in entry["injected"].items()) or "nothing"
        table.add_row(f"{name}", str(entry["windows"]), what)
    console.print(table)
    det = Table(title="detected (beyond the fault-free run)")
    det.add_column("node")
    det.add_column("refused by reason / dropped by kind / counters")
    for node, d in r["detected"].items():
        det.add_row(node, _detected(d))
    console.print(det)
    s, tr = r["safe"], r["tracking"]
    tts = s["time_to_safe_s"]
    console.print(
        f"SAFE entries {s['entries']} (fault-free {s['clean_entries']}); time from the "
        f"faults' onset to SAFE max {_ms(tts['max'])} median {_ms(tts['median'])}; "
        f"recoveries {s['recoveries']}; final state {s['final_state']}"
    )
    settled = tr["settled_max_abs_error_m"]
    console.print(
        f"ISE {tr['clean']['ise_m2s']:.3g} -> {tr['faulted']['ise_m2s']:.3g} m^2 s; largest "
        f"settled error {_mm(settled['clean'])} -> {_mm(settled['faulted'])}; largest "
        f"position difference {_mm(tr['max_position_difference_m'])}"
    )


def _detected(d: dict[str, Any]) -> str:
    """``rejected: counter 1; timeouts 1``: counts by reason, in words (no Python dicts)."""
    parts = []
    for key, value in d.items():
        if isinstance(value, dict):
            inner = ", ".join(f"{reason} {n}" for reason, n in sorted(value.items()) if n)
            if inner:
                parts.append(f"{key}: {inner}")
        elif value:
            parts.append(f"{key.replace('_', ' ')} {value}")
    return "; ".join(parts) or "nothing"


def _ms(x: float | None) -> str:
    return "-" if x is None else f"{x * 1e3:.0f} ms"


def _mm(x: float | None) -> str:
    return "-" if x is None else f"{x * 1e3:.2f} mm"
