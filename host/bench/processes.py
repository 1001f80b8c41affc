"""``pneubench run --processes``: every node its own process on the wall clock.

The run starts a bus server (``pneubench bus-server --port 0``, waiting for
its URL) unless python-can options or configuration already name a bus, in
which case every node joins that bus.  Then it starts ``pneubench log``
(the run's trace), ``pneubench plant``, ``pneubench firmware`` and
``pneubench host`` together, with scenario time 0 (the epoch) on the 10 ms
grid ``startup_s`` ahead, and waits for every ``ready``.

The host sends its first setpoint at the epoch and exits after the last;
the plant and the firmware stop by themselves in the scenario's last period
(``--until``).  Then the logger is stopped with SIGTERM (it drains, so it
has every frame), then the bus server.  SIGINT or SIGTERM to the run stops
every node with SIGTERM at once.
Each node writes its figures to ``nodes/NAME.json``; the metrics are then
computed from the trace exactly as for the in-process bench, plus each
node's timing.  ``kill`` entries SIGKILL a node at a scenario time, to see
the others detect the silence.

The nodes get the bus as python-can configuration in their environment
(``CAN_CONFIG``), so they open it as ``can.Bus()`` would.

The nodes never outlive the run: each gets the run's pid in its environment
(:data:`host.nodes.realtime.PARENT_PID_ENV`) and asks the kernel for a SIGTERM
when that parent dies (:func:`host.nodes.realtime.die_with_parent`:
PR_SET_PDEATHSIG, or a parent watch), so a SIGKILLed run still has its
logger close the trace.  They share one process group of their own.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import can

import dbc
from dbc import PERIOD_S
from dbc.codec import codec
from host.analysis import results
from host.analysis.artifacts import write_artifacts
from host.analysis.results import RunResult
from host.analysis.trace import Record, read
from host.bench.lockstep import BenchOptions, BenchResult, RunInterrupted, check_boot_source
from host.errors import BenchError, UsageError
from host.interfaces.inprocess import IN_PROCESS_INTERFACES
from host.jsonfile import read_json
from host.nodes.calibrator import GainPusher
from host.nodes.log import DRAIN_MAX_S
from host.nodes.realtime import PARENT_PID_ENV, Percentiles, StopFlag, stop_on_signals
from host.scenario import freeze

NODES = ("log", "plant", "firmware", "host")
KILLABLE = ("plant", "firmware", "host")
READY_TIMEOUT_S = 20.0
"""A node that has not printed ``ready`` by then fails the run (its stderr is shown)."""
STOP_TIMEOUT_S = 10.0
END_GRACE_S = 2.0
"""How long the plant and firmware get to stop by themselves at the scenario's end."""
ENV_KEYS = ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG")


@dataclass
class ProcessOptions:
    trigger: str = "timer"
    kills: list[tuple[str, float]] = field(default_factory=list)
    """(node, scenario time s): SIGKILL that node then."""
    config_context: str | None = None
    startup_s: float = 5.0
    """Time allowed for every node to start before scenario time 0 (each is a Python process
    importing python-can, cantools and numpy: 1.5-2.5 s on a 2-core machine at load 2-3)."""
    announce_bus: bool = True
    """Say on stderr which bus the nodes share (to join it with `pneubench gains`, a monitor)."""
    stop: StopFlag | None = None
    """Set it to stop the run as SIGINT would (a caller that runs it off the main thread, where
    no signal reaches it: the live page's Stop)."""
    on_bus: Callable[[dict[str, Any]], None] | None = None
    """Called with the bus's python-can configuration once it is known, before any node
    starts (the live view joins the bus as a node of its own)."""
    pusher: GainPusher | None = None
    """Pushes made beside the run by its caller (the live page's calibration): their entries
    join the host's scheduled ones in metrics.json's ``gain_changes``."""


def self_command(*args: str) -> list[str]:
    """``pneubench ARGS`` as a child process of this interpreter.

    ``-P``: the child's working directory is not put first on its import path,
    so a child started inside a source checkout imports the installed package
    (whose ``firmware_c`` holds the compiled C), not the checkout's sources.
    """
    return [sys.executable, "-P", "-m", "host", *args]


def resolve_bus(bus_kwargs: dict[str, Any] | None, context: str | None) -> dict[str, Any] | None:
    """The bus every node joins: the options or python-can's configuration; None if neither."""
    given = {k: v for k, v in (bus_kwargs or {}).items() if k != "config_context"}
    try:
        config = dict(can.util.load_config(config=given, context=context))
    except can.CanInterfaceNotImplementedError:
        if given:
            raise UsageError(f"the CAN bus options {given} name no usable interface") from None
        return None
    if config.get("interface") in IN_PROCESS_INTERFACES:
        raise UsageError(
            f"interface {config['interface']!r} lives inside one process; --processes needs a "
            "bus shared between processes (remote, socketcan), or no bus options "
            "to start its own server"
        )
    try:
        json.dumps(config)
    except TypeError as exc:
        raise UsageError(f"the bus configuration cannot be passed to the nodes: {exc}") from None
    return config


class _Child:
    """One node process: its command, stdout reader (``ready``, final JSON), and log files.

    ``group``: the process group to join (0: start a new one, the run's first
    child's).  The run's children share one group, apart from the terminal's
    (so a Ctrl-C reaches the run, which stops them in order) and apart from
    the run itself: ``kill -TERM -- -PGID`` stops them all.
    """

    def __init__(
        self, name: str, argv: list[str], env: dict[str, str], out_dir: Path, *, group: int = 0
    ) -> None:
        self.name = name
        self.err_path = out_dir / f"{name}.err"
        self._err = open(self.err_path, "wb")  # noqa: SIM115 - closed in close()
        self.proc = subprocess.Popen(
            argv, stdout=subprocess.PIPE, stderr=self._err, env=env, process_group=group
        )
        self.ready = threading.Event()
        self.lines: list[str] = []
        self.killed = False
        self._reader = threading.Thread(
            target=self._read, args=(self.proc.stdout,), daemon=True, name=f"{name}-stdout"
        )
        self._reader.start()

    def _read(self, stream: IO[bytes] | None) -> None:
        assert stream is not None
        for raw in stream:
            line = raw.decode(errors="replace").rstrip("\n")
            self.lines.append(line)
            self.ready.set()
        self.ready.set()  # EOF: wake a waiter; it checks whether the child is alive

    def first_line(self) -> str:
        return self.lines[0] if self.lines else ""

    def wait_ready(self, timeout: float) -> None:
        if not self.ready.wait(timeout) or self.proc.poll() is not None and not self.lines:
            self.stop(signal.SIGKILL)
            raise BenchError(f"node {self.name} did not start: {self.last_error()}")

    def last_error(self) -> str:
        self._err.flush()
        try:
            lines = [ln for ln in self.err_path.read_text(errors="replace").splitlines() if ln]
        except OSError:
            lines = []
        return lines[-1] if lines else f"exit status {self.proc.poll()}"

    def send(self, signum: int) -> None:
        if self.proc.poll() is None:
            try:
                self.proc.send_signal(signum)
            except ProcessLookupError:
                pass

    def stop(self, signum: int = signal.SIGTERM, timeout: float = STOP_TIMEOUT_S) -> int:
        self.send(signum)
        try:
            rc = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            rc = self.proc.wait()
        self._reader.join(timeout=1.0)
        return rc

    def close(self) -> None:
        self._err.close()


def run_processes(
    opts: BenchOptions, popts: ProcessOptions, *, progress: Callable[[int, int], None] | None = None
) -> BenchResult:
    """Run the scenario with one process per node; write the trace, metrics.json and plots."""
    sc = opts.scenario
    progress = progress if progress is not None else opts.progress
    check_boot_source(opts)
    if sc.faults or opts.faults:
        raise UsageError(
            "faults are injected on the in-process bench's connections: run without "
            "--processes (a node process takes them as -i faulty, see docs/faults.md)"
        )
    if opts.firmware == "qemu" and popts.trigger != "timer":
        raise UsageError(
            "the emulated MCU's frame trigger is lock-step (a tick per position frame, no "
            "timer): run it without --processes; in real time it ticks on its SysTick"
        )
    if opts.firmware_bus is not None:
        raise UsageError(
            "--processes starts the firmware's node itself; an external firmware on its own "
            "link runs lock-step (without --processes), or joins the run's bus through "
            "`pneubench firmware --target qemu --bridge`"
        )
    for node, t in popts.kills:
        if node not in KILLABLE:
            raise UsageError(f"--kill: unknown node {node!r}; one of {', '.join(KILLABLE)}")
        if not 0 <= t < sc.duration_s:
            raise UsageError(
                f"--kill {node}@{t:g}: the time must be within the scenario "
                f"(0..{sc.duration_s:g} s)"
            )
    out = Path(opts.out_dir)
    node_dir = out / "nodes"
    node_dir.mkdir(parents=True, exist_ok=True)
    if opts.trace_name is None:
        raise UsageError("a process run always writes its trace (the log node's file)")
    trace_path = out / opts.trace_name
    scenario_arg = str(freeze(sc, node_dir / "scenario.json"))
    bus = resolve_bus(opts.bus_kwargs, popts.config_context)

    env = {k: v for k, v in os.environ.items() if not k.startswith(ENV_KEYS)}
    env["PYTHONUNBUFFERED"] = "1"
    env[PARENT_PID_ENV] = str(os.getpid())  # each child dies with the run (die_with_parent)
    children: dict[str, _Child] = {}
    group = 0  # the children's process group: the first child's pid
    stop = popts.stop if popts.stop is not None else StopFlag()
    server: _Child | None = None
    kills_done: list[dict[str, Any]] = []
    epoch = math.nan
    t_wall0 = time.perf_counter()
    try:
        with stop_on_signals(stop):
            if bus is None:
                server = _Child(
                    "bus-server", self_command("bus-server", "--port", "0"), env, node_dir
                )
                group = server.proc.pid
                server.wait_ready(READY_TIMEOUT_S)
                bus = {"interface": "remote", "channel": server.first_line()}
            env["CAN_CONFIG"] = json.dumps(bus)
            if popts.on_bus is not None:
                popts.on_bus(dict(bus))
            if popts.announce_bus:
                print(
                    f"bus: -i {bus.get('interface')} -c {bus.get('channel')}",
                    file=sys.stderr,
                    flush=True,
                )

            def start(name: str, *args: str) -> _Child:
                nonlocal group
                child = _Child(
                    name,
                    self_command(name, *args, "--stats", str(node_dir / f"{name}.json")),
                    env,
                    node_dir,
                    group=group,
                )
                group = group or child.proc.pid
                children[name] = child
                return child

            # scenario time 0 on the 10 ms grid, far enough ahead for every node to start
            epoch = _grid(time.time() + popts.startup_s)
            fw_args = ["--trigger", popts.trigger]
            fw_args += (
                ["--target", "qemu", "--bridge"]  # the emulated MCU on its own SysTick
                if opts.firmware == "qemu"
                else ["--impl", opts.firmware]
            )
            fw_args += (
                ["--nvm", str(opts.nvm_path)]
                if opts.nvm_path is not None
                else ["--scenario", scenario_arg]
            )
            # the plant and firmware stop by themselves in the scenario's last period,
            # so that neither sees the other fall silent at the end
            until = f"{epoch + sc.n_ticks * PERIOD_S:.3f}"
            start("log", str(trace_path))
            start("plant", "--scenario", scenario_arg, "--epoch", f"{epoch:.2f}", "--until", until)
            start("firmware", *fw_args, "--until", until)
            host = start("host", "--scenario", scenario_arg, "--epoch", f"{epoch:.2f}")
            for child in children.values():
                child.wait_ready(READY_TIMEOUT_S)
            if time.time() > epoch - PERIOD_S:
                raise BenchError(
                    f"the nodes took longer than {popts.startup_s:g} s to start; "
                    "give them more with --startup-s"
                )
            _wait_host(host, epoch, sc.n_ticks, stop, popts.kills, children, kills_done, progress)
            for name in ("plant", "firmware"):
                if not (stop or children[name].killed):
                    _wait_exit(children[name], END_GRACE_S)
    finally:
        for name in ("host", "plant", "firmware"):
            if name in children:
                children[name].send(signal.SIGTERM)
        for name in ("host", "plant", "firmware", "log"):
            if name in children:
                children[name].stop(
                    timeout=DRAIN_MAX_S + STOP_TIMEOUT_S if name == "log" else STOP_TIMEOUT_S
                )
        if server is not None:
            server.stop()
            server.close()
        for child in children.values():
            child.close()
    if popts.pusher is not None:
        popts.pusher.wait_idle()  # a push in flight as the run ended: its entry counts
    wall = time.perf_counter() - t_wall0

    stats = {name: read_json(node_dir / f"{name}.json") for name in NODES}
    records = _window(read(trace_path), epoch, sc.duration_s)
    timing_series = TimingSeries()
    host_stats = stats["host"] or {}
    m, series = results.assemble(
        sc,
        records,
        clock="realtime",
        processes=True,
        wall_s=wall,
        nodes=stats,
        timing=_timing(stats, records, timing_series),
        # tick 0 anchored on the plant's samples, as `pneubench report` anchors the same trace.
        # On the epoch (measured, load 1) the positions came 2.7 ms into their tick (99 % by
        # 3.4 ms, the latest 4.8) and the firmware's commands 5.7 ms, past the rounding point:
        # a position 2.3 ms late fell into the next tick, and run and report disagreed
        t0=None,
        deadline_misses=sum((s or {}).get("overruns", 0) for s in stats.values()),
        interrupted=bool(stop) or host_stats.get("stopped_by") != "done",
        gain_changes=sorted(
            [*(host_stats.get("gain_changes") or []), *(popts.pusher.log if popts.pusher else [])],
            key=lambda g: g["t_s"],
        ),
        kills=kills_done,
        extra={
            **({"warnings": list(opts.warnings)} if opts.warnings else {}),
            "firmware_trigger": popts.trigger,
            "bus": (
                {k: v for k, v in bus.items() if k in ("interface", "channel")} if bus else None
            ),
        },
    )
    run = RunResult(
        m,
        series,
        trace_path,
        timing_samples=(timing_series.round_trip, timing_series.feedback_phase),
        records=records,
        t0=series.t0 if series is not None else epoch,
    )
    result = BenchResult(run, write_artifacts(run, out, plots=opts.plots))
    if stop:
        raise RunInterrupted(result)
    return result


def _grid(t: float) -> float:
    return math.ceil(t / PERIOD_S) * PERIOD_S


def _wait_host(
    host: _Child,
    epoch: float,
    n_ticks: int,
    stop: StopFlag,
    kills: list[tuple[str, float]],
    children: dict[str, _Child],
    kills_done: list[dict[str, Any]],
    progress: Callable[[int, int], None] | None,
) -> None:
    """Wait for the host to finish its scenario; SIGKILL nodes on schedule; report progress."""
    pending = sorted(kills, key=lambda kt: kt[1])
    end_t = n_ticks * PERIOD_S
    while not stop:
        try:
            host.proc.wait(timeout=0.05)
            # a killed host: the others run on to the scenario's end, seeing its silence
            if not host.killed or time.time() - epoch >= end_t:
                break
        except subprocess.TimeoutExpired:
            pass
        t = time.time() - epoch
        while pending and t >= pending[0][1]:
            name, t_kill = pending.pop(0)
            child = children[name]
            child.send(signal.SIGKILL)
            child.killed = True
            kills_done.append({"node": name, "t_s": round(t, 3), "scheduled_t_s": t_kill})
        if progress is not None:
            progress(min(max(int(t / PERIOD_S), 0), n_ticks), n_ticks)
    if progress is not None and not stop:
        progress(n_ticks, n_ticks)


def _wait_exit(child: _Child, timeout: float) -> None:
    try:
        child.proc.wait(timeout)
    except subprocess.TimeoutExpired:
        pass  # stopped with SIGTERM below


WINDOW_LEAD_S = 0.005
"""Frames of tick k lie in [t_k - 5 ms, t_k + 5 ms): the host's setpoint at -3 ms included."""


def _window(records: list[Record], epoch: float, duration_s: float) -> list[Record]:
    """The scenario's frames, timestamps made relative to its epoch (pre-roll dropped)."""
    lo, hi = -WINDOW_LEAD_S, duration_s - WINDOW_LEAD_S
    out = []
    for r in records:
        t = r.t_s - epoch
        if lo <= t < hi:
            out.append(Record(t, r.can_id, r.data))
    return out


@dataclass
class TimingSeries:
    """Per-period timing seen in the trace, for ``timing.png`` (times in s from the epoch)."""

    round_trip: list[tuple[float, float]] = field(default_factory=list)
    """(t, PLANT_FEEDBACK to the next VALVE_COMMAND, s)."""
    feedback_phase: list[tuple[float, float]] = field(default_factory=list)
    """(t, PLANT_FEEDBACK's stamp after its 10 ms grid point, s)."""


def _timing(
    stats: dict[str, dict[str, Any] | None],
    records: list[Record],
    series: TimingSeries | None = None,
) -> dict[str, Any]:
    """Each node's period error, overruns, latencies and late/missing frames, and the bus's view.

    ``records``: the scenario's frames (:func:`_window`).

    ``bus_reply_latency_ms``: PLANT_FEEDBACK to the next VALVE_COMMAND as the
    trace's timestamps show them (a bus analyser's view), within the scenario.
    ``firmware_reported``: what the firmware itself sent in CONTROLLER_TIMING
    (the worst window figures, and its late/missing counts at the end).
    """
    bus_latency = Percentiles()
    fb_t: float | None = None
    reported: dict[str, Any] = {"frames": 0}
    timing_codec = codec(dbc.CONTROLLER_TIMING_ID)
    for r in records:
        if r.can_id == dbc.CONTROLLER_TIMING_ID and len(r.data) == timing_codec.length:
            sig = timing_codec.decode(r.data)
            reported["frames"] += 1
            for name in ("PeriodErrorP99", "PeriodErrorMax", "ReplyLatencyP99"):
                key = f"worst_{name}_ms"
                reported[key] = max(reported.get(key, 0.0), round(sig[name] * 1e3, 3))
            reported["late_frames"] = int(sig["LateFrames"])
            reported["missing_frames"] = int(sig["MissingFrames"])
        elif r.can_id == dbc.PLANT_FEEDBACK_ID:
            fb_t = r.t_s
            if series is not None:
                series.feedback_phase.append((r.t_s, r.t_s - round(r.t_s / PERIOD_S) * PERIOD_S))
        elif r.can_id == dbc.VALVE_COMMAND_ID and fb_t is not None:
            bus_latency.add(r.t_s - fb_t)
            if series is not None:
                series.round_trip.append((fb_t, r.t_s - fb_t))
            fb_t = None
    keys = (
        "period_error_ms",
        "overruns",
        "skipped_periods",
        "reply_latency_ms",
        "missing_commands",
        "late_commands",
        "missing_feedback",
        "late_feedback",
        "missing_status",
        "late_status",
        "watchdog_ticks",
        "rearms",
    )
    out: dict[str, Any] = {}
    for name, s in stats.items():
        if s is None:
            out[name] = None
            continue
        out[name] = {k: s[k] for k in keys if k in s}
    out["bus_reply_latency_ms"] = bus_latency.summary()
    out["firmware_reported"] = reported
    return out
