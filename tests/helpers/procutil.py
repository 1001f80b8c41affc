"""Child processes for tests: start, wait on their output lines, always stop them.

A test never sleeps for timing: it waits on an event (a line on the child's
stdout, the child's exit), with a generous timeout that only bounds a hang.
:class:`Procs` is a pytest fixture's companion: every child it started is
stopped at teardown (SIGTERM, then SIGKILL), even when the test failed.

Real time on a shared machine: :func:`expect_in_real_time` holds a timing result
where the bench kept time and skips it, with the measured reason (the bench's
late frames and deadline misses, their causes, the scheduling granted, the load
average), where the bench's own processes did not; a miss on the firmware's side
always fails.  :func:`run_processes_cli` skips a run whose node processes could not
start within its bound, saying how long they took and how busy the machine was.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from host.analysis.verdict import Verdict, exit_status

ROOT = Path(__file__).resolve().parents[2]
HANG_S = 30.0
"""Bound on any wait: only a hung child reaches it."""
START_S = 120.0
"""Bound on a node's start-up (``ready``): four Python processes importing python-can,
cantools and numpy at once took 3-20 s at a load average of 10-13 on 2 cores."""


def cli(*args: str) -> list[str]:
    """``pneubench ARGS`` as this interpreter runs it (the console script may not be on PATH)."""
    from host.bench.processes import self_command

    return self_command(*args)


def module(name: str, *args: str) -> list[str]:
    """``python -P -m NAME ARGS`` with this interpreter (``can.logger``, ``cantools``, ...):
    the installed packages, not the checkout's folder (``-P``)."""
    return [sys.executable, "-P", "-m", name, *args]


def _sigint_default() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _child_setup() -> Callable[[], None] | None:
    """Undo an inherited ``SIG_IGN`` for SIGINT in the child, only where there is one.

    A child inherits an ignored SIGINT (pytest run as a background job of a
    non-interactive shell is one); python then never raises KeyboardInterrupt
    and ``can.logger`` could not be stopped with SIGINT.
    """
    return _sigint_default if signal.getsignal(signal.SIGINT) is signal.SIG_IGN else None


def _kill(proc: subprocess.Popen[Any]) -> None:
    if proc.poll() is None:
        proc.kill()
        proc.wait()


def _terminate(proc: subprocess.Popen[Any]) -> None:
    """SIGTERM if still running, SIGKILL after 5 s."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(5.0)
    except subprocess.TimeoutExpired:
        _kill(proc)


class Proc:
    """One child process; its stdout lines are collected by a thread as they arrive."""

    def __init__(
        self,
        name: str,
        argv: list[str],
        *,
        cwd: Path = ROOT,
        stdin: int | None = subprocess.DEVNULL,
    ) -> None:
        self.name = name
        self.argv = argv
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        for key in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
            env.pop(key, None)  # the tests name their bus explicitly
        self.proc = subprocess.Popen(
            argv,
            cwd=cwd,
            env=env,
            stdin=stdin,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            preexec_fn=_child_setup(),
        )
        self.lines: list[str] = []
        self.err_lines: list[str] = []
        self._changed = threading.Condition()
        self._eof = False
        self._out = threading.Thread(target=self._pump, daemon=True, name=f"{name}-out")
        self._err = threading.Thread(target=self._pump_err, daemon=True, name=f"{name}-err")
        self._out.start()
        self._err.start()

    def _pump(self) -> None:
        assert self.proc.stdout is not None
        for raw in self.proc.stdout:
            with self._changed:
                self.lines.append(raw.decode(errors="replace").rstrip("\n"))
                self._changed.notify_all()
        with self._changed:
            self._eof = True
            self._changed.notify_all()

    def _pump_err(self) -> None:
        assert self.proc.stderr is not None
        for raw in self.proc.stderr:
            self.err_lines.append(raw.decode(errors="replace").rstrip("\n"))

    def wait_line(self, match: Callable[[str], bool], timeout: float = HANG_S) -> str:
        """The first stdout line for which ``match`` is true; AssertionError if none comes."""
        with self._changed:
            ok = self._changed.wait_for(
                lambda: any(match(ln) for ln in self.lines) or self._eof, timeout
            )
            found = [ln for ln in self.lines if match(ln)]
        if not found:
            why = "exited" if ok else f"gave no such line within {timeout:g} s"
            raise AssertionError(f"{self.name} {why}; {self.describe()}")
        return found[0]

    def wait_ready(self, timeout: float = START_S) -> None:
        """A pneubench node's ``ready`` line; a skip, with the load, where a busy machine took
        longer than ``timeout`` to start it (a failure on a machine that was not busy)."""
        try:
            self.wait_line(lambda ln: ln == "ready", timeout)
        except AssertionError:
            busy = os.getloadavg()[0] >= (os.cpu_count() or 1)
            if self.proc.poll() is None and busy:
                pytest.skip(
                    f"{self.name} did not start within {timeout:g} s on a busy machine "
                    f"(load average {load_average()} on {os.cpu_count()} CPUs)"
                )
            raise

    def send_line(self, line: str) -> None:
        """One line to the child's stdin (started with ``stdin=subprocess.PIPE``)."""
        assert self.proc.stdin is not None, f"{self.name} was started without a stdin pipe"
        self.proc.stdin.write(line.encode() + b"\n")
        self.proc.stdin.flush()

    def start_at(self, lead_s: float = 0.5) -> float:
        """Send a node started with ``--wait-start`` its start line: scenario time 0 on the
        10 ms grid ``lead_s`` from now, no end; the epoch."""
        import math
        import time

        epoch = math.ceil((time.time() + lead_s) * 100) / 100
        self.send_line(f"start {epoch:.2f} -")
        return epoch

    def wait(self, timeout: float = HANG_S) -> int:
        """The exit status; AssertionError (after SIGKILL) if the child does not exit in time."""
        try:
            rc = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            raise AssertionError(
                f"{self.name} did not exit within {timeout:g} s; {self.describe()}"
            ) from None
        self._out.join(timeout=5.0)
        self._err.join(timeout=5.0)
        return rc

    def stop(self, signum: int = signal.SIGTERM, timeout: float = HANG_S) -> int:
        """Send ``signum`` and wait for the exit (see :meth:`wait`)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signum)
        return self.wait(timeout)

    def kill(self) -> None:
        _kill(self.proc)

    def close(self) -> None:
        """SIGTERM if still running, SIGKILL after 5 s; then release the pipes."""
        _terminate(self.proc)
        self._out.join(timeout=2.0)
        self._err.join(timeout=2.0)
        for stream in (self.proc.stdin, self.proc.stdout, self.proc.stderr):
            if stream is not None:
                stream.close()

    def describe(self) -> str:
        tail = "\n".join(self.err_lines[-15:])
        return (
            f"exit status {self.proc.poll()}, argv {self.argv}\n"
            f"stdout tail: {self.lines[-5:]}\nstderr tail:\n{tail}"
        )


class Procs:
    """Children started by one test; :meth:`close` stops whatever is still running."""

    def __init__(self) -> None:
        self.started: list[Proc | PtyProc] = []

    def start(self, name: str, argv: list[str], **kwargs: Any) -> Proc:
        p = Proc(name, argv, **kwargs)
        self.started.append(p)
        return p

    def start_pty(self, name: str, argv: list[str], **kwargs: Any) -> PtyProc:
        p = PtyProc(name, argv, **kwargs)
        self.started.append(p)
        return p

    def close(self) -> None:
        """Stop the children, newest first (SIGTERM, then SIGKILL after 5 s each)."""
        for p in reversed(self.started):
            if p.proc.poll() is None:
                p.proc.send_signal(signal.SIGTERM)
        for p in reversed(self.started):
            p.close()


class PtyProc:
    """A child on a pseudo-terminal of ``rows`` x ``cols`` (for curses programs)."""

    def __init__(
        self, name: str, argv: list[str], *, rows: int = 50, cols: int = 160, cwd: Path = ROOT
    ) -> None:
        import fcntl
        import struct
        import termios

        self.name = name
        self.argv = argv
        master, slave = os.openpty()
        fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", rows, cols, 0, 0))
        env = dict(os.environ, TERM="xterm", LINES=str(rows), COLUMNS=str(cols))
        try:
            self.proc = subprocess.Popen(
                argv,
                cwd=cwd,
                env=env,
                stdin=slave,
                stdout=slave,
                stderr=slave,
                start_new_session=True,
                preexec_fn=_child_setup(),
            )
        finally:
            os.close(slave)
        self.master = master
        self.screen = b""
        """Everything the program wrote to the terminal, escape sequences included."""

    def _read(self, timeout: float) -> bool:
        import select

        ready, _, _ = select.select([self.master], [], [], timeout)
        if not ready:
            return True
        try:
            chunk = os.read(self.master, 65536)
        except OSError:  # EIO: the child closed the terminal
            return False
        self.screen += chunk
        return bool(chunk)

    def wait_screen(self, match: Callable[[bytes], bool], timeout: float = HANG_S) -> None:
        """Read the terminal until ``match(screen)``; AssertionError if it never holds."""
        import time

        end = time.monotonic() + timeout
        while not match(self.screen):
            left = end - time.monotonic()
            if left <= 0 or not self._read(min(left, 1.0)):
                if match(self.screen):
                    return
                raise AssertionError(
                    f"{self.name}: the screen never showed what was expected "
                    f"(exit status {self.proc.poll()}); last output: "
                    f"{self.screen[-1500:]!r}"
                )

    def type(self, keys: bytes) -> None:
        os.write(self.master, keys)

    def wait(self, timeout: float = HANG_S) -> int:
        import time

        end = time.monotonic() + timeout
        while self.proc.poll() is None and time.monotonic() < end:
            self._read(0.1)  # keep draining, or a full terminal would block the child
        if self.proc.poll() is None:
            self.kill()
            raise AssertionError(f"{self.name} did not exit within {timeout:g} s")
        return self.proc.returncode

    def kill(self) -> None:
        _kill(self.proc)

    def close(self) -> None:
        """SIGTERM if still running, SIGKILL after 5 s; then release the terminal."""
        _terminate(self.proc)
        try:
            os.close(self.master)
        except OSError:
            pass


# -- real time on a busy machine: skip with the measured reason, never fail for it ------------


def load_average() -> str:
    return ", ".join(f"{x:.1f}" for x in os.getloadavg())


def bench_missed(m: dict[str, Any]) -> str | None:
    """Why the bench's side could not keep real time in this process run, measured; None if
    it kept it (no deadline miss or late frame of its side in metrics.json's ``timing``)."""
    timing = m.get("timing") or {}
    sides = timing.get("sides") or {}
    bench = {k: v for k, v in sides.items() if k in ("bench", "unknown")}
    if not bench:
        return None
    counts = "; ".join(
        f"{side}: {v['late_frames']} late frame(s), {v['deadline_misses']} deadline miss(es)"
        for side, v in bench.items()
    )
    first = next((f for f in timing.get("late_frames") or [] if f.get("side") in bench), None)
    where = (
        f"; first {first['frame']} {first['what']} at the {first['at']} at {first['t_s']:.2f} s: "
        f"{first['cause']}"
        if first
        else ""
    )
    sched = (m.get("scheduling") or {}).get("note", "scheduling not reported")
    load = m.get("load_average") or os.getloadavg()
    return (
        f"the bench missed real time ({counts}{where}); {sched}; load average "
        f"{', '.join(f'{x:.1f}' for x in load)}"
    )


def firmware_missed(m: dict[str, Any]) -> str | None:
    """What the firmware's own side missed in a process run (its slow steps, its frames not
    sent with its process on time), or None."""
    sides = (m.get("timing") or {}).get("sides") or {}
    fw = sides.get("firmware")
    if not fw:
        return None
    return f"{fw['late_frames']} late frame(s), {fw['deadline_misses']} deadline miss(es)"


def expect_in_real_time(ok: bool, what: str, m: dict[str, Any]) -> None:
    """``what`` held; else skip if the bench's side missed real time (with the measured
    reason), and fail if it did not, or if the firmware missed too: a busy machine may
    excuse a timing result, never a firmware's miss."""
    if ok:
        return
    fw = firmware_missed(m)
    if fw is not None:
        pytest.fail(f"{what}: not so, and the firmware missed: {fw}")
    why = bench_missed(m)
    if why is None:
        pytest.fail(f"{what}: not so, with the bench on time (a firmware or bench bug)")
    pytest.skip(f"{what}: not checked, {why}")


def assert_verdict_or_bench_missed(
    r: subprocess.CompletedProcess[str], m: dict[str, Any], allowed: tuple[str, ...] = ("PASS",)
) -> None:
    """The exit status is the verdict's, and the verdict one of ``allowed``, or INCONCLUSIVE
    because the bench (this machine's scheduler) missed real time, as its 'bench kept real
    time' check says: a busy machine may leave a real-time run unjudged, never failed."""
    verdict = Verdict.parse(m["verdict"])
    assert r.returncode == exit_status(verdict), r.stderr
    if verdict is Verdict.INCONCLUSIVE:
        health = [c for c in m["judgement"]["checks"] if c["name"] == "bench kept real time"]
        assert health and health[0]["verdict"] == "INCONCLUSIVE", r.stderr
        return
    assert verdict.name in allowed, r.stderr


def run_processes_cli(*args: str, timeout: float) -> subprocess.CompletedProcess[str]:
    """``pneubench ARGS`` (a process run); skip, with the figures, where the machine could not
    start the node processes within the run's bound (not what the tests here are about)."""
    r = subprocess.run(cli(*args), capture_output=True, text=True, timeout=timeout)
    if r.returncode == 2 and "did not start within" in r.stderr:
        pytest.skip(f"the node processes did not start in time here: {r.stderr.strip()}")
    return r
