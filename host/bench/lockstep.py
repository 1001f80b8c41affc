"""The in-process bench: plant, firmware and host nodes on one CAN bus, one loop that ticks them.

Every node opens its own bus connection through python-can (by default a
channel of its own on the zero-copy ``inprocess`` interface,
:mod:`host.interfaces.inprocess`; any python-can configuration otherwise), exactly
as separate ECUs share a bus.  Each node on the bench has one verb, ``tick(k, t)``
(:class:`LockstepNode`), and each 10 ms tick runs them in a fixed order::

    host      sends SETPOINT (r_k, enable, controller, trial start) and
              EXPERIMENT (tick k, payload from t_k on; EXPERIMENT_INFO once a second)
    plant     takes VALVE_COMMAND u_{k-1}, integrates [t_{k-1}, t_k] with it
              held, sends PLANT_FEEDBACK y(t_k)
    firmware  takes the newest valid y and r, computes u_k, sends
              VALVE_COMMAND and CONTROLLER_STATUS
    daq       (--measure) the firmware's XCP DAQ events at its task's end: the
              DTOs of the tick (host.bench.measure)
    recorder  records every frame of the tick into the trace (and tells the
              host the firmware's state, for its re-arm rule)

so the command computed from ``y(t_k)`` is applied from ``t_k`` on, as with
an MCU whose control task runs right after the position sample arrives.

:class:`Bench` is the loop, one tick at a time (a test or a tool can step it);
:func:`simulate` runs a scenario through it and returns a
:class:`~host.analysis.results.RunResult` without writing anything but the
trace it streams; :func:`run` is ``pneubench run``: simulate, then
:func:`~host.analysis.artifacts.write_artifacts`.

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
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any, Protocol, TypedDict, cast

import can

import dbc
from firmware_model.measurements import MeasDef
from firmware_model.node import FirmwareNode
from host.analysis import results
from host.analysis.artifacts import Artifacts, write_artifacts
from host.analysis.measurement import DEFAULT_BITRATE, MF4_NAME, Measurement
from host.analysis.metrics import Series
from host.analysis.results import Metrics, RunResult
from host.analysis.trace import RecordWriter, TraceWriteError, open_record_writer
from host.base.argtypes import PRESCALER
from host.base.errors import BenchError, StorageError, UsageError
from host.base.options import option
from host.base.outdir import claim
from host.bench import firmware as firmware_impl
from host.bench.clock import SimClock, WallClock
from host.bench.measure import BenchMeasurement, check_variables
from host.bench.wiring import BusConfig, NodeFaults, private_bus
from host.gains import read_active
from host.gains.journal import journal_path
from host.interfaces.busopts import open_bus
from host.interfaces.canbus import RECORDER_QUEUE_BYTES, deepen_receive_queue, receive_queue
from host.interfaces.faultspec import FaultSpec
from host.nodes.calibrator import GainPusher, PendingPush
from host.nodes.excitation import ExcitationSender
from host.nodes.firmware import firmware_summary
from host.nodes.gateway import ExternalFirmware, frame_trigger_refusal
from host.nodes.hal import PythonCanDriver
from host.nodes.qemu import EmulatedMcu
from host.nodes.realtime import OVERRUN_TOLERANCE_S, Percentiles, StopFlag, stop_on_signals
from host.nodes.recorder import FrameRecorder
from host.nodes.sender import HostSender, HostSource
from host.nodes.xcp_adapter import XcpAdapter
from host.scenarios.scenario import GainChange, Scenario, initial_params, scenario_hash

if TYPE_CHECKING:  # an annotation only (the emulated MCU's link)
    from can.interfaces.slcan import slcanBus
from sim_bridge.node import BridgeNode
from sim_bridge.params import PlantParams
from sim_bridge.plant import IMPLEMENTATIONS as PLANT_CODES
from sim_bridge.plant import Plant, PlantIntegrationError

__all__ = [
    "Bench",
    "BenchOptions",
    "BenchResult",
    "DeviceSlot",
    "LockstepNode",
    "RunInterrupted",
    "TraceFailed",
    "partial_trace_path",
    "private_bus",
    "reference_path",
    "run",
    "simulate",
]

EXPECTED_EACH_TICK = (dbc.PLANT_FEEDBACK_ID, dbc.VALVE_COMMAND_ID, dbc.CONTROLLER_STATUS_ID)
"""Frames the recorder must have seen by the end of a tick (else one late frame each)."""


@dataclass
class BenchOptions:
    scenario: Scenario
    out_dir: Path
    trace_name: str | None = "trace.blf"
    """Trace file name in ``out_dir``; None: no trace (metrics from the frames in memory)."""
    clock: str = "lockstep"
    bus_kwargs: BusConfig | None = None
    """Keyword arguments for ``can.Bus`` per node; None: a private channel (:func:`private_bus`)."""
    plots: bool = True
    progress: Callable[[int, int], None] | None = None
    xcp: bool = option(
        False,
        "--xcp",
        "put the firmware's XCP slave on the bus (always on with scheduled gain "
        "changes or --nvm), for `pneubench gains` on a shared bus",
    )
    """Put the firmware's XCP slave on the bus even without scheduled gain changes."""
    nvm_path: Path | None = option(
        None,
        "--nvm",
        "firmware NVM image: boot from it (missing or corrupt: defaults and "
        "fault flag), and the target of `gains set --store`",
        type=Path,
        metavar="FILE",
    )
    """Firmware NVM image: loaded at start (missing/corrupt: defaults + fault), STORE target."""
    epoch_s: float = 0.0
    """Unix time of tick 0 that the trace's timestamps count from (``pneubench run`` gives
    the run's start, whole seconds, so a trace's header carries the day it was made).
    Traces of the same scenario with the same epoch are byte-identical."""
    excitation: Sequence[float] | None = None
    """Identification: EXCITATION voltage per tick (NaN: no frame), sent after SETPOINT."""
    plant: str = option(
        "auto",
        "--plant",
        "the plant's code (the same trace from each): auto runs pure Python "
        "for runs under 200 s of simulated time, which end sooner without loading numba, "
        "and longer ones compiled with numba once its code is cached (pure, while it "
        "compiles in the background); compiled waits for a compile; in-process only",
        choices=PLANT_CODES,
    )
    """The plant's code (``Plant(implementation=...)``): compiled where numba runs, else pure."""
    plant_model: Any | None = None
    """A plant with Plant's output()/step() (a test plant); None: Plant(scenario's [plant])."""
    firmware: str = "python"
    """The firmware's implementation (:mod:`host.bench.firmware`): the model or its C twin."""
    faults: tuple[FaultSpec, ...] | None = None
    """Faults on the nodes' bus connections (None: the scenario's ``[[fault]]`` tables)."""
    fault_seed: int | None = None
    """Seed of the faults' random streams (None: the scenario's ``seed``)."""
    warnings: tuple[str, ...] = ()
    """What the user was warned of before the run (kept in metrics.json)."""
    firmware_bus: BusConfig | None = None
    """python-can configuration of an external firmware's own link (a board behind an slcan
    adapter, an emulated MCU started with ``pneubench firmware --target qemu --trigger
    frame``): the bench's nodes reach it through a gateway and wait for its answer each
    period (:mod:`host.nodes.gateway`).  ``firmware="qemu"`` starts one for the run."""
    measure: tuple[MeasDef, ...] = ()
    """XCP DAQ of these firmware variables (:mod:`host.bench.measure`), written beside the
    trace as measurements.mf4; empty: no measurement (the slave offers no DAQ then)."""
    measure_prescaler: int = option(
        1,
        "--prescaler",
        "with --measure: sample at every N-th event (1..255)",
        type=PRESCALER,
        metavar="N",
    )
    """Sample the measurement at every N-th event occurrence."""
    host_source: HostSource | None = None
    """Where the host's command of each period comes from (None: the scenario's profiles);
    a bench test drives the setpoint, enable, controller and payload itself."""
    rearm: bool = True
    """The host re-arms a SAFE firmware (Enable = 0 for one period) by itself."""
    firmware_node: Callable[..., Any] | None = None
    """Builds the firmware node in place of the implementation's (the model's signature:
    ``node(driver, params=..., calibration=...)``): a team's own model, a changed firmware."""
    device: DeviceSlot | None = None
    """The firmware lives outside this process (a node program, a device on a bus): what
    stands in its place in the loop.  None: the firmware runs here (``firmware``), or behind
    the gateway of ``firmware_bus``."""
    plant_device: DeviceSlot | None = None
    """The plant lives outside this process (a node program, a rig's own cylinder): what
    stands in its place in the loop.  None: the plant runs here."""


@dataclass(frozen=True)
class BenchResult:
    """A run written out: what it computed (:attr:`run`) and the files :func:`run` wrote."""

    run: RunResult
    files: Artifacts

    @property
    def metrics(self) -> Metrics:
        return self.run.metrics

    @property
    def series(self) -> Series | None:
        """The per-tick signals the metrics came from."""
        return self.run.series

    @property
    def trace_path(self) -> Path | None:
        """The trace (None for a run without one)."""
        return self.run.trace_path

    @property
    def plant_note(self) -> str | None:
        """Why the plant ran in pure Python though compiled was asked for ("auto"), else None."""
        return self.run.plant_note

    @property
    def metrics_path(self) -> Path:
        return self.files.metrics_path

    @property
    def plot_paths(self) -> list[Path]:
        return self.files.plot_paths


def reference_path(opts: BenchOptions) -> BenchOptions:
    """The same run on the reference path: the pure-Python plant on python-can's ``virtual`` bus.

    What the bench ran before it was made fast; its traces and metrics are
    the default path's, byte for byte (tests/golden/test_golden.py).
    """
    return dataclasses.replace(opts, plant="pure", bus_kwargs=private_bus(interface="virtual"))


class RunInterrupted(KeyboardInterrupt):
    """Ctrl-C or SIGTERM stopped the run; what it computed (marked interrupted) is in ``result``
    (a :class:`~host.analysis.results.RunResult` from :func:`simulate`, a
    :class:`BenchResult` from :func:`run`)."""

    def __init__(self, result: Any) -> None:
        super().__init__("interrupted")
        self.result = result


class LockstepNode(Protocol):
    """What the loop calls on each node, once per tick, in the bench's order."""

    def tick(self, k: int, t: float) -> None:
        """Do tick ``k``'s work; ``t`` = k * 10 ms of simulated time."""


class DeviceSlot(Protocol):
    """The firmware's place in the loop when the firmware is not in this process."""

    def open(self, bus: can.BusABC, clock: SimClock | WallClock) -> LockstepNode:
        """Start the device behind ``bus`` (the firmware's connection); its lock-step node."""
        ...

    def reboot(self) -> None:
        """Power-cycle the device (it boots from its NVM image again)."""
        ...

    def summary(self) -> dict[str, object]:
        """The device's figures for metrics.json's ``nodes.firmware``."""
        ...

    def note_overrun(self) -> None:
        """The bench's tick started late (real time)."""
        ...

    def close(self) -> None:
        """Stop the device and release what it holds (idempotent)."""
        ...


class HostTick:
    """The host node: the tick's SETPOINT, EXPERIMENT (and EXCITATION) frames, recorded as sent."""

    def __init__(
        self,
        sender: HostSender,
        recorder: FrameRecorder,
        stamp: Callable[[float], float],
        exciter: ExcitationSender | None = None,
    ) -> None:
        self.sender = sender
        self.recorder = recorder
        self.stamp = stamp
        self.exciter = exciter

    def tick(self, k: int, t: float) -> None:
        stamp = self.stamp(t)
        self.recorder.own(self.sender.send(k, stamp), stamp)
        if self.exciter is not None:
            sent = self.exciter.send(k, stamp)
            self.recorder.own([sent] if sent is not None else [], stamp)


class PlantTick:
    """The bridge node: the plant integrated over the period, its feedback sent."""

    def __init__(self, bridge: BridgeNode, trace_note: str) -> None:
        self.bridge = bridge
        self.trace_note = trace_note

    def tick(self, k: int, t: float) -> None:
        try:
            self.bridge.tick(t)
        except PlantIntegrationError as exc:
            raise BenchError(
                f"the plant could not be integrated at t = {t:.2f} s ({exc}): check the "
                f"scenario's [plant] values; {self.trace_note}"
            ) from None


class FirmwareTick:
    """The firmware node's control task."""

    def __init__(self, firmware: FirmwareNode) -> None:
        self.firmware = firmware

    def tick(self, k: int, t: float) -> None:
        self.firmware.tick()


class RecorderTick:
    """Every frame of the tick into the trace; the firmware's state to the host's re-arm rule."""

    def __init__(
        self, recorder: FrameRecorder, sender: HostSender, stamp: Callable[[float], float]
    ) -> None:
        self.recorder = recorder
        self.sender = sender
        self.stamp = stamp

    def tick(self, k: int, t: float) -> None:
        recorder = self.recorder
        seen = len(recorder.records)
        recorder.collect(self.stamp(t), expect=EXPECTED_EACH_TICK)
        for rec in recorder.records[seen:]:  # the host re-arms a SAFE firmware
            self.sender.take_status(rec.can_id, rec.data)


class Bench:
    """A lock-step bench, open: its nodes on their buses, ticked one period at a time.

    Use as a context manager (the buses, the XCP slave and the trace are closed on the
    way out; the trace keeps its final name only if the bench was :meth:`finish`-ed).
    :meth:`tick` runs the next period, :meth:`finish` waits for pushes in flight,
    :meth:`result` computes the run's metrics from the frames recorded so far.
    """

    def __init__(self, opts: BenchOptions) -> None:
        check_boot_source(opts)
        check_measure(opts)
        self.opts = opts
        sc = self.scenario = opts.scenario
        self.clock: SimClock | WallClock = WallClock() if opts.clock == "realtime" else SimClock()
        self.bus_config = opts.bus_kwargs if opts.bus_kwargs is not None else private_bus()
        self.trace_path = (
            Path(opts.out_dir) / opts.trace_name if opts.trace_name is not None else None
        )
        self.partial = partial_trace_path(self.trace_path) if self.trace_path else None
        self.external = is_external(opts)
        if self.external:
            check_external(opts)
        # an external firmware is the C on its own processor: the model's NVM codec boots it
        self.firmware_impl = firmware_impl.get("python" if self.external else opts.firmware)
        self._mcu: EmulatedMcu | None = None
        self._mcu_figures: dict[str, Any] | None = None
        self.faults = NodeFaults(
            sc.faults if opts.faults is None else opts.faults,
            sc.seed if opts.fault_seed is None else opts.fault_seed,
            self.bus_config,
            self.clock.now,
            sc.duration_s,
        )
        self.pusher = GainPusher(lambda: self.faults.open("xcp"))
        self.k = 0
        self.finished = False
        self.deadline_misses = 0
        self.missed: list[tuple[float, float]] = []
        """Real time: (t, how late, s) of every tick that started past the tolerance."""
        self.lateness = Percentiles()
        self._changes: list[GainChange] = list(sc.gain_changes)
        self._push_threads: list[threading.Thread] = []
        self._buses: list[can.BusABC] = []
        self._writer: RecordWriter | None = None
        self._adapter: XcpAdapter | None = None
        self._daq: BenchMeasurement | None = None
        self.measurement: Measurement | None = None
        """The run's XCP DAQ measurement, once :meth:`finish` has collected it."""
        # DAQ is offered where a master may ask for it: a run that puts the slave on the bus
        # only for its own gain pushes or NVM keeps the calibration-only slave (and its traces)
        self._offer_daq = opts.xcp or bool(opts.measure)
        self._claims = contextlib.ExitStack()
        self.trace_failed: TraceWriteError | None = None
        """The trace write that failed (the run stopped there), else None."""
        self._wall0 = time.perf_counter()
        self.wall_s = 0.0
        self.recorder_queue: dict[str, int] | None = None
        """The recorder's kernel receive queue at the run's end (None: no kernel socket)."""

    # -- building ------------------------------------------------------------------------
    def __enter__(self) -> Bench:
        try:
            if self.trace_path is not None:  # one writer per output folder (host.base.outdir)
                self._claims.enter_context(claim(self.trace_path.parent))
            self._build()
        except BaseException:
            self._close()
            raise
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self._close()

    def _build(self) -> None:
        opts, sc = self.opts, self.scenario
        plant_params = PlantParams.from_mapping(dict(sc.plant))
        host_bus, plant_bus, fw_bus = (self.faults.open(n) for n in ("host", "plant", "firmware"))
        self._buses += [host_bus, plant_bus, fw_bus]
        if self.partial is not None:
            self._writer = open_record_writer(self.partial, final=self.trace_path)
        self.sender = HostSender(host_bus, sc, rearm=opts.rearm, source=opts.host_source)
        arrival: frozenset[int] = frozenset()
        if opts.clock == "realtime":  # devices on their own clock: their frames' arrival
            for slot in (opts.device, opts.plant_device):
                arrival |= getattr(slot, "sends", frozenset())
        self.recorder = FrameRecorder(
            host_bus, self._writer, arrival_ids=arrival, epoch_s=opts.epoch_s
        )
        deepen_receive_queue(host_bus, RECORDER_QUEUE_BYTES)  # the trace's frames wait there
        plant_node = self._build_plant(plant_bus, plant_params)
        self.fw_driver = PythonCanDriver(fw_bus)
        self.firmware: Any = None
        firmware_node: LockstepNode
        if opts.device is not None:
            firmware_node = opts.device.open(fw_bus, self.clock)
        elif self.external:
            cal = self._calibration()
            self._mcu, link = start_external(opts, self.firmware_impl.nvm_encode(cal.active()))
            self.firmware = ExternalFirmware(fw_bus, link, describe=describe_link(opts, self._mcu))
            if self._mcu is None:  # the emulated MCU was booted from the scenario's set here
                self.firmware.firmware_gains = check_external_gains(link, sc)
            self.firmware.start()
            firmware_node = self.firmware
        else:
            firmware_node = FirmwareTick(self._boot_firmware())
        if opts.measure:
            self._start_measurement()
        exciter = (
            ExcitationSender(host_bus, opts.excitation) if opts.excitation is not None else None
        )
        self.nodes: list[LockstepNode] = [
            HostTick(self.sender, self.recorder, self._stamp, exciter),
            plant_node,
            firmware_node,
            *([self._daq] if self._daq is not None else []),
            RecorderTick(self.recorder, self.sender, self._stamp),
        ]
        if self.clock.realtime:  # tick 0 now, on the 10 ms grid node programs keep
            self.clock.restart(align_s=dbc.PERIOD_S)  # type: ignore[union-attr]
        self._wall0 = time.perf_counter()

    def _build_plant(self, bus: can.BusABC, params: PlantParams) -> LockstepNode:
        """The plant and its bridge node here, or the plant's slot (``plant_device``)."""
        opts, sc = self.opts, self.scenario
        self.plant: Any = None
        self.bridge: Any = None
        if opts.plant_device is not None:
            return opts.plant_device.open(bus, self.clock)
        self.plant = (
            opts.plant_model
            if opts.plant_model is not None
            else Plant(params, implementation=opts.plant)
        )
        self.bridge = BridgeNode(
            bus,
            self.plant,
            payload_kg=sc.payload_at,
            scenario_hash=scenario_hash(sc),
            io_params=params,
        )
        return PlantTick(self.bridge, f"the run's trace so far is in {self.partial}")

    def _boot_firmware(self) -> Any:
        """Build the in-process firmware node (and its XCP slave) from its boot pages; the node
        (the model's FirmwareNode or the C's)."""
        opts = self.opts
        cal = self._calibration()
        build = opts.firmware_node if opts.firmware_node is not None else self.firmware_impl.node
        self.firmware = build(self.fw_driver, params=cal.active(), calibration=cal)
        if opts.xcp or self._changes or opts.nvm_path is not None or opts.measure:
            firmware = self.firmware
            self._adapter = XcpAdapter(
                self.firmware_impl.xcp_slave(
                    cal, ticks=lambda: firmware.ticks, daq=self._offer_daq
                ),
                open_bus(self.bus_config),
                nvm_path=opts.nvm_path,
                encode=self.firmware_impl.nvm_encode,
            )
            self._adapter.start()
        return self.firmware

    def reboot_firmware(self) -> None:
        """Power-cycle the firmware between two ticks: RAM lost, it boots from its NVM image
        (or the scenario's gains) again, with a fresh XCP slave; the bus stays as it is."""
        if self.opts.device is not None:
            self.opts.device.reboot()
            return
        if self._mcu is not None:  # the emulated MCU: a board reset, the link opened again
            self.firmware.pause()
            # the emulated MCU's link is python-can's slcan bus (EmulatedMcu.bus_config)
            self._mcu.reset(cast("slcanBus", self.firmware.gateway.device))
            self.firmware.resume()
            return
        if self.external:
            raise BenchError("an external firmware is power-cycled on its own link, not here")
        if self._adapter is not None:
            self._adapter.stop()
            self._adapter = None
        self.fw_driver.receive()  # frames queued for the old node die with its RAM
        self._boot_firmware()
        for node in self.nodes:
            if isinstance(node, FirmwareTick):
                node.firmware = self.firmware

    def _start_measurement(self) -> None:
        """The XCP DAQ node (``--measure``) after the firmware's tick, on the slave here."""
        opts = self.opts
        if self._adapter is None:
            raise UsageError("--measure needs the firmware in the bench's process (model or c)")
        self._daq = BenchMeasurement(
            opts.measure,
            prescaler=opts.measure_prescaler,
            open_bus=lambda: open_bus(self.bus_config),
            adapter=self._adapter,
            node=self.firmware,
            sample=self.firmware_impl.sample,
            stamp=self._stamp,
            journal=Path(opts.out_dir) / journal_path(Path(MF4_NAME)) if opts.out_dir else None,
            epoch_s=opts.epoch_s,
            catch_up=not self.clock.realtime,
        )
        self._daq.start()

    @property
    def daq_node(self) -> BenchMeasurement | None:
        """The ``--measure`` node (:class:`~host.bench.measure.BenchMeasurement`), None without."""
        return self._daq

    def _calibration(self) -> Any:
        """The pages the firmware boots with (the model's Calibration or the C's)."""
        fw, opts = self.firmware_impl, self.opts
        if opts.nvm_path is not None:
            return fw.load_calibration(opts.nvm_path)
        return fw.calibration(initial_params(self.scenario))

    def stamp(self, t: float) -> float:
        """The timestamp of a frame sent at tick time ``t`` (:meth:`_stamp`)."""
        return self._stamp(t)

    def _stamp(self, t: float) -> float:
        """A frame's timestamp: the tick's simulated time, or (real time) the wall time
        from the run's start at which the host sent or recorded it; both from the epoch."""
        return self.opts.epoch_s + (self.clock.now() if self.clock.realtime else t)

    @property
    def daq(self) -> BenchMeasurement | None:
        """The run's XCP DAQ (``--measure``), once started (a live view reads its samples)."""
        return self._daq

    # -- running -------------------------------------------------------------------------
    @property
    def done(self) -> bool:
        """Every tick of the scenario has run."""
        return self.k >= self.scenario.n_ticks

    def tick(self) -> None:
        """Run the next tick: keep time, apply a scheduled gain change, tick every node."""
        k = self.k
        t = k * dbc.PERIOD_S
        self._keep_time(t)
        pending = self._gain_change(k, t)
        for node in self.nodes:
            node.tick(k, t)
        if pending is not None:
            self.pusher.confirm(pending)
        self.k = k + 1

    def _keep_time(self, t: float) -> None:
        late = self.clock.wait_until(t)
        if self.clock.realtime:
            self.lateness.add(late)
            if late > OVERRUN_TOLERANCE_S:
                self.deadline_misses += 1
                self.missed.append((t, late))
                if self.opts.device is not None:
                    self.opts.device.note_overrun()
                elif not isinstance(self.firmware, ExternalFirmware):  # lock-step only anyway
                    self.firmware.note_overrun()

    def _gain_change(self, k: int, t: float) -> PendingPush | None:
        """A change due at this tick: staged to commit at it (lock-step), or pushed beside."""
        changes = self._changes
        if not changes or changes[0].t_s > t + 1e-9:
            return None
        change = changes.pop(0)
        if not self.clock.realtime:
            return self.pusher.stage(change, k, t)  # commits at this very tick
        thread = threading.Thread(
            target=self.pusher.push, args=(change, k, t), name="gain-push", daemon=True
        )
        thread.start()
        self._push_threads.append(thread)
        return None

    def finish(self) -> None:
        """The run is over (complete, or interrupted between two ticks): pushes joined, and the
        trace is the run's (it takes its final name when the bench closes)."""
        for thread in self._push_threads:
            thread.join()
        if self._daq is not None:
            self.measurement = self._daq.finish(epoch_s=self.opts.epoch_s)
        self.wall_s = time.perf_counter() - self._wall0
        # what the kernel dropped before the recorder read it (the bus is still open here)
        self.recorder_queue = receive_queue(self.recorder.bus)
        self.finished = True

    def _close(self) -> None:
        """Everything closed whatever fails on the way (a full disk: the trace's last write);
        the trace takes its final name only if the run finished and it was written whole."""
        try:
            for slot in (self.opts.device, self.opts.plant_device):
                if slot is not None:
                    slot.close()
            if self._daq is not None:
                self._daq.close()
            if self._adapter is not None:
                self._adapter.stop()
            if isinstance(getattr(self, "firmware", None), ExternalFirmware):
                self.firmware.stop()
                with contextlib.suppress(can.CanError, OSError):  # a link already gone
                    self.firmware.gateway.device.shutdown()
            if self._mcu is not None:
                if self.finished and self._mcu.alive():
                    self._mcu_figures = self._mcu.figures().as_dict()
                self._mcu.stop()
            if self._writer is not None:
                try:
                    self._writer.stop()
                except TraceWriteError as exc:
                    self.trace_failed = self.trace_failed or exc
                if self.finished and self.trace_failed is None:
                    self._keep_trace()
        finally:
            for bus in self._buses:
                bus.shutdown()
            self._claims.close()

    def _keep_trace(self) -> None:
        """The partial trace renamed to its final name (it is this run's, for its metrics)."""
        if self.partial is not None and self.trace_path is not None:
            try:
                os.replace(self.partial, self.trace_path)
            except OSError as exc:
                raise StorageError(
                    f"cannot rename {self.partial} to {self.trace_path.name}: {exc.strerror or exc}"
                ) from None

    # -- the result ----------------------------------------------------------------------
    def node_counters(self) -> dict[str, object]:
        """Each node's own counters, for metrics.json's ``nodes``."""
        bridge, sender, recorder = self.bridge, self.sender, self.recorder
        plant_slot, device = self.opts.plant_device, self.opts.device
        return {
            "plant": (
                plant_slot.summary()
                if plant_slot is not None
                else {
                    "implementation": self.plant.implementation,
                    "commands_used": bridge.commands_used,
                    "rejected": dict(bridge.rejected),
                    "valve_timeouts": bridge.timeouts,
                    "dropped": dict(bridge.dropped),
                }
            ),
            "firmware": (
                device.summary()
                if device is not None
                else {**self.firmware.summary(), "mcu": self._mcu_figures}
                if isinstance(self.firmware, ExternalFirmware)
                else {
                    **firmware_summary(self.firmware, self.fw_driver),
                    **(
                        {"daq_dtos_sent": self._adapter.dtos_sent}
                        if self._adapter is not None and self._offer_daq
                        else {}
                    ),
                }
            ),
            "host": {
                "setpoints_sent": sender.sent,
                "send_errors": sender.send_errors,
                "late_frames": recorder.late_frames,
                "receive_queue": self.recorder_queue,
                "rearms": sender.rearms,
                "rearm_retries": sender.rearm_retries,
            },
        }

    def result(self, *, interrupted: bool = False, trace_error: str | None = None) -> RunResult:
        """The run's metrics from the frames recorded so far (its first ``k`` ticks);
        ``trace_error``: why the trace file does not hold them all."""
        sc, opts = self.scenario, self.opts
        timing = (
            {
                "bench": {
                    "period_error_ms": self.lateness.summary(),
                    "overruns": self.deadline_misses,
                }
            }
            if self.clock.realtime
            else None
        )
        extra: dict[str, Any] = {"engine": "bus"}
        if self.faults.specs:
            extra["faults"] = self.faults.report()
        if opts.warnings:
            extra["warnings"] = list(opts.warnings)
        if self.measurement is not None:
            extra["measurement"] = self.measurement.summary(
                bitrate=int((opts.bus_kwargs or {}).get("bitrate") or DEFAULT_BITRATE),
                records=self.recorder.records,
            )
        m, series = results.assemble(
            sc.replace(reference=sc.reference[: self.k]) if interrupted else sc,
            self.recorder.records,
            clock=opts.clock,
            processes=False,
            wall_s=self.wall_s,
            nodes=self.node_counters(),
            timing=timing,
            deadline_misses=self.deadline_misses,
            gain_changes=self.pusher.log,
            interrupted=interrupted,
            t0=opts.epoch_s,
            extra=extra or None,
            trace_error=trace_error,
        )
        note = getattr(self.plant, "implementation_note", None)
        return RunResult(
            m,
            series,
            self.trace_path,
            note,
            records=self.recorder.records,
            t0=opts.epoch_s,
            measurement=self.measurement,
        )


def simulate(opts: BenchOptions) -> RunResult:
    """Run ``opts.scenario`` on the lock-step bench; its result, nothing written but the trace.

    Ctrl-C and SIGTERM end the run after the tick in progress (or at the first tick, if
    they come while the nodes start): the trace is closed complete and the result, marked
    interrupted, comes in :class:`RunInterrupted`.
    A trace write that fails (a full disk) ends the run at that tick: the result, marked
    interrupted and saying what the trace holds, comes in :class:`TraceFailed` (the trace
    keeps its partial name).
    """
    n = opts.scenario.n_ticks
    with stop_on_signals(StopFlag()) as stop, Bench(opts) as bench:
        try:
            while not bench.done:
                bench.tick()
                if opts.progress is not None and (bench.k % 100 == 0 or bench.done):
                    opts.progress(bench.k, n)
                if stop:
                    break
        except TraceWriteError as exc:  # the run cannot go on logging: it stops here
            bench.trace_failed = exc
        bench.finish()
    failed = bench.trace_failed
    if failed is not None:
        why = trace_failure(failed, bench.k)
        raise TraceFailed(f"{failed.path}: {why}", bench.result(interrupted=True, trace_error=why))
    result = bench.result(interrupted=bool(stop))
    if stop:
        raise RunInterrupted(result)
    return result


class TraceFailed(StorageError):
    """The trace could not be written to the end; ``result`` is what the run computed."""

    def __init__(self, message: str, result: RunResult) -> None:
        super().__init__(message)
        self.result = result


def trace_failure(exc: TraceWriteError, ticks: int) -> str:
    """One line: where the trace stopped, why, and what its file holds."""
    held = (
        f"the first {exc.frames_written} frames"
        if exc.frames_written is not None
        else "at most the frames before it"
    )
    return (
        f"the trace could not be written past {ticks * dbc.PERIOD_S:.2f} s ({exc.why}): "
        f"the run stopped there and its file holds {held}"
    )


def run(opts: BenchOptions) -> BenchResult:
    """``pneubench run``: :func:`simulate`, then metrics.json and the plots in ``opts.out_dir``.

    The folder is held from before the trace's first frame to after the plots
    (:func:`host.base.outdir.claim`): a second run into it fails at once, writing nothing.
    """
    with claim(Path(opts.out_dir)):
        try:
            result = simulate(opts)
        except RunInterrupted as stopped:
            raise RunInterrupted(_written(stopped.result, opts)) from None
        except TraceFailed as failed:
            raise _after_trace_failure(failed, opts) from None
        return _written(result, opts)


def _after_trace_failure(failed: TraceFailed, opts: BenchOptions) -> StorageError:
    """metrics.json of what was run, if it can be written (then the partial trace takes the
    final name: the folder is this run's, and says it is incomplete); the one line to tell."""
    out = Path(opts.out_dir)
    try:
        files = write_artifacts(failed.result, out, plots=False)
    except StorageError as exc:
        return StorageError(f"{failed}; metrics.json could not be written either ({exc})")
    trace = failed.result.trace_path
    kept = ""
    if trace is not None:
        try:
            os.replace(partial_trace_path(trace), trace)
            kept = f"; kept as {trace.name}"
        except OSError:
            pass
    return StorageError(f"{failed}{kept}; {files.metrics_path} says what was run and written")


def _written(result: RunResult, opts: BenchOptions) -> BenchResult:
    return BenchResult(result, write_artifacts(result, Path(opts.out_dir), plots=opts.plots))


def check_measure(opts: BenchOptions, *, timing_task: bool = False) -> None:
    """``--measure`` holds the firmware's one XCP session: no scheduled gain pushes beside it.

    ``timing_task``: the firmware runs its 1 s timing task (a node process on a timer).
    """
    if not opts.measure:
        return
    if not timing_task and is_external(opts):
        raise UsageError(
            "--measure in lock-step needs the bench's own firmware (--firmware python or c): "
            "an external firmware in lock-step runs the calibration-only slave"
        )
    if opts.scenario.gain_changes:
        raise UsageError(
            "--measure keeps the firmware's XCP session for the whole run, and the "
            f"scenario's {len(opts.scenario.gain_changes)} gain change(s) each need a "
            "session of their own (XCP on CAN has one master at a time): run them apart"
        )
    if not 1 <= opts.measure_prescaler <= 255:
        raise UsageError(f"--prescaler must be 1..255, got {opts.measure_prescaler}")
    check_variables(opts.measure, timing_task=timing_task)


def check_boot_source(opts: BenchOptions) -> None:
    """The firmware boots from its NVM image or from the scenario's [gains], not both."""
    if opts.nvm_path is not None and opts.scenario.gains:
        raise UsageError(
            "--nvm boots the firmware from its NVM image; the scenario's [gains] "
            "would be ignored: use one or the other"
        )


def partial_trace_path(trace_path: Path) -> Path:
    """Where a run writes its trace until it has finished: ``trace.partial.blf``.

    A finished (or interrupted) run renames it to ``trace_path``; a run that
    fails leaves it beside an earlier run's trace, which stays untouched.
    """
    return trace_path.with_name(f"{trace_path.stem}.partial{trace_path.suffix}")


def is_external(opts: BenchOptions) -> bool:
    """The firmware is a device on a link of its own (the emulated MCU, or a board)."""
    return opts.firmware == "qemu" or opts.firmware_bus is not None


def check_external(opts: BenchOptions) -> None:
    """What a lock-step run against an external firmware cannot do, refused before it starts."""
    if opts.clock != "lockstep":
        raise UsageError(
            "an external firmware keeps real time on its own timer: run it with --processes "
            "(lock-step here waits for its answer each period)"
        )
    refusal = frame_trigger_refusal(opts.scenario.faults if opts.faults is None else opts.faults)
    if refusal is not None:
        raise UsageError(f"{refusal}: run it without that fault")
    if opts.firmware == "qemu" and opts.firmware_bus is not None:
        raise UsageError("--firmware qemu starts its own emulated MCU: drop the firmware bus")
    if opts.firmware_bus is not None and opts.nvm_path is not None:
        raise UsageError("an external firmware boots from its own NVM: drop --nvm")


class ExternalGainsCheck(TypedDict, total=False):
    """The external firmware's active set against the scenario's: ``checked`` and ``why``
    (it could not be read), or ``checked``, ``match`` and the parameters that differ."""

    checked: bool
    why: str
    match: bool
    differs: list[str]


def check_external_gains(link: can.BusABC, sc: Scenario) -> ExternalGainsCheck:
    """The external firmware's active set read over XCP on its own link, before the gateway
    starts (so these frames stay out of the trace), against the scenario's starting set.

    The session takes a GET_SEED: the firmware's later seeds (a gain change's unlock) are
    then one further on than a freshly booted firmware's, in the trace's XCP frames only.
    """
    want = initial_params(sc)
    try:
        active = read_active(link)
    except (OSError, ValueError) as exc:
        return {"checked": False, "why": str(exc)}
    finally:
        link.set_filters(None)  # pyxcp leaves its own (the XCP answers only) on the bus
    differs = [k for k, v in want.as_dict().items() if active.as_dict()[k] != v]
    return {"checked": True, "match": not differs, "differs": differs}


def start_external(opts: BenchOptions, boot_image: bytes) -> tuple[EmulatedMcu | None, can.BusABC]:
    """The emulated MCU for this run (booted from the scenario's set, or from --nvm) and its
    link, or the link to the external firmware the options name."""
    mcu = None
    config = opts.firmware_bus
    if opts.firmware == "qemu":
        mcu = EmulatedMcu(
            trigger="frame",
            nvm=opts.nvm_path,
            boot_image=None if opts.nvm_path is not None else boot_image,
        ).start()
        config = mcu.bus_config()
    try:
        return mcu, open_bus(config)
    except BaseException:
        if mcu is not None:
            mcu.stop()
        raise


def describe_link(opts: BenchOptions, mcu: EmulatedMcu | None) -> str:
    if mcu is not None:
        return f"the emulated MCU on {mcu.channel}"
    cfg = opts.firmware_bus or {}
    return f"the firmware on -i {cfg.get('interface')} -c {cfg.get('channel')}"
