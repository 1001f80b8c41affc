"""``pneubench run --processes``: every node its own process on the wall clock.

The run starts a bus server (``pneubench bus-server --port 0``, waiting for
its URL) unless python-can options or configuration already name a bus, in
which case every node joins that bus.  Then it starts ``pneubench log``
(the run's trace), ``pneubench plant``, ``pneubench firmware`` and
``pneubench host`` together and waits for every ``ready`` (however long a
busy machine takes to import them, up to ``ready_timeout_s``); only then is
scenario time 0 (the epoch) fixed, on the 10 ms grid ``startup_s`` ahead,
and sent to each node in its start line (``--wait-start``).

Each node process (and the bus server) asks the OS for real-time scheduling
after its start-up (``ProcessOptions.sched``, :mod:`host.nodes.sched`); what
each got is kept in its figures, and the run says it in one line
(metrics.json's ``scheduling``).  Every late frame and every missed deadline
is attributed to the side that missed (:mod:`host.analysis.lateness`), from
the nodes' event logs and the trace (metrics.json's ``timing``).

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
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, cast

import can

import dbc
from dbc import PERIOD_S
from dbc.codec import codec
from host.analysis import metrics, results
from host.analysis.artifacts import write_artifacts
from host.analysis.measurement import DEFAULT_BITRATE, MF4_NAME, Measurement
from host.analysis.results import RunResult
from host.analysis.trace import Record, read
from host.base.argtypes import STARTUP, TIME_SCALE
from host.base.errors import BenchError, UsageError
from host.base.jsonfile import read_json
from host.base.options import check_options, option
from host.base.outdir import claim
from host.bench import lateness
from host.bench.lockstep import (
    BenchOptions,
    BenchResult,
    RunInterrupted,
    check_boot_source,
    check_measure,
)
from host.gains.journal import journal_path
from host.interfaces.inprocess import IN_PROCESS_INTERFACES
from host.nodes.calibrator import GainPusher
from host.nodes.log import DRAIN_MAX_S
from host.nodes.measure import START_LEAD_S
from host.nodes.realtime import (
    PARENT_PID_ENV,
    Percentiles,
    StopFlag,
    events_path,
    read_events,
    stop_on_signals,
)
from host.nodes.sched import SchedRequest, kernel_preemption
from host.scenarios.scenario import freeze

NODES = ("log", "plant", "firmware", "host")
"""The nodes every run starts (``measure`` joins them with ``--measure``)."""
KILLABLE = ("plant", "firmware", "host", "measure")
"""Nodes ``--kill`` may SIGKILL (``measure``: the DAQ master of a ``--measure`` run)."""
READY_TIMEOUT_S = 90.0
"""A node that has not printed ``ready`` by then fails the run (its stderr is shown): a
bound on a hang, not on a busy machine (four nodes importing python-can, cantools and
numpy at once took 3-20 s at a load average of 10-13 on 2 cores)."""
STOP_TIMEOUT_S = 10.0
END_GRACE_S = 2.0
"""How long the plant and firmware get to stop by themselves at the scenario's end."""
MEASURE_STARTUP_S = 3.0
"""Start-up time added with ``--measure``: the DAQ master process connects, reads the active
set and sets its lists up before it says ``ready`` (2-4 s at load 10 on 2 cores)."""
ENV_KEYS = ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG")


@dataclass
class ProcessOptions:
    trigger: str = option(
        "timer",
        "--trigger",
        "firmware control step: on its own 100 Hz timer or on each position frame's arrival",
        choices=("timer", "frame"),
    )
    kills: list[tuple[str, float]] = field(default_factory=list)
    """(node, scenario time s): SIGKILL that node then."""
    config_context: str | None = None
    startup_s: float = option(
        1.0,
        "--startup-s",
        "time from the node processes' start-up to scenario time 0, after the last of them "
        "said 'ready'",
        type=STARTUP,
        metavar="S",
    )
    """Scenario time 0 is this long after the last node said ``ready`` (the plant's feedback
    reaches the firmware, which is READY by the host's first setpoint)."""
    ready_timeout_s: float = READY_TIMEOUT_S
    sched: SchedRequest = field(default_factory=SchedRequest)
    """What every node process and the bus server ask the OS for (``--sched`` ...)."""
    announce_bus: bool = True
    """Say on stderr which bus the nodes share (to join it with `pneubench gains`, a monitor)."""
    time_scale: float = option(
        1.0,
        "--time-scale",
        "wall seconds per second of scenario time on every node (1: real time): each 10 ms "
        "period lasts F times as long, for a machine too slow to keep the 10 ms grid (an "
        "emulated one); the metrics stay in scenario time",
        type=TIME_SCALE,
        metavar="F",
    )
    """Wall seconds per second of scenario time for every node (``--time-scale``): 1 is real
    time; more for a machine too slow for the 10 ms grid (the socketcan VM runs with 4)."""
    stop: StopFlag | None = None
    """Set it to stop the run as SIGINT would (a caller that runs it off the main thread, where
    no signal reaches it: the live page's Stop)."""
    on_bus: Callable[[dict[str, object]], None] | None = None
    """Called with the bus's python-can configuration once it is known, before any node
    starts (the live view joins the bus as a node of its own)."""
    pusher: GainPusher | None = None
    """Pushes made beside the run by its caller (the live page's calibration): their entries
    join the host's scheduled ones in metrics.json's ``gain_changes``."""

    def __post_init__(self) -> None:
        check_options(self)


def self_command(*args: str) -> list[str]:
    """``pneubench ARGS`` as a child process of this interpreter.

    ``-P``: the child's working directory is not put first on its import path,
    so a child started inside a source checkout imports the installed package
    (whose ``firmware_c`` holds the compiled C), not the checkout's sources.
    """
    return [sys.executable, "-P", "-m", "host", *args]


def resolve_bus(
    bus_kwargs: Mapping[str, object] | None, context: str | None
) -> dict[str, object] | None:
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
        self,
        name: str,
        argv: list[str],
        env: dict[str, str],
        out_dir: Path,
        *,
        group: int = 0,
        stdin: bool = False,
    ) -> None:
        self.name = name
        self.err_path = out_dir / f"{name}.err"
        self._err = open(self.err_path, "wb")  # noqa: SIM115 - closed in close()
        self.started = time.monotonic()
        self.ready_s: float | None = None
        self.proc = subprocess.Popen(
            argv,
            stdin=subprocess.PIPE if stdin else subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=self._err,
            env=env,
            process_group=group,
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
            if self.ready_s is None:
                self.ready_s = time.monotonic() - self.started
            self.ready.set()
        self.ready.set()  # EOF: wake a waiter; it checks whether the child is alive

    def first_line(self) -> str:
        return self.lines[0] if self.lines else ""

    def wait_ready(self, timeout: float) -> None:
        """Until the first line, ``timeout`` s from the child's start; BenchError (one line,
        saying how long, how busy the machine was, and ``--startup-s``) if it is not ready by
        then (it is killed) or exits first (its last stderr line)."""
        left = max(timeout - (time.monotonic() - self.started), 0.0)
        if not self.ready.wait(left):
            self.stop(signal.SIGKILL)
            raise BenchError(
                f"node {self.name} did not start within {timeout:g} s (load average "
                f"{_load()}): {self.last_error()}; give the nodes more time with --startup-s"
            )
        # no line at all means its stdout closed first: it exited (or is exiting) unready,
        # whether or not it has been reaped yet
        if not self.lines:
            self.stop(signal.SIGKILL)
            raise BenchError(f"node {self.name} did not start: {self.last_error()}")

    def send_line(self, line: str) -> None:
        """One line to the child's stdin (its start line)."""
        assert self.proc.stdin is not None
        try:
            self.proc.stdin.write(line.encode() + b"\n")
            self.proc.stdin.flush()
        except (BrokenPipeError, OSError):
            pass  # it died: its exit and stderr say why

    def last_error(self) -> str:
        return last_error(self._err, self.err_path, self.proc)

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
        if self.proc.stdin is not None:
            try:
                self.proc.stdin.close()
            except OSError:
                pass
        # its stdout once the reader has read it to the end (a run left the pipe to the
        # collector: "unclosed file <_io.BufferedReader>"); never under a reader still in it
        if self.proc.stdout is not None and not self._reader.is_alive():
            self.proc.stdout.close()
        self._err.close()


def _steal_s() -> float | None:
    """The machine's steal time so far (s, all CPUs; ``/proc/stat``), None where unknown."""
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
        return int(fields[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


def last_error(
    err: IO[bytes], err_path: Path, proc: subprocess.Popen[bytes] | subprocess.Popen[str]
) -> str:
    """A child's last stderr line (``err``, the file ``err_path`` it writes), else its exit
    status."""
    err.flush()
    try:
        lines = [ln for ln in err_path.read_text(errors="replace").splitlines() if ln]
    except OSError:
        lines = []
    return lines[-1] if lines else f"exit status {proc.poll()}"


def _load() -> str:
    """The 1, 5 and 15 min load averages, for a message about a busy machine."""
    return ", ".join(f"{x:.1f}" for x in os.getloadavg())


def run_processes(
    opts: BenchOptions, popts: ProcessOptions, *, progress: Callable[[int, int], None] | None = None
) -> BenchResult:
    """Run the scenario with one process per node; write the trace, metrics.json and plots.

    The output folder is held for the whole run (:func:`host.base.outdir.claim`).
    """
    with claim(Path(opts.out_dir)):
        return _run_processes(opts, popts, progress=progress)


def _run_processes(
    opts: BenchOptions, popts: ProcessOptions, *, progress: Callable[[int, int], None] | None
) -> BenchResult:
    sc = opts.scenario
    progress = progress if progress is not None else opts.progress
    _check(opts, popts)
    out = Path(opts.out_dir)
    node_dir, trace_path = _node_dir(opts, out)
    scenario_arg = str(freeze(sc, node_dir / "scenario.json"))
    bus = resolve_bus(opts.bus_kwargs, popts.config_context)
    nodes = _Nodes(_node_env(), node_dir, popts)
    stop = popts.stop if popts.stop is not None else StopFlag()
    kills_done: list[dict[str, Any]] = []
    epoch = math.nan
    t_wall0 = time.perf_counter()
    try:
        with stop_on_signals(stop):
            bus = nodes.bus(bus)
            _start_nodes(nodes, opts, popts, scenario_arg, trace_path)
            nodes.wait_ready()
            epoch = _start_clock(nodes, opts, popts)
            children = nodes.children
            host = children["host"]
            _wait_host(
                host,
                epoch,
                popts.time_scale,
                sc.n_ticks,
                stop,
                popts.kills,
                children,
                kills_done,
                progress,
            )
            for name in ("plant", "firmware", "measure"):
                if name in children and not (stop or children[name].killed):
                    _wait_exit(children[name], END_GRACE_S)
    finally:
        nodes.stop_all()
    if popts.pusher is not None:
        popts.pusher.wait_idle()  # a push in flight as the run ended: its entry counts
    wall = time.perf_counter() - t_wall0
    run = _result(opts, popts, nodes, bus, epoch, wall, trace_path, stop, kills_done)
    result = BenchResult(run, write_artifacts(run, out, plots=opts.plots))
    if stop:
        raise RunInterrupted(result)
    return result


def _node_dir(opts: BenchOptions, out: Path) -> tuple[Path, Path]:
    """``out/nodes`` made and cleared of an earlier run's files, and the trace's path."""
    node_dir = out / "nodes"
    node_dir.mkdir(parents=True, exist_ok=True)
    for stale in [*node_dir.glob("*.events.jsonl"), node_dir / "bus-server.json"]:
        stale.unlink(missing_ok=True)  # an earlier run's, in the same --out
    if opts.trace_name is None:
        raise UsageError("a process run always writes its trace (the log node's file)")
    return node_dir, out / opts.trace_name


def _node_env() -> dict[str, str]:
    """The node processes' environment: this one's, without the bench's own settings."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(ENV_KEYS)}
    env["PYTHONUNBUFFERED"] = "1"
    env[PARENT_PID_ENV] = str(os.getpid())  # each child dies with the run (die_with_parent)
    return env


def _start_nodes(
    nodes: _Nodes, opts: BenchOptions, popts: ProcessOptions, scenario_arg: str, trace_path: Path
) -> None:
    """Start the log, plant, firmware, DAQ master (with --measure) and host processes."""
    clock_args = ["--time-scale", f"{popts.time_scale:g}"]
    fw_args = ["--trigger", popts.trigger]
    fw_args += (
        ["--target", "qemu", "--bridge"]  # the emulated MCU on its own SysTick
        if opts.firmware == "qemu"
        else ["--impl", opts.firmware, *clock_args]
    )
    fw_args += (
        ["--nvm", str(opts.nvm_path)] if opts.nvm_path is not None else ["--scenario", scenario_arg]
    )
    nodes.start("log", str(trace_path))
    nodes.start("plant", "--scenario", scenario_arg, *clock_args, waits=True)
    nodes.start("firmware", *fw_args, waits=True)
    if opts.measure:
        names = ",".join(m.name for m in opts.measure)
        prescaler = str(opts.measure_prescaler)
        mf4 = str(Path(opts.out_dir) / MF4_NAME)
        nodes.start("measure", names, "--out", mf4, "--prescaler", prescaler, waits=True)
    # no gains check: this runner boots the firmware itself, from the same frozen
    # scenario (or --nvm), and an XCP session near the epoch would disturb the loop
    nodes.start("host", "--scenario", scenario_arg, "--no-gains-check", *clock_args, waits=True)


def _start_clock(nodes: _Nodes, opts: BenchOptions, popts: ProcessOptions) -> float:
    """Tell every node when scenario time 0 is (and when to stop); returns that epoch.

    Scenario time 0 falls on the (scaled) 10 ms grid, once every node is up (the DAQ master
    then connects and sets its lists up before it).  The plant and firmware stop by
    themselves in the scenario's last period, so that neither sees the other fall silent at
    the end; the DAQ master after the firmware's last tick (phase 3 ms).
    """
    scale = popts.time_scale
    lead = popts.startup_s + (MEASURE_STARTUP_S if opts.measure else 0.0)
    epoch = _grid(time.time() + lead, PERIOD_S * scale)
    end = epoch + opts.scenario.n_ticks * PERIOD_S * scale
    for name in ("plant", "firmware"):
        nodes.children[name].send_line(f"start {epoch:.3f} {end:.3f}")
    if opts.measure:
        nodes.children["measure"].send_line(f"start {epoch:.3f} {end - START_LEAD_S:.3f}")
    nodes.children["host"].send_line(f"start {epoch:.3f} -")
    return epoch


def _check(opts: BenchOptions, popts: ProcessOptions) -> None:
    """Refuse what a process run cannot do, before anything starts."""
    sc = opts.scenario
    check_boot_source(opts)
    check_measure(opts, timing_task=True)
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
    if opts.firmware == "qemu" and popts.time_scale != 1.0:
        raise UsageError(
            "the emulated MCU keeps its own 10 ms SysTick: --time-scale runs the host's "
            "firmware (--firmware python or c) only"
        )
    if opts.measure and popts.time_scale != 1.0:
        raise UsageError(
            "--measure samples the firmware's 10 ms task on the wall clock: run it without "
            "--time-scale"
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
        if node == "measure" and not opts.measure:
            raise UsageError("--kill measure@T: the run has no DAQ master (--measure NAMES)")
        if not 0 <= t < sc.duration_s:
            raise UsageError(
                f"--kill {node}@{t:g}: the time must be within the scenario "
                f"(0..{sc.duration_s:g} s)"
            )


class _Nodes:
    """The run's child processes: the bus server, then the nodes in one process group."""

    def __init__(self, env: dict[str, str], node_dir: Path, popts: ProcessOptions) -> None:
        self.env = env
        self.node_dir = node_dir
        self.popts = popts
        self.children: dict[str, _Child] = {}
        self.server: _Child | None = None
        self.group = 0  # the children's process group: the first child's pid
        self._steal0 = _steal_s()
        self._steal1: float | None = None

    def bus(self, bus: dict[str, object] | None) -> dict[str, object]:
        """The bus every node joins: ``bus``, or a bus server started here."""
        if bus is None:
            stats = self.node_dir / "bus-server.json"
            # one priority above the nodes: every frame of every node passes through it
            relay = self.popts.sched.above()
            argv = self_command("bus-server", "--port", "0", "--stats", str(stats), *relay.args())
            self.server = _Child("bus-server", argv, self.env, self.node_dir)
            self.group = self.server.proc.pid
            self.server.wait_ready(self.popts.ready_timeout_s + self.popts.startup_s)
            bus = {"interface": "remote", "channel": self.server.first_line()}
        self.env["CAN_CONFIG"] = json.dumps(bus)
        if self.popts.on_bus is not None:
            self.popts.on_bus(dict(bus))
        if self.popts.announce_bus:
            print(
                f"bus: -i {bus.get('interface')} -c {bus.get('channel')}",
                file=sys.stderr,
                flush=True,
            )
        return bus

    def start(self, name: str, *args: str, waits: bool = False) -> _Child:
        """Start node ``name``; ``waits``: it takes its epoch from a start line.

        The logger asks one real-time priority below the nodes: it has no deadline (the
        trace's stamps are the relay's), and must not keep a node from its own.
        """
        sched = self.popts.sched.above(-1) if name == "log" else self.popts.sched
        argv = [*args, "--stats", str(self.node_dir / f"{name}.json"), *sched.args()]
        if waits:
            argv.append("--wait-start")
        child = _Child(
            name, self_command(name, *argv), self.env, self.node_dir, group=self.group, stdin=waits
        )
        self.group = self.group or child.proc.pid
        self.children[name] = child
        return child

    def wait_ready(self) -> None:
        for child in self.children.values():
            child.wait_ready(self.popts.ready_timeout_s + self.popts.startup_s)

    def server_figures(self) -> dict[str, object] | None:
        """The bus server's grant and its threads' waits (None: no server of the run's own)."""
        if self.server is None:
            return None
        return read_json(self.node_dir / "bus-server.json")

    def start_up(self) -> dict[str, float | None]:
        """Seconds from each process's start to its ``ready`` (a busy machine shows here)."""
        out = {name: c.ready_s for name, c in self.children.items()}
        if self.server is not None:
            out["bus-server"] = self.server.ready_s
        return {k: round(v, 2) if v is not None else None for k, v in out.items()}

    def steal_s(self) -> float | None:
        """CPU time the hypervisor took from this machine while the nodes ran (s)."""
        if self._steal0 is None or self._steal1 is None:
            return None
        return round(self._steal1 - self._steal0, 2)

    def stop_all(self) -> None:
        """SIGTERM to every node, the logger last (it drains), then the bus server."""
        self._steal1 = _steal_s()
        children = self.children
        for name in ("host", "plant", "firmware", "measure"):
            if name in children:
                children[name].send(signal.SIGTERM)
        for name in ("host", "plant", "firmware", "measure", "log"):
            if name in children:
                children[name].stop(
                    timeout=DRAIN_MAX_S + STOP_TIMEOUT_S if name == "log" else STOP_TIMEOUT_S
                )
        if self.server is not None:
            self.server.stop()
            self.server.close()
        for child in children.values():
            child.close()


def _result(
    opts: BenchOptions,
    popts: ProcessOptions,
    nodes: _Nodes,
    bus: dict[str, Any] | None,
    epoch: float,
    wall: float,
    trace_path: Path,
    stop: StopFlag,
    kills_done: list[dict[str, Any]],
) -> RunResult:
    """The run's metrics from the trace, the nodes' figures and their event logs."""
    sc = opts.scenario
    node_dir = nodes.node_dir
    stats = {name: read_json(node_dir / f"{name}.json") for name in NODES}
    events = {name: read_events(events_path(node_dir / f"{name}.json")) for name in NODES}
    server = nodes.server_figures()
    whole = _scenario_time(read(trace_path), epoch, popts.time_scale)
    records = _window(whole, sc.duration_s)
    judged, t0 = _experiment_of(whole, records)
    if opts.measure:
        stats["measure"] = read_json(node_dir / "measure.json")
    out = Path(opts.out_dir)
    measured = _measurement(opts, out, stats, stats.get("measure"))
    timing_series = TimingSeries()
    host_stats = stats["host"] or {}
    timing = _timing(stats, records, timing_series, popts.time_scale)
    found = lateness.attribute(
        stats,
        events,
        records,
        epoch=epoch,
        duration_s=sc.duration_s,
        trigger=popts.trigger,
        kills=kills_done,
    )
    timing.update(found.timing())
    for name in NODES:
        if timing.get(name) is not None:
            timing[name].update(found.per_node(name))
    scheduling = lateness.scheduling_note(stats, server)
    m, series = results.assemble(
        sc,
        judged,
        clock="realtime",
        processes=True,
        wall_s=wall,
        nodes=stats,
        timing=timing,
        t0=t0,
        deadline_misses=found.deadline_misses,
        interrupted=bool(stop) or host_stats.get("stopped_by") != "done",
        gain_changes=sorted(
            [
                # the host node's pushes, as its stats file lists them (JSON objects)
                *cast("list[dict[str, object]]", host_stats.get("gain_changes") or []),
                *(popts.pusher.log if popts.pusher else []),
            ],
            key=lambda g: cast(float, g["t_s"]),  # a gain change's time (GainChangeRecord)
        ),
        kills=kills_done,
        extra=_extra(opts, popts, nodes, bus, measured, records, scheduling),
    )
    return RunResult(
        m,
        series,
        trace_path,
        timing_samples=(timing_series.round_trip, timing_series.feedback_phase),
        records=records,
        t0=series.t0 if series is not None else epoch,
        measurement=measured,
        measurement_path=(out / MF4_NAME) if measured is not None and measured.groups else None,
        records_epoch_s=epoch,
    )


def _extra(
    opts: BenchOptions,
    popts: ProcessOptions,
    nodes: _Nodes,
    bus: dict[str, Any] | None,
    measured: Measurement | None,
    records: list[Record],
    scheduling: lateness.SchedulingNote,
) -> dict[str, Any]:
    """What metrics.json says of a process run beyond the trace: its clock, bus, measurement,
    scheduling, start-up and the machine it ran on."""
    return {
        **({"warnings": list(opts.warnings)} if opts.warnings else {}),
        "time_scale": popts.time_scale,
        "firmware_trigger": popts.trigger,
        "bus": ({k: v for k, v in bus.items() if k in ("interface", "channel")} if bus else None),
        **(
            {
                "measurement": measured.summary(
                    bitrate=int((bus or {}).get("bitrate") or DEFAULT_BITRATE),
                    records=records,
                )
            }
            if measured is not None
            else {}
        ),
        "scheduling": scheduling,
        "start_up_s": nodes.start_up(),
        "load_average": [round(x, 2) for x in os.getloadavg()],
        "machine": {
            "steal_s": nodes.steal_s(),
            "cpus": os.cpu_count(),
            "kernel_preemption": kernel_preemption(),
        },
    }


def _measurement(
    opts: BenchOptions,
    out: Path,
    stats: dict[str, dict[str, Any] | None],
    measure_stats: dict[str, Any] | None,
) -> Measurement | None:
    """The ``measure`` node's MF4, with the DTOs the firmware sent and the master decoded.

    A node killed before it wrote the file left its journal: the samples it holds are
    recovered (the MF4 written from them, the measurement marked cut).  A measurement asked
    for and not written at all is a :class:`Measurement` without groups: its problems say so.
    """
    if not opts.measure:
        return None
    path = out / MF4_NAME
    fw = stats.get("firmware") or {}
    sent = fw.get("daq_dtos_sent")
    received = (measure_stats or {}).get("dtos_received")
    if not path.exists():
        journal = journal_path(path)
        if not journal.exists():
            return Measurement(0.0, [], dtos_sent=sent, dtos_received=received or 0)
        # the node was killed before it wrote the MF4: its samples so far, from its journal
        measured = Measurement.from_journal(journal)
        measured.dtos_sent = sent
        measured.duration_s = opts.scenario.duration_s
        measured.write_mf4(path)
        return measured
    measured = Measurement.read_mf4(path)
    measured.dtos_sent = sent
    measured.dtos_received = received
    measured.duration_s = opts.scenario.duration_s
    return measured


def _grid(t: float, period_s: float = PERIOD_S) -> float:
    return math.ceil(t / period_s) * period_s


def _wait_host(
    host: _Child,
    epoch: float,
    scale: float,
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
            if not host.killed or (time.time() - epoch) / scale >= end_t:
                break
        except subprocess.TimeoutExpired:
            pass
        t = (time.time() - epoch) / scale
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


def _experiment_of(whole: list[Record], records: list[Record]) -> tuple[list[Record], float | None]:
    """The frames the run's metrics are judged on, and its tick 0 (None: from those frames).

    ``whole``: the trace in scenario time (:func:`_scenario_time`); ``records``: its
    scenario's frames (:func:`_window`).

    Tick 0 is anchored on the plant's samples, as `pneubench report` anchors the same trace.
    On the epoch (measured, load 1) the positions came 2.7 ms into their tick (99 % by
    3.4 ms, the latest 4.8) and the firmware's commands 5.7 ms, past the rounding point: a
    position 2.3 ms late fell into the next tick, and run and report disagreed.  The anchor
    is taken over the whole trace, pre-roll included, as the report of that trace (or of a
    candump log of the bus) takes it: taken over the scenario's frames alone it moved by
    the pre-roll's share of the median, and in a disturbed run (the VM's tier, a stall at
    the start) 4 SETPOINTs near a tick's edge fell into other ticks than the report's.
    Without EXPERIMENT frames (the host never ran) the whole trace has no grid of its own:
    then the scenario's frames alone (``records``, :func:`_window`).
    """
    if not any(r.can_id == dbc.EXPERIMENT_ID for r in whole):
        return records, None
    return whole, metrics.experiment_window(whole)[0]


WINDOW_LEAD_S = 0.005
"""Frames of tick k lie in [t_k - 5 ms, t_k + 5 ms): the host's setpoint at -3 ms included."""


def _scenario_time(records: list[Record], epoch: float, scale: float = 1.0) -> list[Record]:
    """The frames with their timestamps made scenario time from the run's epoch.

    ``scale``: the run's ``--time-scale`` (wall seconds per scenario second).
    """
    return [Record((r.t_s - epoch) / scale, r.can_id, r.data) for r in records]


def _window(records: list[Record], duration_s: float) -> list[Record]:
    """The scenario's frames of ``records`` (in scenario time): the pre-roll and what came
    after the scenario dropped."""
    lo, hi = -WINDOW_LEAD_S, duration_s - WINDOW_LEAD_S
    return [r for r in records if lo <= r.t_s < hi]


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
    scale: float = 1.0,
) -> dict[str, Any]:
    """Each node's period error, overruns, latencies and late/missing frames, and the bus's view.

    ``records``: the scenario's frames (:func:`_window`, in scenario time); the
    latencies and phases are wall time (``scale``: the run's ``--time-scale``).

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
                phase = (r.t_s - round(r.t_s / PERIOD_S) * PERIOD_S) * scale
                series.feedback_phase.append((r.t_s, phase))
        elif r.can_id == dbc.VALVE_COMMAND_ID and fb_t is not None:
            bus_latency.add((r.t_s - fb_t) * scale)
            if series is not None:
                series.round_trip.append((fb_t, (r.t_s - fb_t) * scale))
            fb_t = None
    keys = (
        "period_error_ms",
        "overruns",
        "overruns_not_scheduled",
        "overruns_own_work",
        "not_scheduled_ms",
        "work_ms",
        "step_cpu_ms",
        "slow_steps",
        "yields",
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
        sched = s.get("sched")
        if isinstance(sched, dict):
            out[name]["sched"] = sched.get("note")
    out["bus_reply_latency_ms"] = bus_latency.summary()
    out["firmware_reported"] = reported
    return out
