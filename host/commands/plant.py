"""``pneubench plant``: the plant node as its own process; ``plant characterize``: Figs. 6-9."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from host.base.errors import UsageError
from host.base.jsonfile import write_json
from host.base.outdir import claim
from host.commands import HelpFormatter
from host.nodes.cli import add_node_options, clock_of, end_of, epoch_of, node_filters, run_node
from host.nodes.plant import PlantProgram
from host.scenarios.scenario import load, plant_params, scenario_hash
from sim_bridge.characterize import characterize, write_plots
from sim_bridge.node import BridgeNode
from sim_bridge.plant import Plant


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "plant",
        help="run the plant node on a CAN bus (or: plant characterize)",
        description="Without a plant command: run the simulated actuator as a CAN node on "
        "any python-can bus, 100 Hz on the wall clock (VALVE_COMMAND in, PLANT_FEEDBACK "
        "out), until SIGINT/SIGTERM or --duration. Prints 'ready' once on the bus and its "
        "figures as JSON at the end.",
        epilog=(
            "examples:\n"
            "  pneubench plant --scenario paper-tracking -i remote -c ws://127.0.0.1:54701/\n"
            "  pneubench plant characterize --out runs/characterize"
        ),
        formatter_class=HelpFormatter,
    )
    p.add_argument(
        "--scenario",
        default="paper-tracking",
        metavar="NAME|FILE",
        help="scenario whose [plant] parameters and payload schedule to use",
    )
    p.add_argument(
        "--set", action="append", default=[], metavar="NAME=VALUE", dest="node_overrides",
        help="override a plant parameter (repeatable), after the scenario's [plant]",
    )  # fmt: skip

    add_node_options(p, phase_ms=0.0, step=True)
    p.set_defaults(func=_do_plant_node)
    sub = p.add_subparsers(title="plant commands", dest="plant_command", metavar="PLANT_COMMAND")
    sub.required = False
    c = sub.add_parser(
        "characterize",
        help="reproduce the paper's Figs. 6-9 (valve area, mass flow, step, frequency response)",
        description="Write fig6..fig9 PNGs and characterization.json into --out.",
        epilog=(
            "example:\n"
            "  pneubench plant characterize --out runs/characterize --set orientation=horizontal"
        ),
        formatter_class=HelpFormatter,
    )
    c.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory")
    c.add_argument(
        "--set", action="append", default=[], metavar="NAME=VALUE", dest="overrides",
        help="override a plant parameter (repeatable), e.g. --set orientation=horizontal",
    )  # fmt: skip
    c.add_argument("--quick", action="store_true",
                   help="fewer sine frequencies and cycles for Fig. 9 (a few seconds)")  # fmt: skip
    c.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    c.set_defaults(func=_do_characterize)


def parse_overrides(items: list[str]) -> dict[str, float | str]:
    """``["a=1", "orientation=horizontal"]`` -> ``{"a": 1.0, "orientation": "horizontal"}``."""
    out: dict[str, float | str] = {}
    for item in items:
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise UsageError(f"--set expects NAME=VALUE, got {item!r}")
        value = value.strip()
        try:
            out[name] = float(value)
        except ValueError:
            out[name] = value
    return out


def _do_plant_node(args: argparse.Namespace) -> int:
    sc = load(args.scenario)
    plant = {**dict(sc.plant), **parse_overrides(args.node_overrides)}
    params = plant_params(plant)
    own = sc.replace(plant=plant)  # --set changes the experiment: its hash says so
    epoch, end = epoch_of(args), end_of(args)

    def warn(line: str) -> None:
        print(f"warning: {line}", file=sys.stderr, flush=True)

    def make(bus, stop, stats):  # type: ignore[no-untyped-def]
        bridge = BridgeNode(
            bus,
            Plant(params),
            payload_kg=sc.payload_at,
            scenario_hash=scenario_hash(own),
            on_mismatch=warn,
        )
        return PlantProgram(
            bus, bridge, clock_of(args), epoch=epoch, stop=stop, stats=stats, end_t=end
        )

    return run_node(args, make, bus_extra=node_filters(args, "plant"))


def _do_characterize(args: argparse.Namespace) -> int:
    params = plant_params(parse_overrides(args.overrides))
    out_dir: Path = args.out
    if out_dir.exists() and not out_dir.is_dir():
        raise UsageError(f"--out {out_dir} exists and is not a directory")
    out_dir.mkdir(parents=True, exist_ok=True)
    if args.quiet:
        result = characterize(params, quick=args.quick)
    else:
        from rich.progress import Progress, TaskID

        with Progress(transient=True) as bar:
            tasks: dict[str, TaskID] = {}

            def progress(name: str, fraction: float) -> None:
                if name not in tasks:
                    tasks[name] = bar.add_task(name, total=1.0)
                bar.update(tasks[name], completed=fraction)

            result = characterize(params, quick=args.quick, progress=progress)
    with claim(out_dir):  # the plots and the JSON of one characterisation, never two
        paths = write_plots(result, out_dir)
        json_path = out_dir / "characterization.json"
        write_json(json_path, result, indent=1)
    if not args.quiet:
        f8 = result["fig8_step_response"]["segments"]
        f9 = result["fig9_frequency_response"]
        print(f"dead band: +-{result['fig6_valve_area']['dead_band_v']:.3f} V")
        for s in f8:
            reach = s["time_to_90pct_stroke_s"]
            extra = (
                f"90% of stroke in {reach:.2f} s" if reach is not None
                else f"drift {s['max_drift_m'] * 1e6:.2f} um" if s["max_drift_m"] is not None
                else "did not reach 90% of stroke"
            )  # fmt: skip
            print(f"fig8 {s['voltage_v']:+5.1f} V for {s['duration_s']:.0f} s: {extra}")
        slope = f9["low_frequency_slope_db_per_decade"]
        if slope is not None:
            print(f"fig9 low-frequency slope: {slope:.1f} dB/decade")
        for pth in [*paths, json_path]:
            print(f"wrote {pth}")
    return 0
