"""``pneubench identify``: the plant's frequency response through the firmware over CAN."""

from __future__ import annotations

import argparse
from pathlib import Path

from dbc.enums import CONTROLLER_NAMES
from host.analysis.identify_types import IdentifyReport
from host.base.errors import UsageError
from host.base.options import add_options, from_options
from host.commands import HelpFormatter, Number, Numbers, add_study_output_options
from host.commands.plant import parse_overrides
from host.design.experiment import DEFAULT_GAINS, Experiment, Setup
from host.studies.identify import identify


def _floats(text: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected numbers separated by commas, got {text!r}"
        ) from None


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    d = Experiment()
    p = subparsers.add_parser(
        "identify",
        help="closed-loop identification over CAN: Bode plot, fitted models, identify.json",
        description="Hold the rod with a low-gain loop in the firmware, send an excitation "
        "(EXCITATION frames) that the firmware adds to its command, and estimate the plant's "
        "frequency response (valve voltage to position) from the trace alone: the indirect "
        "closed-loop estimate and H1 with coherence, fits of low-order models, the paper's "
        "eq. 53 and the plant's own sine response beside them. One bench run per amplitude. "
        "Writes identify.json, identify.png and each run's trace to --out; exits 1 if a run "
        "was not clean (SAFE, a stop touched, the excitation not applied).",
        formatter_class=HelpFormatter,
    )
    _add_excitation_options(p, d)
    _add_loop_and_plant_options(p)
    add_study_output_options(p, Path("runs/identify"))
    p.set_defaults(func=_do_identify)


def _add_excitation_options(p: argparse.ArgumentParser, d: Experiment) -> None:
    """The excitation: its signal, amplitudes, band, period, and the position it holds."""
    add_options(p, Experiment, "kind")
    p.add_argument(
        "--amplitudes",
        type=Numbers(Number(0.0, 12.0, lo_open=True, unit="V")),
        default=[1.0, 3.0],
        metavar="V,...",
        help="peak excitation voltages, one run each",
    )
    p.add_argument(
        "--band",
        type=Numbers(Number(0.0, 1e6, lo_open=True, unit="Hz"), 2),
        default=[d.f_lo_hz, d.f_hi_hz],
        metavar="LO,HI",
        help="excited band in Hz",
    )
    add_options(p, Experiment, "period_s", "periods", "position_m")


def _add_loop_and_plant_options(p: argparse.ArgumentParser) -> None:
    """The loop that holds the rod, the plant under it, and the estimate's noise and bins."""
    add_options(p, Setup, "controller")
    p.add_argument(
        "--gains",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="holding-loop parameter in physical units (repeatable), over the "
        "default pid_kp=20, pid_ki=0, pid_kd=0",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        dest="overrides",
        help="override a plant parameter (repeatable)",
    )
    p.add_argument(
        "--linear-plant",
        type=Number(0.0, 1e6, lo_open=True),
        nargs=2,
        default=None,
        metavar=("K", "TAU"),
        help="a known linear test plant K/(s(TAU s+1)) instead of the bench's",
    )
    add_options(p, Setup, "noise_rms_m", "coherence_min")


def _do_identify(args: argparse.Namespace) -> int:
    if args.controller not in CONTROLLER_NAMES:
        raise UsageError(
            f"--controller: unknown {args.controller!r} (known: {', '.join(CONTROLLER_NAMES)})"
        )
    if len(args.band) != 2:
        raise UsageError(f"--band takes LO,HI in Hz, got {args.band}")
    gains: dict = dict(DEFAULT_GAINS) if args.controller == "pid" else {}
    gains.update(parse_overrides(args.gains))
    out: Path = args.out
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} exists and is not a directory")
    experiments = [
        from_options(Experiment, args, amplitude_v=a, f_lo_hz=args.band[0], f_hi_hz=args.band[1])
        for a in args.amplitudes
    ]
    setup = from_options(
        Setup,
        args,
        gains=gains,
        plant=parse_overrides(args.overrides),
        linear_plant=tuple(args.linear_plant) if args.linear_plant else None,
    )
    if args.quiet:
        result = identify(experiments, setup, out, engine=args.engine, firmware=args.firmware)
    else:
        from rich.progress import Progress

        with Progress(transient=True) as bar:
            task = bar.add_task("identify", total=1.0)

            def progress(what: str, fraction: float) -> None:
                bar.update(task, description=what, completed=fraction)

            result = identify(
                experiments, setup, out, progress, engine=args.engine, firmware=args.firmware
            )
        _print(result, out)
    return 0 if all(r["valid"] for r in result["amplitudes"]) else 1


def _print(result: IdentifyReport, out: Path) -> None:
    for run in result["amplitudes"]:
        est = run["estimate"]
        good, n = sum(est["good"]), len(est["good"])
        state = "clean" if run["valid"] else "NOT VALID: " + "; ".join(run["problems"])
        print(
            f"{run['amplitude_v']:g} V: {state}; {good}/{n} bins with coherence >= "
            f"{result['coherence_min']:g}; position {run['position_range_m'][0] * 1e3:.1f}-"
            f"{run['position_range_m'][1] * 1e3:.1f} mm; mean chamber pressure "
            f"{run['mean_chamber_pressure_pa'] / 1e5:.2f} bar"
        )
        for name, f in run["fits"].items():
            if f is None:
                print(f"  {name}: too few good bins to fit")
                continue
            params = ", ".join(
                f"{k} = {v:.4g}"
                for k, v in f.items()
                if k not in ("form", "num", "den", "bins", "at_bound", "converged")
                and not k.startswith(("rms_", "fit_"))
            )
            print(
                f"  {name} {f['form']}: {params}; fit {f['fit_pct']:.1f} %, "
                f"{f['rms_mag_error_db']:.2f} dB / {f['rms_phase_error_deg']:.1f} deg RMS"
            )
        pm = run["paper_model_misfit"]
        if pm:
            print(
                f"  paper eq. 53 against the estimate: {pm['rms_mag_error_db']:.1f} dB / "
                f"{pm['rms_phase_error_deg']:.0f} deg RMS"
            )
        b = run["plant_response"]
        if b:
            verdict = "within" if b["within_3db_with_coherence_0_9"] else "NOT within"
            print(
                f"  plant's own sine response: {verdict} 3 dB with coherence > 0.9 "
                f"(largest difference {b['max_abs_difference_db']:.2f} dB, lowest coherence "
                f"{b['min_coherence']:.3f}, {b['band_points_coherent']} band points coherent)"
            )
        t = run["truth"]
        if t:
            verdict = "within" if t["within_5pct"] else "NOT within"
            print(
                f"  known plant: gain {t['gain_error_pct']:+.2f} %, "
                f"tau {t['tau_error_pct']:+.2f} % ({verdict} 5 %)"
            )
        ilc = run["margins"]["ilc"].get("fit")
        if ilc:
            print(
                f"  eq. 58 ILC on the integrator_lag fit: gain margin "
                f"{_opt(ilc['gain_margin_db'], '.1f')} dB, phase margin "
                f"{_opt(ilc['phase_margin_deg'], '.0f')} deg"
            )
    print(f"wrote {out / 'identify.json'}  {result['plot']}")


def _opt(x: float | None, spec: str) -> str:
    return "-" if x is None else format(x, spec)
