"""``pneubench design``: the ILC of eq. 58 designed on a model (eqs. 55-57, Fig. 10)."""

from __future__ import annotations

import argparse
from pathlib import Path

from host.analysis.figures import plot_sigma
from host.base.errors import UsageError
from host.base.jsonfile import write_json
from host.commands import GAIN_V_M, HelpFormatter, Number, count
from host.design import ilc as design
from host.gains.rules import firmware_verdict


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "design",
        help="lifted plant, rho and sigma of eqs. 55-57 for ILC gains, the gains that pass",
        description="Design check of the ILC of eq. 58 on the paper's eq. 53 or on a model "
        "fitted by `pneubench identify`: the lifted plant (eq. 55), rho and sigma (eq. 57) "
        "for the given gains, the gains that satisfy eq. 52 within the saturation bound, "
        "sigma against m1 (Fig. 10, sigma.png) and what the firmware's commit check says. "
        "Writes design.json and sigma.png to --out.",
        formatter_class=HelpFormatter,
    )
    p.add_argument(
        "--from",
        dest="source",
        type=Path,
        default=None,
        metavar="IDENTIFY_JSON",
        help="a model fitted by `pneubench identify` (default: eq. 53)",
    )
    p.add_argument(
        "--fit",
        default="integrator_lag",
        metavar="NAME",
        help="which fitted model of --from",
    )
    p.add_argument(
        "--amplitude",
        type=Number(0.0, 12.0, lo_open=True, unit="V"),
        default=None,
        metavar="V",
        help="which amplitude's fit of --from (default the first)",
    )
    p.add_argument("--m0", type=GAIN_V_M, default=60.0, help="ILC gain m0 [V/m]")
    p.add_argument("--m1", type=GAIN_V_M, default=60.0, help="ILC gain m1 [V/m]")
    p.add_argument("--alpha", type=Number(0.0, 1.0), default=0.25, help="forgetting factor")
    p.add_argument(
        "--u-max",
        type=Number(0.0, 12.0, lo_open=True, unit="V"),
        default=12.0,
        metavar="V",
        help="valve saturation [V]",
    )
    p.add_argument("--n", type=count(1, 200), default=4, help="size of the lifted plant shown")
    p.add_argument(
        "--out",
        type=Path,
        default=Path("runs/design"),
        metavar="DIR",
        help="output directory",
    )
    p.add_argument("--quiet", action="store_true", help="print nothing")
    p.set_defaults(func=_do_design)


def _do_design(args: argparse.Namespace) -> int:
    import math

    for name in ("m0", "m1", "alpha", "u_max"):
        if not math.isfinite(getattr(args, name)):
            raise UsageError(f"--{name.replace('_', '-')} must be a finite number")
    if not 2 <= args.n <= 50:
        raise UsageError(f"--n must be in [2, 50], got {args.n}")
    if args.u_max <= 0:
        raise UsageError(f"--u-max must be > 0 V, got {args.u_max:g}")
    out: Path = args.out
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} exists and is not a directory")
    n_markov = max(args.n, 8)
    model = (
        design.eq53_model(n_markov)
        if args.source is None
        else design.load_identified(str(args.source), args.fit, args.amplitude, n=n_markov)
    )
    verdict = (
        firmware_verdict(args.m0, args.m1, args.alpha, args.u_max)
        if 0.0 <= args.alpha < 1.0
        else None
    )
    result = design.design(
        model,
        m0=args.m0,
        m1=args.m1,
        alpha=args.alpha,
        u_max_v=args.u_max,
        n=args.n,
        firmware=verdict,
    )
    write_json(out / "design.json", result)
    plot = plot_sigma(result, out)
    if not args.quiet:
        _print(result)
        print(f"wrote {out / 'design.json'}  {plot}")
    return 1 if result["warnings"] else 0


def _print(r: dict) -> None:
    """The design in the paper's terms: eq. 55's matrix, eq. 57's numbers, the ranges."""
    import numpy as np

    m = r["model"]
    g = r["gains"]
    print(f"model: {m['description']}")
    print(
        f"P1 = {m['p1_m_per_v']:.6g} m/V, P2 = {m['p2_m_per_v']:.6g} m/V (T = {r['period_s']:g} s)"
    )
    print(f"lifted plant (eq. 55), first {r['lifted_n']} samples, in units of P1:")
    p = np.asarray(r["lifted_plant"]) / m["p1_m_per_v"]
    for row in p:
        print("   " + " ".join(f"{v:8.5f}" for v in row))
    print(
        f"gains: m0 = {g['m0_v_per_m']:g} V/m, m1 = {g['m1_v_per_m']:g} V/m, "
        f"alpha = {g['alpha']:g}, u_max = {g['u_max_v']:g} V"
    )
    c = r["conditions"]
    yes = {True: "ok", False: "BROKEN"}
    print(f"rho(I - MP)        = {r['rho']:.4f}   (< 1: {yes[c['rho_lt_1']]})")
    print(
        f"sigma((I - MP)/2)  = {r['sigma']:.4f}   (< 1: {yes[c['sigma_lt_1']]}; "
        f"eq. 57 as printed (Frobenius): {r['sigma_frobenius_as_printed']:.4f})"
    )
    sat = r["saturation_gain_v_per_m"]
    print(f"saturation bound   |m0|, |m1| <= {sat:g} V/m   ({yes[c['saturation']]})")
    lo, hi = r["m0_rho_interval"] or (float("nan"), float("nan"))
    print(
        f"m0 with 1 - m0 P1 in [0, 1): ({lo:g}, {hi:.6g}] V/m; within the saturation bound: "
        f"({max(lo, -sat):g}, {min(hi, sat):g}]"
    )
    m1 = r["m1_sigma_interval"]
    if m1 is None:
        print(f"m1 with sigma < 1 at m0 = {g['m0_v_per_m']:g}: none")
    else:
        print(
            f"m1 with sigma < 1 at m0 = {g['m0_v_per_m']:g}: ({m1[0]:.6g}, {m1[1]:.6g}) V/m; "
            f"within saturation: [{max(m1[0], -sat):g}, {min(m1[1], sat):g}]"
        )
    fw = r["firmware"]
    if fw is not None:
        print(
            "firmware commit check (eq. 53's nominal P): "
            + ("accepts" if fw["accepted"] else f"REFUSES: {fw['reason']}")
        )
    for w in r["warnings"]:
        print(f"warning: {w}")
