"""A node program in its own process, in the bench's loop: reached through a bus, stepped or free.

A bench test's ``firmware = "process"`` (and ``plant = "process"``) runs the node as a
program of its own (``pneubench firmware``, ``pneubench plant`` or a team's program),
reached only through python-can: each process gets a private bus of its own, a
python-can-remote server on 127.0.0.1 in a thread of the bench (:class:`BusServer`),
and the bench joins it through a :class:`Link` that sits at the node's place on the
bench's own bus (the node's connection there, so the fault layer acts on it exactly
as on an in-process node's):

- **lock-step**: the program runs with ``--step`` (:mod:`host.nodes.stepped`); at the
  node's slot in each tick the link forwards the frames the node's connection took,
  tells the program to tick once it has them, and waits until the frames the program
  says it sent have come back onto the bench's bus.  The tick is as deterministic as
  the in-process node's: the same frames, in the same order, in the same period.
- **real time**: the program keeps its own 100 Hz clock; the link forwards each way
  as frames come (the bench's frames at the node's slot of each tick, the program's
  by a thread, at once, each stamped with the bench's clock as it arrives: the recorder
  takes those stamps for the frames the node sends, :attr:`ProcessNode.sends`).

XCP masters reach a process firmware through :meth:`Link.master_bus`: a connection on
the bench's bus whose every send is forwarded at once (a calibration tool's request
cannot wait for the next tick).

Every wait has a deadline (:data:`READY_TIMEOUT_S`, :data:`STEP_TIMEOUT_S`); a program
that dies or never answers is a :class:`~host.base.errors.BenchError` naming it and its
last line on stderr.  The program dies with the bench (its parent), as the
``--processes`` nodes do, and is stopped (SIGTERM, then SIGKILL) when the bench closes.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import signal
import subprocess
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import IO, Any

import can
from can_remote.server import RemoteServer

import dbc
from host.base.errors import BenchError
from host.bench.clock import SimClock, WallClock
from host.bench.processes import ENV_KEYS, last_error, self_command
from host.interfaces.busopts import open_bus
from host.nodes.realtime import PARENT_PID_ENV

LOOPBACK = "127.0.0.1"
READY_TIMEOUT_S = 30.0
"""A program that has not printed ``ready`` by then is an error (a Python program imports
python-can, cantools and numpy: 1.5-2.5 s on a 2-core machine at load 2-3, more when loaded)."""
STEP_TIMEOUT_S = 10.0
"""Longest wait for a stepped program's answer to one tick, and for the frames it sent."""
STOP_TIMEOUT_S = 5.0
RECV_POLL_S = 0.05
FIRMWARE_SENDS = frozenset(
    (dbc.VALVE_COMMAND_ID, dbc.CONTROLLER_STATUS_ID, dbc.CONTROLLER_TIMING_ID, dbc.XCP_SLAVE_ID)
)
"""What a firmware sends (the DBC's FIRMWARE node): real time stamps them on arrival."""
PLANT_SENDS = frozenset((dbc.PLANT_FEEDBACK_ID,))


class BusServer:
    """A python-can-remote server on 127.0.0.1 (port chosen by the kernel) in a thread.

    It holds one ``virtual`` channel of its own: its clients (the link and the program)
    see each other's frames and nobody else's.
    """

    def __init__(self) -> None:
        logging.getLogger("can_remote").setLevel(logging.WARNING)
        self.server = RemoteServer(
            LOOPBACK, 0, interface="virtual", channel=f"pneubench-link-{uuid.uuid4().hex[:8]}"
        )
        self.thread = threading.Thread(
            target=self.server.serve_forever,
            kwargs={"poll_interval": 0.05},
            name="bus-server",
            daemon=True,
        )
        self.thread.start()

    @property
    def config(self) -> dict[str, object]:
        """How a client joins: python-can's ``remote`` interface and the server's URL."""
        return {"interface": "remote", "channel": f"ws://{LOOPBACK}:{self.server.server_port}/"}

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()
        self.thread.join(timeout=1.0)


class NodeProcess:
    """One node program: started with the bus in its environment, read line by line.

    Parameters
    ----------
    name : str
        What errors call it (``firmware``, ``plant``).
    argv : sequence of str
        The program and its arguments.
    bus : dict
        The python-can configuration it joins (given as ``CAN_CONFIG``, as ``can.Bus()``
        reads it).
    log_dir : Path
        Where its stderr goes (``NAME.err``).
    """

    def __init__(self, name: str, argv: Sequence[str], bus: dict[str, Any], log_dir: Path) -> None:
        self.name = name
        env = {k: v for k, v in os.environ.items() if not k.startswith(ENV_KEYS)}
        env.update(
            PYTHONUNBUFFERED="1", CAN_CONFIG=json.dumps(bus), **{PARENT_PID_ENV: str(os.getpid())}
        )
        log_dir.mkdir(parents=True, exist_ok=True)
        self.err_path = log_dir / f"{name}.err"
        self._err = open(self.err_path, "wb")  # noqa: SIM115 - closed in stop()
        try:
            self.proc = subprocess.Popen(
                list(argv),
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=self._err,
                env=env,
                text=True,
                bufsize=1,
                process_group=0,
            )
        except OSError as exc:
            self._err.close()
            raise BenchError(f"cannot start the {name} program {argv[0]!r}: {exc}") from None
        self.lines: queue.Queue[str | None] = queue.Queue()
        self.final: dict[str, Any] | None = None
        self._reader = threading.Thread(
            target=self._read, args=(self.proc.stdout,), name=f"{name}-stdout", daemon=True
        )
        self._reader.start()

    def _read(self, stream: IO[str] | None) -> None:
        assert stream is not None
        for line in stream:
            text = line.rstrip("\n")
            if text.startswith("{"):
                try:
                    self.final = json.loads(text)  # the program's figures, at its end
                except ValueError:
                    pass
                continue
            self.lines.put(text)
        self.lines.put(None)

    def last_error(self) -> str:
        return last_error(self._err, self.err_path, self.proc)

    def _broke(self, what: str) -> BenchError:
        rc = self.proc.poll()
        state = f"exited ({rc})" if rc is not None else "is running but silent"
        return BenchError(f"the {self.name} process {state} {what}: {self.last_error()}")

    def next_line(self, timeout: float, what: str) -> str:
        try:
            line = self.lines.get(timeout=timeout)
        except queue.Empty:
            raise self._broke(f"{what} (no answer within {timeout:g} s)") from None
        if line is None:  # its stdout closed: it is exiting; its status comes a moment later
            self.lines.put(None)
            try:
                self.proc.wait(timeout=STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                pass
            raise self._broke(what)
        return line

    def wait_ready(self, timeout: float = READY_TIMEOUT_S) -> None:
        line = self.next_line(timeout, "before it was ready")
        if line != "ready":
            raise BenchError(f"the {self.name} process said {line!r} where it says 'ready'")

    def step(self, k: int, n: int, timeout: float = STEP_TIMEOUT_S) -> int:
        """Tick ``k`` once it has ``n`` frames; the frames it has sent in all."""
        try:
            assert self.proc.stdin is not None
            self.proc.stdin.write(f"tick {k} {n}\n")
            self.proc.stdin.flush()
        except OSError:
            raise self._broke(f"at tick {k}") from None
        line = self.next_line(timeout, f"at tick {k}")
        words = line.split()
        if len(words) != 3 or words[:2] != ["done", str(k)]:
            raise BenchError(f"the {self.name} process answered {line!r} to tick {k}")
        return int(words[2])

    def stop(self) -> int:
        """End it: ``stop`` and end of input, then SIGTERM, then SIGKILL (each with a deadline)."""
        try:
            if self.proc.poll() is None and self.proc.stdin is not None:
                try:
                    self.proc.stdin.write("stop\n")
                    self.proc.stdin.close()
                except OSError:
                    pass
            for sig in (None, signal.SIGTERM, signal.SIGKILL):
                if sig is not None and self.proc.poll() is None:
                    self.proc.send_signal(sig)
                try:
                    return self.proc.wait(STOP_TIMEOUT_S)
                except subprocess.TimeoutExpired:
                    continue
            return self.proc.wait()
        finally:
            self._reader.join(timeout=1.0)
            self._err.close()


class _MasterBus(can.BusABC):
    """A master's connection on the bench's bus whose sends the link forwards at once."""

    def __init__(self, inner: can.BusABC, link: Link) -> None:
        self.inner = inner
        self._link = link
        self.channel_info = inner.channel_info
        super().__init__(channel=inner.channel_info)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.inner.send(msg, timeout)
        self._link.pump()

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.inner.recv(timeout), False

    def shutdown(self) -> None:
        try:
            self.inner.shutdown()
        finally:
            super().shutdown()


class Link:
    """The bench's side of one node process: the node's connection on the bench's bus
    (``near``) and a connection on the process's own bus (``far``).

    :meth:`pump` forwards what ``near`` took to ``far``; a thread forwards what comes on
    ``far`` onto ``near`` at once.  ``up`` and ``down`` count the frames forwarded each
    way since the start (the step protocol's counts).
    """

    def __init__(
        self, near: can.BusABC, far: can.BusABC, *, stamp: Callable[[], float] | None = None
    ) -> None:
        self.near = near
        self.far = far
        self.stamp = stamp
        """Real time: the bench's clock, stamped on each frame as it comes down."""
        self.up = 0
        self.down = 0
        self.down_by_id: dict[int, int] = {}
        """Frames come down, by id (what a real-time tick waits on)."""
        self.errors: list[str] = []
        self._near_lock = threading.Lock()
        self._down_cond = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._forward_down, name="link-down", daemon=True)
        self._thread.start()

    def pump(self) -> int:
        """Forward every frame ``near`` has taken; the frames forwarded in all."""
        with self._near_lock:
            while (msg := self.near.recv(timeout=0)) is not None:
                if msg.is_error_frame:
                    continue
                self.far.send(msg)
                self.up += 1
            return self.up

    def _forward_down(self) -> None:
        try:
            while not self._stop.is_set():
                msg = self.far.recv(timeout=RECV_POLL_S)
                if msg is None:
                    continue
                if self.stamp is not None:
                    msg.timestamp = self.stamp()
                with self._near_lock:
                    try:
                        self.near.send(msg)
                    except can.CanError as exc:  # a send-fail fault on the node's connection
                        self.errors.append(str(exc))
                with self._down_cond:
                    self.down += 1
                    cid = msg.arbitration_id
                    self.down_by_id[cid] = self.down_by_id.get(cid, 0) + 1
                    self._down_cond.notify_all()
        except (can.CanError, OSError) as exc:
            if not self._stop.is_set():
                self.errors.append(f"the link to the process's bus failed: {exc}")
                with self._down_cond:
                    self._down_cond.notify_all()

    def wait_down(self, m: int, timeout: float = STEP_TIMEOUT_S) -> None:
        """Block until ``m`` frames have come down (BenchError after ``timeout``)."""
        deadline = time.monotonic() + timeout
        with self._down_cond:
            while self.down < m:
                left = deadline - time.monotonic()
                if left <= 0 or (self.errors and not self._thread.is_alive()):
                    raise BenchError(
                        f"{m - self.down} of the frames the process sent never reached the "
                        f"bench within {timeout:g} s"
                        + (f" ({self.errors[-1]})" if self.errors else "")
                    )
                self._down_cond.wait(timeout=left)

    def wait_id(self, frame_id: int, timeout: float) -> bool:
        """Wait until a frame with ``frame_id`` has come down (at any time since the start)."""
        deadline = time.monotonic() + timeout
        with self._down_cond:
            while not self.down_by_id.get(frame_id):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._down_cond.wait(timeout=left)
        return True

    def master_bus(self, inner: can.BusABC) -> can.BusABC:
        """``inner`` (a connection on the bench's bus) with every send forwarded at once."""
        return _MasterBus(inner, self)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self.far.shutdown()


class ProcessNode:
    """A node program on a bus of its own behind a :class:`Link`, as the bench's slot.

    ``argv(step)`` gives the program's command line (``--step`` appended for lock-step
    by the caller's function).  Used as a :class:`~host.bench.lockstep.DeviceSlot`.
    """

    def __init__(
        self,
        name: str,
        argv: Callable[[bool], list[str]],
        log_dir: Path,
        *,
        ready_timeout_s: float = READY_TIMEOUT_S,
        step_timeout_s: float = STEP_TIMEOUT_S,
        sends: frozenset[int] = FIRMWARE_SENDS,
    ) -> None:
        self.name = name
        self.sends = sends
        """The frames the program sends (stamped on arrival in real time)."""
        self.argv = argv
        self.log_dir = log_dir
        self.ready_timeout_s = ready_timeout_s
        self.step_timeout_s = step_timeout_s
        self.server: BusServer | None = None
        self.link: Link | None = None
        self.proc: NodeProcess | None = None
        self.stepped = True
        self.finals: list[dict[str, Any]] = []
        self.overruns = 0
        self.boots = 0
        self._up0 = 0
        self._down0 = 0
        """The link's counts when the running program started (its counts start at 0)."""

    # -- DeviceSlot --------------------------------------------------------------------
    def open(self, bus: can.BusABC, clock: SimClock | WallClock) -> ProcessNode:
        self.stepped = not clock.realtime
        self.server = BusServer()
        self.link = Link(
            bus, open_bus(self.server.config), stamp=clock.now if not self.stepped else None
        )
        self._start()
        return self

    def _start(self) -> None:
        assert self.server is not None
        self.boots += 1
        self.proc = NodeProcess(
            self.name, self.argv(self.stepped), self.server.config, self.log_dir
        )
        try:
            self.proc.wait_ready(self.ready_timeout_s)
        except BaseException:
            self.proc.stop()
            raise
        if self.link is not None:
            self._up0 = self.link.pump()  # what came before it was on the bus is not its
            self._down0 = self.link.down

    def tick(self, k: int, t: float) -> None:
        link, proc = self.link, self.proc
        assert link is not None and proc is not None
        n = link.pump() - self._up0
        if self.stepped:
            m = proc.step(k, n, self.step_timeout_s)
            link.wait_down(self._down0 + m, self.step_timeout_s)

    def reboot(self) -> None:
        """Stop the program and start it again (it boots from its NVM image)."""
        self._stop_proc()
        self._start()

    def _stop_proc(self) -> None:
        if self.proc is not None:
            self.proc.stop()
            if self.proc.final is not None:
                self.finals.append(self.proc.final)
            self.proc = None

    def summary(self) -> dict[str, object]:
        final = self.finals[-1] if self.finals else {}
        return {"process": self.name, "boots": self.boots, **final}

    def note_overrun(self) -> None:
        self.overruns += 1

    def master_bus(self, inner: can.BusABC) -> can.BusABC:
        """A master's connection on the bench's bus that reaches the program at once."""
        assert self.link is not None
        return self.link.master_bus(inner)

    def close(self) -> None:
        try:
            self._stop_proc()
        finally:
            if self.link is not None:
                self.link.close()
                self.link = None
            if self.server is not None:
                self.server.close()
                self.server = None


def firmware_argv(
    implementation: str, nvm_path: Path, command: Sequence[str] | None = None
) -> Callable[[bool], list[str]]:
    """The firmware program's command line: ``pneubench firmware`` by default, or ``command``
    (a team's program that speaks the same step protocol with ``--step``)."""

    def argv(step: bool) -> list[str]:
        base = (
            list(command)
            if command
            else self_command("firmware", "--impl", implementation, "--nvm", str(nvm_path))
        )
        return [*base, "--step"] if step else base

    return argv


def plant_argv(scenario_path: Path) -> Callable[[bool], list[str]]:
    """``pneubench plant`` on the bench's plant (a frozen scenario), epoch 0 when stepped."""

    def argv(step: bool) -> list[str]:
        base = self_command("plant", "--scenario", str(scenario_path))
        return [*base, "--step", "--epoch", "0"] if step else base

    return argv
