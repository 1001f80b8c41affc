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

from host.bench.firmware import IMPLEMENTATIONS, get
from host.scenario import CONTROLLERS, shipped_names

COMMANDS: tuple[str, ...] = (
    "run",
    "live",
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


EMULATED = "qemu"
"""``--firmware qemu``: the C firmware on the emulated Cortex-M4, over its slcan link."""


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
        help="the firmware on the bench: the Python model (default, the reference) or its C "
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
