"""The emulated MCU as a bench node (``pneubench firmware --target qemu``): start it, say where
its link is, bridge it onto the bench's bus if asked, keep its figures, stop it.

Alone, the node serves the MCU's slcan link on its loopback port until stopped
(``--duration``, ``--until``, SIGINT or SIGTERM), for a bench that opens it itself
(``pneubench run --firmware-interface slcan --firmware-channel socket://...``, a
bench file).  With ``bridge`` it also joins the bench's bus (the bus options or
python-can's configuration, as every node process) and forwards the frames both
ways (:class:`~host.nodes.gateway.Gateway`): how ``pneubench run --processes
--firmware qemu`` puts the MCU among its node processes, on its own SysTick.

In real time (the timer trigger) the node asks the OS for its scheduling
(``--sched``: SCHED_FIFO where granted) before it starts QEMU, which inherits it
with the bridge's threads: the emulator's SysTick is this machine's scheduler.

It prints ``ready`` once the MCU answers (and the bridge is up), and its figures
as one JSON line at the end; ``--stats`` is rewritten every second.  The figures
are an external firmware's (metrics.schema.json, ``external_firmware``): its
last CONTROLLER_STATUS, the link's counters and what the MCU's memory says.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

from host.base.argtypes import PORT
from host.base.errors import DeviceError
from host.base.options import option
from host.interfaces.busopts import open_bus
from host.nodes.gateway import ExternalFirmware
from host.nodes.qemu import EmulatedMcu, prepared_image, require_qemu
from host.nodes.realtime import StatsFile, StopFlag, announce, die_with_parent, stop_on_signals
from host.nodes.sched import Granted, SchedRequest, request

WAIT_S = 0.1


@dataclass
class McuNodeOptions:
    trigger: str = "timer"
    nvm: Path | None = None
    boot_image: bytes | None = None
    port: int = option(
        0,
        "--port",
        "the UART's TCP port on 127.0.0.1 (0: any free one, printed)",
        type=PORT,
        metavar="N",
    )
    bridge: bool = option(
        False,
        "--bridge",
        "also join the bench's bus (the bus options or python-can's configuration) and "
        "forward frames both ways (how `run --processes --firmware qemu` runs it)",
    )
    bus_kwargs: dict[str, Any] | None = None
    end_t: float | None = None
    """Wall time (Unix s) to stop at; None: until a signal."""
    stats: Path | None = None
    sched: SchedRequest | None = None
    """Real time: what the node asks the OS for before it starts QEMU, which inherits it
    (its threads too: the bridge's); None: nothing asked."""


def describe(mcu: EmulatedMcu) -> str:
    """The link as python-can's command line options name it."""
    return f"-i slcan -c {mcu.channel} --bus-kwargs sleep_after_open=0"


def run_mcu_node(opts: McuNodeOptions) -> int:
    """Run the node (see the module docstring) until its end or a signal; exit status 0."""
    stop = StopFlag()
    stats = StatsFile(opts.stats)
    with stop_on_signals(stop):
        die_with_parent()  # a child of `run --processes` stops when the run dies
        require_qemu()  # what is missing is said before anything is asked of the OS
        image = prepared_image()
        granted = _ask(opts.sched, stop)
        mcu = EmulatedMcu(
            trigger=opts.trigger,
            nvm=opts.nvm,
            boot_image=opts.boot_image,
            port=opts.port,
            image=image,
        )
        mcu.start()
        bench: can.BusABC | None = None
        link: can.BusABC | None = None
        fw: ExternalFirmware | None = None
        final: dict[str, Any] = {}
        try:
            pid = mcu.proc.pid if mcu.proc is not None else "?"
            print(
                f"emulated MCU ({mcu.trigger} trigger, qemu-system-arm pid {pid}): {describe(mcu)}",
                file=sys.stderr,
                flush=True,
            )
            if opts.bridge:
                bench = open_bus(opts.bus_kwargs)
                link = open_bus(mcu.bus_config())
                fw = ExternalFirmware(bench, link, describe=f"the emulated MCU on {mcu.channel}")
                fw.start()
            announce("ready")
            stopped_by = _wait(opts, stop, stats, lambda: _figures(mcu, fw, None, granted))
            final = _figures(mcu, fw, stopped_by, granted)
        finally:
            if fw is not None:
                fw.stop()
            for bus in (link, bench):
                if bus is not None:
                    try:
                        bus.shutdown()
                    except (can.CanError, OSError):
                        pass
            mcu.stop()
        stats.write(final)
    print(json.dumps(final), flush=True)
    return 0


def _ask(sched: SchedRequest | None, stop: StopFlag) -> Granted | None:
    """Ask for ``sched`` before QEMU and the bridge start: both inherit it (a fork keeps the
    policy, the priority and the real-time CPU watchdog; locked memory is the node's own)."""
    if sched is None or sched.policy == "off":
        return None
    granted = request(sched, on_watchdog=lambda: stop.set(24))  # SIGXCPU
    print(f"scheduling (the node and QEMU): {granted.note()}", file=sys.stderr, flush=True)
    return granted


def _wait(opts: McuNodeOptions, stop: StopFlag, stats: StatsFile, figures: Any) -> str:
    """Until the end, a signal or the MCU's death; why it ended."""
    while not stop:
        if opts.end_t is not None and time.time() >= opts.end_t:
            return "end"
        stats.maybe_write(figures)
        time.sleep(WAIT_S)
    return f"signal {stop.signal}"


def _figures(
    mcu: EmulatedMcu,
    fw: ExternalFirmware | None,
    stopped_by: str | None,
    granted: Granted | None = None,
) -> dict[str, Any]:
    if not mcu.alive():
        raise DeviceError(f"the emulated MCU stopped: {mcu.last_words() or 'no word from QEMU'}")
    out: dict[str, Any] = {
        "node": "firmware",
        "stopped_by": stopped_by,
        "link": f"the emulated MCU on {mcu.channel}",
        "mcu": mcu.figures().as_dict(),
        "sched": granted.to_json() if granted is not None else None,
    }
    if fw is not None:
        summary = fw.summary()
        out = {**summary, **out, "overruns": summary["model_overruns"]}
        if fw.gateway.error is not None:
            raise DeviceError(fw.gateway.error)
    return out
