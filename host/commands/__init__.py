"""One module per ``pneubench`` subcommand.

Each module exposes ``add_subparser(subparsers)``, which registers its
subcommand and sets ``func`` on the parsed namespace to a private
``_do_<cmd>(args) -> int`` (the cantools CLI layout).  :data:`COMMANDS`
lists the modules in the order ``pneubench --help`` shows them.
Options that several commands share are added by the helpers below; every numeric
option's ``type`` is one of the bounded number types of :mod:`host.base.argtypes`, re-exported
here (finite, in the option's range, refused in one line naming the option).
"""

from __future__ import annotations

import argparse
import sys
import textwrap
from collections.abc import Mapping
from pathlib import Path

from host.analysis.metrics_types import as_metrics
from host.analysis.verdict import Verdict, exit_status
from host.base.argtypes import (
    GAIN_V_M,
    PHASE_MS,
    PORT,
    PRESCALER,
    SEED,
    STARTUP,
    TIME_SCALE,
    TIMEOUT,
    UNIX_TIME,
    WEIGHT,
    Number,
    Numbers,
    count,
    seconds,
)
from host.bench.engines import DEFAULT as DEFAULT_ENGINE
from host.bench.engines import ENGINES
from host.bench.firmware import IMPLEMENTATIONS, get
from host.scenarios.scenario import CONTROLLERS, MAX_DURATION_S, Scenario, shipped_names

__all__ = [
    "COMMANDS",
    "DURATION",
    "GAIN_V_M",
    "PHASE_MS",
    "PORT",
    "PRESCALER",
    "SEED",
    "STARTUP",
    "TIME_SCALE",
    "TIMEOUT",
    "UNIX_TIME",
    "WEIGHT",
    "Number",
    "Numbers",
    "HelpFormatter",
    "add_engine_options",
    "add_firmware_option",
    "add_scenario_options",
    "check_firmware",
    "count",
    "scenario_label",
    "seconds",
    "verdict_status",
]


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Every subcommand's ``--help`` (cantools' manner): argparse appends each option's
    default, ``(default: X)``, a list's as it is typed (``1,3``).  Descriptions and epilogs
    keep their lines as written (the examples are laid out by hand); a line longer than the
    terminal is wrapped as prose.  No default is appended where it would say nothing: a
    flag's (``store_true``: off), a default of None or an empty list (the option's help says
    what happens without it, e.g. a default computed at run time)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        default = action.default
        if action.nargs == 0 or default is None or default == []:
            return action.help
        if isinstance(default, list | tuple) and "%(default)" not in (action.help or ""):
            typed = ",".join(f"{v:g}" if isinstance(v, float) else str(v) for v in default)
            return f"{action.help or ''} (default: {typed.replace('%', '%%')})"
        return super()._get_help_string(action)

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        lines = []
        for line in text.splitlines():
            if not line or line[0].isspace() or len(indent + line) <= width:
                lines.append(indent + line)
            else:
                lines += textwrap.wrap(line, width, initial_indent=indent, subsequent_indent=indent)
        return "\n".join(lines)


DURATION = seconds(MAX_DURATION_S)
"""A scenario's duration (simulated time): what a scenario file may ask for."""

COMMANDS: tuple[str, ...] = (
    "run",
    "live",
    "faults",
    "learn",
    "report",
    "export",
    "plant",
    "firmware",
    "firmware-c",
    "host",
    "log",
    "measure",
    "bus-server",
    "gains",
    "tune",
    "sweep",
    "a2l",
    "identify",
    "design",
    "compare",
    "test",
)


def add_scenario_options(p: argparse.ArgumentParser) -> None:
    """``--scenario NAME|FILE`` (default paper-tracking) and ``--controller NAME``."""

    p.add_argument(
        "--scenario",
        default="paper-tracking",
        metavar="NAME|FILE",
        help=f"shipped scenario ({', '.join(shipped_names())}) or a TOML file",
    )
    p.add_argument(
        "--controller",
        choices=sorted(CONTROLLERS),
        default=None,
        help="override the scenario's controller",
    )


EMULATED = "qemu"
"""``--firmware qemu``: the C firmware on the emulated Cortex-M4, over its slcan link."""


def scenario_label(arg: str, scenario: Scenario) -> str:
    """What names a scenario's default output folder: a shipped scenario's name, a scenario
    file's stem (``runs/sweep-x/worst-case.json`` -> ``worst-case``), so that a file never
    writes over the run of the scenario it was made from (its ``name`` may be that one's)."""
    path = Path(arg)
    if path.suffix.lower() in (".toml", ".json") or path.exists():
        return path.stem
    return str(scenario.name)


def add_firmware_option(p: argparse.ArgumentParser, *, emulated: bool = False) -> None:
    """``--firmware python|c`` (and ``qemu`` where ``emulated``): the firmware on the bench
    (:mod:`host.bench.firmware`; ``qemu``: :mod:`host.nodes.qemu`)."""

    choices = (*IMPLEMENTATIONS, EMULATED) if emulated else IMPLEMENTATIONS
    extra = (
        "; qemu: the C cross-compiled for a Cortex-M4, run in QEMU's mps2-an386 and reached "
        "over its UART as an slcan adapter (docs/firmware_c.md)"
        if emulated
        else ""
    )
    p.add_argument(
        "--firmware",
        choices=choices,
        default="python",
        help="the firmware on the bench: the Python model (the reference) or its C "
        f"twin (firmware_c/, compiled at install), with the same XCP, NVM and timing{extra}",
    )


def check_firmware(name: str) -> None:
    """ValueError (one line, why) before anything runs if that firmware is not built here."""

    if name == EMULATED:
        # deferred: the emulator's module (and its QMP client) only --firmware qemu needs
        from host.nodes.qemu import prepared_image, require_qemu

        require_qemu()
        prepared_image()
        return
    get(name)


def add_study_output_options(
    p: argparse.ArgumentParser,
    out: Path | str,
    *,
    quiet: str = "no progress bar and no summary",
    dask: bool = False,
) -> None:
    """What every many-run study takes: ``--out DIR`` (``out``: a default path, or the text
    of a default computed from the arguments, the argument then None), ``--quiet``, the bench
    engine's options and, with ``dask``, the parallel engine's."""
    computed = "" if isinstance(out, Path) else f" (default {out})"  # else the formatter's
    default = Path(out) if isinstance(out, Path) else None
    p.add_argument(
        "--out", type=Path, default=default, metavar="DIR", help=f"output directory{computed}"
    )
    p.add_argument("--quiet", action="store_true", help=quiet)
    if dask:
        add_engine_options(p)
    add_bench_engine_options(p)


def add_bench_engine_options(p: argparse.ArgumentParser) -> None:
    """``--engine kernel|bus`` and ``--firmware c|python`` of a study's bench runs."""

    g = p.add_argument_group("bench engine (the same frames either way)")
    g.add_argument(
        "--engine",
        choices=ENGINES,
        default=DEFAULT_ENGINE,
        help="kernel: every run in one compiled loop with the C firmware (fast); "
        "bus: every node on python-can, the reference. The kernel falls back to the bus where "
        "it cannot run (the Python firmware, no C compiler or numba) and says so once",
    )
    g.add_argument(
        "--firmware",
        choices=IMPLEMENTATIONS,
        default=None,
        help="the firmware: C on the kernel, the Python model on the bus unless named",
    )


def add_engine_options(p: argparse.ArgumentParser) -> None:
    """``--workers N`` (a LocalCluster, default one per core) or ``--scheduler ADDRESS``."""
    g = p.add_argument_group("parallel engine (dask.distributed)")
    x = g.add_mutually_exclusive_group()
    x.add_argument(
        "--workers",
        type=count(1, 1024),
        default=None,
        metavar="N",
        help="worker processes of the local cluster (default: one per core)",
    )
    x.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="join an existing Dask cluster (tcp://HOST:PORT, started with `dask "
        "scheduler` and `dask worker`) instead of starting a local one",
    )


def verdict_status(metrics: Mapping[str, object], *, say: bool = True) -> int:
    """The exit status the run's verdict gives (PASS 0, FAIL 1, ERROR 2, INCONCLUSIVE 3;
    :func:`host.analysis.verdict.exit_status`); ``say``: the reasons on stderr when not PASS
    (for ``--quiet``, where no summary printed them)."""
    m = as_metrics(metrics)  # a metrics.json, or a report carrying its verdict and judgement
    name = m.get("verdict")
    if name is None:  # described, not judged
        return 0
    verdict = Verdict.parse(name)
    if say and verdict is not Verdict.PASS:
        judgement = m.get("judgement")
        reasons = [
            f"{c['name']}: {c['detail']}"
            for c in (judgement.get("checks", []) if judgement else [])
            if c["verdict"] != "PASS"
        ]
        print(f"{verdict}: {'; '.join(reasons)}", file=sys.stderr)
    return exit_status(verdict)
