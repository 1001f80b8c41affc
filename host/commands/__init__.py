"""One module per ``pneubench`` subcommand.

Each module exposes ``add_subparser(subparsers)``, which registers its
subcommand and sets ``func`` on the parsed namespace to a private
``_do_<cmd>(args) -> int`` (the cantools CLI layout).  :data:`COMMANDS`
lists the modules in the order ``pneubench --help`` shows them.
Options that several commands share are added by the helpers below.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from host.bench.engines import DEFAULT as DEFAULT_ENGINE
from host.bench.engines import ENGINES
from host.bench.firmware import IMPLEMENTATIONS, get
from host.scenario import CONTROLLERS, shipped_names

COMMANDS: tuple[str, ...] = (
    "run",
    "faults",
    "learn",
    "report",
    "plant",
    "firmware",
    "firmware-c",
    "host",
    "log",
    "bus-server",
    "gains",
    "tune",
    "sweep",
    "a2l",
    "identify",
    "design",
    "compare",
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


def add_firmware_option(p: argparse.ArgumentParser) -> None:
    """``--firmware python|c``: the firmware on the bench (:mod:`host.bench.firmware`)."""

    p.add_argument(
        "--firmware",
        choices=IMPLEMENTATIONS,
        default="python",
        help="the firmware on the bench: the Python model (default, the reference) or its C "
        "twin (firmware_c/, compiled at install), with the same XCP, NVM and timing",
    )


def check_firmware(name: str) -> None:
    """ValueError (one line, why) before anything runs if that firmware is not built here."""

    get(name)


def add_bench_engine_options(p: argparse.ArgumentParser) -> None:
    """``--engine kernel|bus`` and ``--firmware c|python`` of a study's bench runs."""

    g = p.add_argument_group("bench engine (the same frames either way)")
    g.add_argument(
        "--engine",
        choices=ENGINES,
        default=DEFAULT_ENGINE,
        help="kernel: every run in one compiled loop with the C firmware (default, fast); "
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
        type=int,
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


def expectation_status(scenario: Any, metrics: dict[str, Any]) -> int:
    """Exit status 1 (the reason on stderr) if the scenario expects a clean run and it was not."""
    if scenario.expect == "clean" and not metrics.get("clean"):
        print(
            f"error: the scenario expects a clean run and this one was not: "
            f"{'; '.join(metrics.get('problems') or [])}",
            file=sys.stderr,
        )
        return 1
    return 0
