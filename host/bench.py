"""The bench: plant, firmware and host nodes on one CAN bus, in one process.

Every node opens its own bus connection through python-can (by default an
in-process ``virtual`` channel of its own; any python-can configuration
otherwise), exactly as separate ECUs share a bus.  Each 10 ms tick runs the
nodes in a fixed order::

    host      sends SETPOINT (r_k, enable, controller, trial start)
    plant     takes VALVE_COMMAND u_{k-1}, integrates [t_{k-1}, t_k] with it
              held, sends PLANT_FEEDBACK y(t_k)
    firmware  takes the newest valid y and r, computes u_k, sends
              VALVE_COMMAND and CONTROLLER_STATUS
    host      logs every frame of the tick

so the command computed from ``y(t_k)`` is applied from ``t_k`` on, as with
an MCU whose control task runs right after the position sample arrives.

Two clocks (see :mod:`host.clock`): lock-step simulated time (frames carry
simulated timestamps, the trace shows the 10 ms cycle exactly) and real
time (absolute deadlines, late ticks counted as deadline misses).
"""

from __future__ import annotations

import os
import signal
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

import dbc
from firmware_model import e2e
from firmware_model.calibration import Calibration
from firmware_model.node import REJ_NAMES, STATE_NAMES, FirmwareNode
from firmware_model.xcp_slave import XcpSlave
from host import metrics as metrics_mod
from host.clock import SimClock, WallClock
from host.firmware_hal import PythonCanDriver
from host.jsonfile import write_json
from host.scenario import CONTROLLERS, PERIOD_S, GainChange, Scenario, initial_params
from host.trace import Record, open_writer, to_message
from host.xcp_adapter import XcpAdapter, load_calibration
from sim_bridge.node import BridgeNode
from sim_bridge.params import PlantParams
from sim_bridge.plant import Plant

DEADLINE_TOLERANCE_S = 0.002
"""A real-time tick that starts more than this after its deadline is a miss."""


@dataclass
class BenchOptions:
    scenario: Scenario
    out_dir: Path
    trace_name: str = "trace.blf"
    clock: str = "lockstep"
    bus_kwargs: dict[str, Any] | None = None
    """Keyword arguments for ``can.Bus`` per node; None: a private virtual channel."""
    plots: bool = True
    progress: Callable[[int, int], None] | None = None
    xcp: bool = False
    """Put the firmware's XCP slave on the bus even without scheduled gain changes."""
    nvm_path: Path | None = None
    """Firmware NVM image: loaded at start (missing/corrupt: defaults + fault), STORE target."""


@dataclass
class BenchResult:
    metrics: dict[str, Any]
    trace_path: Path
    metrics_path: Path
    plot_paths: list[Path] = field(default_factory=list)


def open_bus(bus_kwargs: dict[str, Any] | None, channel: str) -> can.BusABC:
    """One node's bus connection: python-can configuration, or a virtual channel."""
    if bus_kwargs is None:
        return can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    return can.Bus(**bus_kwargs)


class HostNode:
    """Sends the scenario's setpoints and logs every frame on the bus.

    ``writer`` None: nothing is logged (a host process beside ``pneubench log``).
    """

    def __init__(self, bus: can.BusABC, scenario: Scenario,
                 writer: can.Listener | None) -> None:
        self.bus = bus
        self.scenario = scenario
        self.writer = writer
        self._msg = dbc.load().get_message_by_frame_id(dbc.SETPOINT_ID)
        self._controller = CONTROLLERS[scenario.controller]
        self._trial_starts = set(scenario.trial_starts)
        self._counter = 0
        self.records: list[Record] = []
        self.late_frames = 0
        self.send_errors = 0

    def send_setpoint(self, k: int, t_s: float, *, enable: bool = True) -> None:
        data = bytearray(self._msg.encode({
            "Crc": 0, "AliveCounter": 0, "Enable": int(enable),
            "TrialStart": int(k in self._trial_starts),
            "ControllerSelect": self._controller,
            "PositionSetpoint": self.scenario.reference[k],
        }, strict=False))
        e2e.protect(dbc.SETPOINT_ID, data, self._counter)
        self._counter = (self._counter + 1) & 0x0F
        msg = can.Message(timestamp=t_s, arbitration_id=dbc.SETPOINT_ID, data=data,
                          is_extended_id=False)
        try:
            self.bus.send(msg)
        except can.CanError:
            self.send_errors += 1
            return
        self._log(Record(t_s, dbc.SETPOINT_ID, bytes(data)), is_rx=False)

    def collect(self, t_s: float, *, expect: tuple[int, ...] = ()) -> None:
        """Log the frames received since the last call, stamped ``t_s``.

        Expected ids not seen count as late.
        """
        seen: set[int] = set()
        while True:
            msg = self.bus.recv(timeout=0)
            if msg is None:
                break
            if msg.is_error_frame:
                continue
            seen.add(msg.arbitration_id)
            self._log(Record(t_s, msg.arbitration_id, bytes(msg.data)), is_rx=True)
        self.late_frames += sum(1 for i in expect if i not in seen)

    def _log(self, rec: Record, *, is_rx: bool) -> None:
        if self.writer is None:
            return
        self.records.append(rec)
        self.writer.on_message_received(to_message(rec, is_rx=is_rx))


@contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """SIGTERM ends the run like Ctrl-C: the trace is closed, nothing logged is lost."""
    def handler(signum: int, frame: object) -> None:
        raise KeyboardInterrupt
    try:
        previous = signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def run(opts: BenchOptions) -> BenchResult:
    """Run a scenario on the bench; write the trace, metrics.json and plots."""
    sc = opts.scenario
    out = Path(opts.out_dir)
    trace_path = out / opts.trace_name
    plant_params = PlantParams.from_mapping(dict(sc.plant))
    params = initial_params(sc)
    clock = WallClock() if opts.clock == "realtime" else SimClock()
    channel = f"pneubench-{os.getpid()}-{uuid.uuid4().hex[:8]}"

    check_boot_source(opts)
    cal = (load_calibration(opts.nvm_path) if opts.nvm_path is not None
           else Calibration(params))
    use_xcp = opts.xcp or bool(sc.gain_changes) or opts.nvm_path is not None
    changes = list(sc.gain_changes)
    change_log: list[dict[str, Any]] = []
    pushers: list[threading.Thread] = []

    buses: list[can.BusABC] = []
    writer = None
    adapter = None
    try:
        host_bus, plant_bus, fw_bus = (open_bus(opts.bus_kwargs, channel) for _ in range(3))
        buses += [host_bus, plant_bus, fw_bus]
        writer = open_writer(trace_path)
        host = HostNode(host_bus, sc, writer)
        bridge = BridgeNode(plant_bus, Plant(plant_params), payload_kg=sc.payload_at)
        firmware = FirmwareNode(PythonCanDriver(fw_bus), params=cal.active(), calibration=cal)
        if use_xcp:
            adapter = XcpAdapter(XcpSlave(cal), open_bus(opts.bus_kwargs, channel),
                                 nvm_path=opts.nvm_path)
            adapter.start()
        deadline_misses = 0
        lateness: list[float] = []
        wall0 = time.perf_counter()
        expect = (dbc.PLANT_FEEDBACK_ID, dbc.VALVE_COMMAND_ID, dbc.CONTROLLER_STATUS_ID)
        with _sigterm_as_interrupt():
            for k in range(sc.n_ticks):
                t = k * PERIOD_S
                late = clock.wait_until(t)
                if clock.realtime:
                    lateness.append(late)
                    if late > DEADLINE_TOLERANCE_S:
                        deadline_misses += 1
                        firmware.note_overrun()
                def tick(k: int = k, t: float = t) -> None:
                    # lock-step frames carry the tick's simulated time; real-time frames
                    # the run-relative wall time at which the host logged them
                    host.send_setpoint(k, clock.now() if clock.realtime else t)
                    bridge.tick(t)
                    firmware.tick()
                    host.collect(clock.now() if clock.realtime else t, expect=expect)

                change = changes.pop(0) if changes and changes[0].t_s <= t + 1e-9 else None
                if change is not None and not clock.realtime:
                    # the push runs tick k itself: the commit's tick
                    change_log.append(
                        push_gain_change(opts.bus_kwargs, channel, change, k, t, tick))
                else:
                    if change is not None:
                        # real time: the push runs beside the ticking nodes, as another tool
                        pusher = threading.Thread(
                            target=lambda c=change, k=k, t=t: change_log.append(
                                push_gain_change(opts.bus_kwargs, channel, c, k, t, None)),
                            name="gain-push", daemon=True)
                        pusher.start()
                        pushers.append(pusher)
                    tick()
                if opts.progress is not None and (k % 100 == 99 or k == sc.n_ticks - 1):
                    opts.progress(k + 1, sc.n_ticks)
            for pusher in pushers:
                pusher.join()
        wall = time.perf_counter() - wall0
    finally:
        if adapter is not None:
            adapter.stop()
        if writer is not None:
            writer.stop()
        for bus in buses:
            bus.shutdown()

    records = host.records
    m: dict[str, Any] = {"scenario": sc.name}
    series = metrics_mod.decode(records)
    m.update(metrics_mod.compute(records, series))
    m["controller"] = sc.controller
    m["clock"] = opts.clock
    m["wall_time_s"] = round(wall, 4)
    m["realtime_factor"] = round(m["sim_time_s"] / wall, 2) if wall > 0 else None
    m["deadline_misses"] = deadline_misses
    m["late_frames"] = host.late_frames
    if change_log:
        m["gain_changes"] = change_log
    if lateness:
        srt = sorted(lateness)
        m["tick_lateness_s"] = {
            "p50": round(srt[len(srt) // 2], 6),
            "p99": round(srt[min(len(srt) - 1, int(0.99 * len(srt)))], 6),
            "max": round(srt[-1], 6),
        }
    m["nodes"] = {
        "sim_bridge": {
            "commands_used": bridge.commands_used,
            "rejected": dict(bridge.rejected),
            "valve_timeouts": bridge.timeouts,
        },
        "firmware": firmware_summary(firmware),
    }
    metrics_path = out / "metrics.json"
    write_json(metrics_path, m)
    plots = []
    if opts.plots:
        plots = plot_results(series, m, sc, out, title=f"{sc.name}: {sc.controller}")
    return BenchResult(m, trace_path, metrics_path, plots)


def check_boot_source(opts: BenchOptions) -> None:
    """The firmware boots from its NVM image or from the scenario's [gains], not both."""
    if opts.nvm_path is not None and opts.scenario.gains:
        raise ValueError("--nvm boots the firmware from its NVM image; the scenario's [gains] "
                         "would be ignored: use one or the other")


def plot_results(series: metrics_mod.Series, m: dict[str, Any], sc: Scenario, out: Path, *,
                 title: str) -> list[Path]:
    """``tracking.png`` with the payload profile, and ``learning.png`` if there were trials."""
    from host.plots import plot_run, plot_trials

    plots = plot_run(series, out, title=title, payload=list(sc.payload))
    return plots + plot_trials(m.get("trials", []), out, title=title)


def push_gain_change(bus_kwargs: dict[str, Any] | None, channel: str, change: GainChange, k: int,
                t: float, tick: Callable[[], None] | None) -> dict[str, Any]:
    """Push one scheduled gain change over XCP, as an engineer's tool would.

    The master gets its own bus connection (pyxcp reads it from its own
    thread).  In lock-step, ``tick`` runs tick ``k`` from inside the push, so
    the commit takes effect exactly at that tick; a rejected set changes
    nothing and is recorded with the firmware's reason.
    """
    from host.gains import GainsRejected, push

    entry: dict[str, Any] = {"t_s": round(t, 6), "tick": k,
                             "gains_raw": dict(change.gains)}
    bus = open_bus(bus_kwargs, channel)
    try:
        result = push(bus, change.gains, tick=tick)
        entry["applied"] = True
        entry["written"] = list(result.written)
    except GainsRejected as exc:
        entry["applied"] = False
        entry["rejected"] = str(exc)
        if tick is not None:
            tick()
    finally:
        bus.shutdown()
    return entry


def firmware_summary(node: FirmwareNode) -> dict[str, Any]:
    """The firmware node's state and counters, as plain data for metrics.json."""
    return {
        "state": STATE_NAMES[node.state],
        "fault_flags": node.fault_flags,
        "rejected": {r: n for r, n in zip(REJ_NAMES, node.rejections, strict=True) if n},
        "timeouts": node.timeout_count,
        "overruns": node.overrun_count,
        "ignored_frames": node.ignored_frames,
        "tx_failures": node.tx_failures,
    }


