"""``pneubench plant ...``: the plant on its own (``characterize``: the paper's Figs. 6-9)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "plant",
        help="the pneumatic actuator model on its own",
        description="Work with the nonlinear pneumatic actuator model alone.",
    )
    sub = p.add_subparsers(title="plant commands", dest="plant_command", metavar="PLANT_COMMAND")
    sub.required = True
    c = sub.add_parser(
        "characterize",
        help="reproduce the paper's Figs. 6-9 (valve area, mass flow, step, frequency response)",
        description="Write fig6..fig9 PNGs and characterization.json into --out.",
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
            raise ValueError(f"--set expects NAME=VALUE, got {item!r}")
        value = value.strip()
        try:
            out[name] = float(value)
        except ValueError:
            out[name] = value
    return out


def _do_characterize(args: argparse.Namespace) -> int:
    from sim_bridge.characterize import characterize, write_plots
    from sim_bridge.params import PlantParams

    params = PlantParams.from_mapping(parse_overrides(args.overrides))
    out_dir: Path = args.out
    if out_dir.exists() and not out_dir.is_dir():
        raise NotADirectoryError(f"--out {out_dir} exists and is not a directory")
    out_dir.mkdir(parents=True, exist_ok=True)
    if args.quiet:
        result = characterize(params, quick=args.quick)
    else:
        from rich.progress import Progress

        with Progress(transient=True) as bar:
            tasks: dict[str, int] = {}

            def progress(name: str, fraction: float) -> None:
                if name not in tasks:
                    tasks[name] = bar.add_task(name, total=1.0)
                bar.update(tasks[name], completed=fraction)

            result = characterize(params, quick=args.quick, progress=progress)
    paths = write_plots(result, out_dir)
    json_path = out_dir / "characterization.json"
    json_path.write_text(json.dumps(result, indent=1) + "\n")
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
