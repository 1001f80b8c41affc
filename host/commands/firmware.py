"""``pneubench firmware``: the firmware node as its own process on a CAN bus, or the emulated
MCU running it (``--target qemu``)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from host.base.errors import UsageError
from host.base.options import add_options, from_options
from host.bench import firmware as firmware_impl
from host.bench.firmware import IMPLEMENTATIONS
from host.commands import PHASE_MS, HelpFormatter
from host.interfaces.busopts import bus_kwargs
from host.nodes.cli import add_node_options, clock_of, end_of, node_filters, run_node, sched_of
from host.nodes.firmware import (
    FRAME_WATCHDOG_PHASE_S,
    TIMER_PHASE_S,
    TRIGGERS,
    FirmwareProgram,
    QueuedDriver,
)
from host.nodes.mcu_program import McuNodeOptions, run_mcu_node
from host.nodes.xcp_adapter import DaqEvents, XcpAdapter
from host.scenarios.scenario import initial_params, load, scenario_hash


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "firmware",
        help="run the firmware node on a CAN bus",
        description="Run the fixed-point controller as a CAN node on any python-can bus, "
        "100 Hz on the wall clock (PLANT_FEEDBACK and SETPOINT in, VALVE_COMMAND and "
        "CONTROLLER_STATUS out), with its XCP slave (calibration and DAQ) on the same "
        "connection. Prints 'ready' once on the bus and its figures as JSON at the end.",
        epilog=(
            "examples:\n"
            "  pneubench firmware --scenario paper-tracking -i remote -c ws://127.0.0.1:54701/\n"
            "  pneubench firmware --nvm fw.nvm --trigger frame -i socketcan -c vcan0\n"
            "  pneubench firmware --impl c --scenario paper-tracking -i remote -c ws://127.0.0.1:54701/\n"
            "  pneubench firmware --target qemu --scenario paper-tracking --trigger frame\n"
            "      (then: pneubench run --firmware-interface slcan --firmware-channel "
            "socket://127.0.0.1:PORT)\n"
            "  pneubench firmware --target qemu --port 5555 --nvm fw.nvm"
        ),
        formatter_class=HelpFormatter,
    )
    _add_boot_options(p)
    _add_mcu_options(p.add_argument_group("the emulated MCU (--target qemu)"))
    add_node_options(p, phase_ms=None, epoch=False, step=True)
    p.set_defaults(func=_do_firmware)


def _add_boot_options(p: argparse.ArgumentParser) -> None:
    """How the firmware steps and boots: trigger, phase, boot set, NVM, XCP, its code."""
    p.add_argument(
        "--trigger",
        choices=TRIGGERS,
        default="timer",
        help="timer: step at its own 100 Hz tick on the newest position; "
        "frame: step on each PLANT_FEEDBACK arrival",
    )
    p.add_argument(
        "--phase-ms",
        type=PHASE_MS,
        default=None,
        metavar="MS",
        help=f"offset of the timer in the 10 ms grid (default {TIMER_PHASE_S * 1e3:g} "
        f"for timer, {FRAME_WATCHDOG_PHASE_S * 1e3:g} for the frame trigger's "
        "fallback tick)",
    )
    p.add_argument(
        "--scenario",
        default=None,
        metavar="NAME|FILE",
        help="boot with this scenario's [gains] (default: the parameter table's)",
    )
    p.add_argument(
        "--nvm",
        type=Path,
        default=None,
        metavar="FILE",
        help="boot from this NVM image (missing or corrupt: defaults and fault flag); "
        "the target of `gains set --store`",
    )
    p.add_argument("--no-xcp", action="store_true", help="do not answer XCP")
    p.add_argument(
        "--impl",
        choices=IMPLEMENTATIONS,
        default="python",
        help="the firmware's code: the Python model or its C twin (firmware_c/, "
        "compiled at install), with the same XCP, NVM and timing",
    )


def _add_mcu_options(g: argparse._ArgumentGroup) -> None:
    """``--target qemu``: the emulated MCU, its UART's port, the bridge to the bench's bus."""
    g.add_argument(
        "--target",
        choices=("host", "qemu"),
        default="host",
        help="host: this process runs the firmware; qemu: the C cross-compiled for a "
        "Cortex-M4 runs in qemu-system-arm (mps2-an386), its UART an slcan adapter on "
        "127.0.0.1 (printed: -i slcan -c socket://127.0.0.1:PORT); --trigger timer: its "
        "SysTick, real time; --trigger frame: lock-step, a tick per PLANT_FEEDBACK",
    )
    add_options(g, McuNodeOptions, "port", "bridge")


def _do_firmware(args: argparse.Namespace) -> int:
    if args.target == "qemu":
        return _do_emulated(args)
    if args.bridge or args.port:
        raise UsageError("--bridge and --port are the emulated MCU's (--target qemu)")
    fw = firmware_impl.get(args.impl)
    if args.nvm is not None and args.scenario is not None:
        raise UsageError(
            "--nvm boots the firmware from its NVM image; --scenario's [gains] "
            "would be ignored: use one or the other"
        )
    own_hash = None
    if args.nvm is not None:
        cal = fw.load_calibration(args.nvm)
    else:
        sc = load(args.scenario) if args.scenario else None
        cal = fw.calibration(initial_params(sc) if sc is not None else None)
        own_hash = scenario_hash(sc) if sc is not None else None
    phase_ms = args.phase_ms
    if phase_ms is None:
        phase_ms = (TIMER_PHASE_S if args.trigger == "timer" else FRAME_WATCHDOG_PHASE_S) * 1e3
    end = end_of(args)
    clock = clock_of(args, phase_ms / 1e3)  # before the bus opens: a bad --time-scale is one line

    def make(bus, stop, stats):  # type: ignore[no-untyped-def]
        driver = QueuedDriver(bus)
        node = fw.node(driver, params=cal.active(), calibration=cal)
        xcp = (
            None
            if args.no_xcp
            else XcpAdapter(
                fw.xcp_slave(cal, ticks=lambda: node.ticks),
                bus,
                nvm_path=args.nvm,
                encode=fw.nvm_encode,
                filter_bus=False,
            )
        )
        return FirmwareProgram(
            bus,
            node,
            driver,
            clock,
            trigger=args.trigger,
            xcp=xcp,
            daq=DaqEvents(xcp, node, fw.sample) if xcp is not None else None,
            stop=stop,
            stats=stats,
            end_t=end,
            scenario_hash=own_hash,
            on_mismatch=lambda line: print(f"warning: {line}", file=sys.stderr, flush=True),
            timing=not args.step,
        )

    return run_node(args, make, bus_extra=node_filters(args, "firmware"))


def _do_emulated(args: argparse.Namespace) -> int:
    """The emulated MCU as a node (:mod:`host.nodes.mcu_program`)."""
    if args.no_xcp or args.phase_ms is not None or args.impl != "python":
        raise UsageError(
            "--no-xcp, --phase-ms and --impl are the host firmware's: the emulated MCU runs the "
            "C, answers XCP, and aligns its SysTick to the first position frame"
        )
    if args.nvm is not None and args.scenario is not None:
        raise UsageError(
            "--nvm boots the MCU from its NVM image; --scenario from the scenario's "
            "gains: use one or the other"
        )
    boot = None
    if args.scenario is not None:
        boot = firmware_impl.get("python").nvm_encode(initial_params(load(args.scenario)))
    opts = from_options(
        McuNodeOptions,
        args,
        trigger=args.trigger,
        nvm=args.nvm,
        boot_image=boot,
        bus_kwargs=bus_kwargs(args, default={}),
        end_t=end_of(args),
        stats=args.stats,
        sched=sched_of(args) if args.trigger == "timer" else None,  # lock-step: no deadline
    )
    return run_mcu_node(opts)
