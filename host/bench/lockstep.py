"""The in-process bench: plant, firmware and host nodes on one CAN bus, one loop that ticks them.

Every node opens its own bus connection through python-can (by default a
channel of its own on the zero-copy ``inprocess`` interface,
:mod:`host.interfaces.inprocess`; any python-can configuration otherwise), exactly
as separate ECUs share a bus.  Each 10 ms tick runs the
nodes in a fixed order::

    host      sends SETPOINT (r_k, enable, controller, trial start) and
              EXPERIMENT (tick k, payload from t_k on; EXPERIMENT_INFO once a second)
    plant     takes VALVE_COMMAND u_{k-1}, integrates [t_{k-1}, t_k] with it
              held, sends PLANT_FEEDBACK y(t_k)
    firmware  takes the newest valid y and r, computes u_k, sends
              VALVE_COMMAND and CONTROLLER_STATUS
    host      records every frame of the tick into the trace

so the command computed from ``y(t_k)`` is applied from ``t_k`` on, as with
an MCU whose control task runs right after the position sample arrives.

The loop owns every tick.  A scheduled gain change in lock-step is staged
over XCP between two ticks (written and committed, see
:mod:`host.nodes.calibrator`), the loop runs the tick that applies it, then
the push is verified; in real time the push runs beside the ticking nodes,
as another tool on the bus would.

Two clocks (see :mod:`host.bench.clock`): lock-step simulated time (frames carry
simulated timestamps, the trace shows the 10 ms cycle exactly) and real
time (absolute deadlines, late ticks counted as deadline misses).
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

import dbc
from host.analysis import results
from host.analysis.plots import plot_run, plot_trials
from host.analysis.summary import title
from host.analysis.trace import open_record_writer
from host.bench import firmware as firmware_impl
from host.bench.clock import SimClock, WallClock
from host.interfaces.busopts import open_bus
from host.interfaces.faultspec import FaultSpec
from host.interfaces.inprocess import INTERFACE
from host.jsonfile import write_json
from host.nodes.calibrator import GainPusher
from host.nodes.excitation import ExcitationSender
from host.nodes.firmware import firmware_summary
from host.nodes.hal import PythonCanDriver
from host.nodes.realtime import OVERRUN_TOLERANCE_S, Percentiles, StopFlag, stop_on_signals
from host.nodes.recorder import FrameRecorder
from host.nodes.sender import HostSender
from host.nodes.xcp_adapter import XcpAdapter
from host.scenario import Scenario, initial_params, scenario_hash
from sim_bridge.node import BridgeNode
from sim_bridge.params import PlantParams
from sim_bridge.plant import Plant, PlantIntegrationError

EXPECTED_EACH_TICK = (dbc.PLANT_FEEDBACK_ID, dbc.VALVE_COMMAND_ID, dbc.CONTROLLER_STATUS_ID)
"""Frames the recorder must have seen by the end of a tick (else one late frame each)."""


@dataclass
class BenchOptions:
    scenario: Scenario
    out_dir: Path
    trace_name: str | None = "trace.blf"
    """Trace file name in ``out_dir``; None: no trace (metrics from the frames in memory)."""
    clock: str = "lockstep"
    bus_kwargs: dict[str, Any] | None = None
    """Keyword arguments for ``can.Bus`` per node; None: a private channel (:func:`private_bus`)."""
    plots: bool = True
    progress: Callable[[int, int], None] | None = None
    xcp: bool = False
    """Put the firmware's XCP slave on the bus even without scheduled gain changes."""
    nvm_path: Path | None = None
    """Firmware NVM image: loaded at start (missing/corrupt: defaults + fault), STORE target."""
    epoch_s: float = 0.0
    """Unix time of tick 0 that the trace's timestamps count from (``pneubench run`` gives
    the run's start, whole seconds, so a trace's header carries the day it was made).
    Traces of the same scenario with the same epoch are byte-identical."""
    excitation: Sequence[float] | None = None
    """Identification: EXCITATION voltage per tick (NaN: no frame), sent after SETPOINT."""
    plant: str = "auto"
    """The plant's code (``Plant(implementation=...)``): compiled where numba runs, else pure."""
    plant_model: Any | None = None
    """A plant with Plant's output()/step() (a test plant); None: Plant(scenario's [plant])."""
    firmware: str = "python"
    """The firmware's implementation (:mod:`host.bench.firmware`): the model or its C twin."""
    faults: tuple[FaultSpec, ...] | None = None
    """Faults on the nodes' bus connections (None: the scenario's ``[[fault]]`` tables)."""
    fault_seed: int | None = None
    """Seed of the faults' random streams (None: the scenario's ``seed``)."""


@dataclass
class BenchResult:
    metrics: dict[str, Any]
    trace_path: Path | None
    """None for a run without a trace."""
    metrics_path: Path
    plot_paths: list[Path] = field(default_factory=list)
    plant_note: str | None = None
    """Why the plant ran in pure Python though compiled was asked for ("auto"), else None."""
    series: Any = None
    """The per-tick signals the metrics came from (:class:`host.analysis.metrics.Series`)."""


def private_bus(interface: str = INTERFACE) -> dict[str, Any]:
    """Bus options of an in-process channel of this run's own (the default bench bus).

    ``interface``: the zero-copy ``inprocess`` (default) or python-can's ``virtual``.
    """
    channel = f"pneubench-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    return {"interface": interface, "channel": channel, "preserve_timestamps": True}


def reference_path(opts: BenchOptions) -> BenchOptions:
    """The same run on the reference path: the pure-Python plant on python-can's ``virtual`` bus.

    What the bench ran before it was made fast; its traces and metrics are
    the default path's, byte for byte (tests/test_golden.py).
    """
    return dataclasses.replace(opts, plant="pure", bus_kwargs=private_bus(interface="virtual"))


class RunInterrupted(KeyboardInterrupt):
    """Ctrl-C or SIGTERM stopped the run; what it wrote (marked interrupted) is in ``result``."""

    def __init__(self, result: BenchResult) -> None:
        super().__init__("interrupted")
        self.result = result


def run(opts: BenchOptions) -> BenchResult:
    """Run a scenario on the bench; write the trace, metrics.json and plots."""
    sc = opts.scenario
    out = Path(opts.out_dir)
    trace_path = out / opts.trace_name if opts.trace_name is not None else None
    plant_params = PlantParams.from_mapping(dict(sc.plant))
    clock = WallClock() if opts.clock == "realtime" else SimClock()
    bus_config = opts.bus_kwargs if opts.bus_kwargs is not None else private_bus()
    epoch = opts.epoch_s

    check_boot_source(opts)
    fw = firmware_impl.get(opts.firmware)
    cal = (
        fw.load_calibration(opts.nvm_path)
        if opts.nvm_path is not None
        else fw.calibration(initial_params(sc))
    )
    use_xcp = opts.xcp or bool(sc.gain_changes) or opts.nvm_path is not None
    changes = list(sc.gain_changes)
    faults = NodeFaults(
        sc.faults if opts.faults is None else opts.faults,
        sc.seed if opts.fault_seed is None else opts.fault_seed,
        bus_config,
        clock.now,
        sc.duration_s,
    )
    pusher = GainPusher(lambda: faults.open("xcp"))
    push_threads: list[threading.Thread] = []

    buses: list[can.BusABC] = []
    writer = None
    adapter = None
    interrupted = False
    ticks_run = 0
    partial = partial_trace_path(trace_path) if trace_path is not None else None
    finished = False
    # Ctrl-C and SIGTERM end the run after the tick in progress (or at the first tick, if they
    # come while the nodes start): the trace is closed complete, metrics and plots are written
    # and marked interrupted (as --processes)
    signals = contextlib.ExitStack()
    stop = signals.enter_context(stop_on_signals(StopFlag()))
    try:
        host_bus, plant_bus, fw_bus = (faults.open(n) for n in ("host", "plant", "firmware"))
        buses += [host_bus, plant_bus, fw_bus]
        writer = open_record_writer(partial) if partial is not None else None
        sender = HostSender(host_bus, sc)
        recorder = FrameRecorder(host_bus, writer)
        plant = (
            opts.plant_model
            if opts.plant_model is not None
            else Plant(plant_params, implementation=opts.plant)
        )
        bridge = BridgeNode(
            plant_bus,
            plant,
            payload_kg=sc.payload_at,
            scenario_hash=scenario_hash(sc),
            io_params=plant_params,
        )
        exciter = (
            ExcitationSender(host_bus, opts.excitation) if opts.excitation is not None else None
        )
        fw_driver = PythonCanDriver(fw_bus)
        firmware = fw.node(fw_driver, params=cal.active(), calibration=cal)
        if use_xcp:
            adapter = XcpAdapter(
                fw.xcp_slave(cal, ticks=lambda: firmware.ticks),
                open_bus(bus_config),
                nvm_path=opts.nvm_path,
                encode=fw.nvm_encode,
            )
            adapter.start()
        deadline_misses = 0
        lateness = Percentiles()
        wall0 = time.perf_counter()
        for k in range(sc.n_ticks):
            t = k * dbc.PERIOD_S
            late = clock.wait_until(t)
            if clock.realtime:
                lateness.add(late)
                if late > OVERRUN_TOLERANCE_S:
                    deadline_misses += 1
                    firmware.note_overrun()
            change = changes.pop(0) if changes and changes[0].t_s <= t + 1e-9 else None
            pending = None
            if change is not None and not clock.realtime:
                pending = pusher.stage(change, k, t)  # commits at this very tick
            elif change is not None:
                thread = threading.Thread(
                    target=pusher.push, args=(change, k, t), name="gain-push", daemon=True
                )
                thread.start()
                push_threads.append(thread)
            # lock-step frames carry the tick's simulated time; real-time frames the
            # wall time (from the run's start) at which the host sent or recorded them
            stamp = epoch + (clock.now() if clock.realtime else t)
            recorder.own(sender.send(k, stamp), stamp)
            if exciter is not None:
                sent = exciter.send(k, stamp)
                recorder.own([sent] if sent is not None else [], stamp)
            try:
                bridge.tick(t)
            except PlantIntegrationError as exc:
                raise ValueError(
                    f"the plant could not be integrated at t = {t:.2f} s ({exc}): check the "
                    f"scenario's [plant] values; the run's trace so far is in {partial}"
                ) from None
            firmware.tick()
            seen = len(recorder.records)
            recorder.collect(
                epoch + (clock.now() if clock.realtime else t), expect=EXPECTED_EACH_TICK
            )
            for rec in recorder.records[seen:]:  # the host re-arms a SAFE firmware
                sender.take_status(rec.can_id, rec.data)
            if pending is not None:
                pusher.confirm(pending)
            ticks_run = k + 1
            if opts.progress is not None and (k % 100 == 99 or k == sc.n_ticks - 1):
                opts.progress(k + 1, sc.n_ticks)
            if stop:
                interrupted = True
                break
        for thread in push_threads:
            thread.join()
        wall = time.perf_counter() - wall0
        finished = True  # complete, or interrupted between two ticks: the trace is the run's
    finally:
        signals.close()
        if adapter is not None:
            adapter.stop()
        if writer is not None:
            writer.stop()
            if finished and partial is not None and trace_path is not None:
                os.replace(partial, trace_path)
        for bus in buses:
            bus.shutdown()

    nodes = {
        "plant": {
            "implementation": plant.implementation,
            "commands_used": bridge.commands_used,
            "rejected": dict(bridge.rejected),
            "valve_timeouts": bridge.timeouts,
            "dropped": dict(bridge.dropped),
        },
        "firmware": firmware_summary(firmware, fw_driver),
        "host": {
            "setpoints_sent": sender.sent,
            "send_errors": sender.send_errors,
            "late_frames": recorder.late_frames,
            "rearms": sender.rearms,
            "rearm_retries": sender.rearm_retries,
        },
    }
    timing = (
        {"bench": {"period_error_ms": lateness.summary(), "overruns": deadline_misses}}
        if clock.realtime
        else None
    )
    m, series = results.assemble(
        sc.replace(reference=sc.reference[:ticks_run]) if interrupted else sc,
        recorder.records,
        clock=opts.clock,
        processes=False,
        wall_s=wall,
        nodes=nodes,
        timing=timing,
        deadline_misses=deadline_misses,
        gain_changes=pusher.log,
        interrupted=interrupted,
        t0=epoch,
        extra={"engine": "bus", **({"faults": faults.report()} if faults.specs else {})},
    )
    metrics_path = out / "metrics.json"
    write_json(metrics_path, m)
    plots = []
    if opts.plots and series is not None:
        plots = plot_results(series, m, out, title=title_of(m))
    note = getattr(plant, "implementation_note", None)
    result = BenchResult(m, trace_path, metrics_path, plots, note, series)
    if interrupted:
        raise RunInterrupted(result)
    return result


def check_boot_source(opts: BenchOptions) -> None:
    """The firmware boots from its NVM image or from the scenario's [gains], not both."""
    if opts.nvm_path is not None and opts.scenario.gains:
        raise ValueError(
            "--nvm boots the firmware from its NVM image; the scenario's [gains] "
            "would be ignored: use one or the other"
        )


def title_of(m: dict[str, Any]) -> str:
    """A run's title, as the summary prints it (scenario, controller, clock)."""

    return title(m)


def plot_results(series: Any, m: dict[str, Any], out: Path, *, title: str) -> list[Path]:
    """``tracking.png`` (events marked, verdict in its title); ``learning.png`` with trials."""

    plots = plot_run(series, out, title=title, metrics=m)
    return plots + plot_trials(m.get("trials", []), out, title=title)


class NodeFaults:
    """Each node's bus connection, through the fault layer when a fault names the node.

    ``open(node)`` opens the connection of plant, firmware, host or xcp (each
    gain push's master); with faults on that node it is a
    :class:`~host.interfaces.faulty.FaultyBus` over the run's bus, on the run's clock.
    :meth:`report` gathers what every fault did.
    """

    def __init__(
        self,
        specs: tuple[FaultSpec, ...],
        seed: int,
        bus_config: dict[str, Any],
        clock: Callable[[], float],
        span_s: float,
    ) -> None:
        self.specs = tuple(specs)
        self.seed = seed
        self.bus_config = bus_config
        self.clock = clock
        self.span_s = span_s
        self.opened: list[tuple[str, Any]] = []

    def open(self, node: str) -> can.BusABC:
        specs = [f for f in self.specs if f.node == node]
        if not specs:
            return open_bus(self.bus_config)
        n = sum(1 for name, _ in self.opened if name == node)  # each push its own streams
        bus = open_bus(
            {
                "interface": "faulty",
                "inner": self.bus_config,
                "faults": specs,
                "seed": f"{self.seed}/{node}/{n}",
                "clock": self.clock,
                "span": self.span_s,
                "node": node,
            }
        )
        self.opened.append((node, bus))
        return bus

    def report(self) -> dict[str, Any]:
        """The faults, their seed, what each did (summed over a node's connections), windows."""
        by_fault: dict[str, dict[str, Any]] = {}
        windows: list[dict[str, Any]] = []
        for node, bus in self.opened:
            for fault in bus.faults:
                entry = by_fault.setdefault(
                    fault.spec.describe(),
                    {"node": node, "windows": 0, "injected": {}, "affected_periods": []},
                )
                for what, n in fault.counts.items():
                    entry["injected"][what] = entry["injected"].get(what, 0) + n
                entry["windows"] = len(fault.windows)
                entry["affected_periods"] += fault.affected()
        first = {}
        for node, bus in self.opened:
            first.setdefault(node, bus)
        for node, bus in first.items():
            for name, a, b in bus.windows():
                windows.append({"fault": name, "node": node, "from_s": a, "to_s": round(b, 6)})
        return {"seed": self.seed, "faults": by_fault, "windows": windows}


def partial_trace_path(trace_path: Path) -> Path:
    """Where a run writes its trace until it has finished: ``trace.partial.blf``.

    A finished (or interrupted) run renames it to ``trace_path``; a run that
    fails leaves it beside an earlier run's trace, which stays untouched.
    """
    return trace_path.with_name(f"{trace_path.stem}.partial{trace_path.suffix}")
