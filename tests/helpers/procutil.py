"""Child processes for tests: start, wait on their output lines, always stop them.

A test never sleeps for timing: it waits on an event (a line on the child's
stdout, the child's exit), with a generous timeout that only bounds a hang.
:class:`Procs` is a pytest fixture's companion: every child it started is
stopped at teardown (SIGTERM, then SIGKILL), even when the test failed.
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

ROOT = Path(__file__).resolve().parents[2]
HANG_S = 30.0
"""Bound on any wait: only a hung child reaches it."""


def cli(*args: str) -> list[str]:
    """``pneubench ARGS`` as this interpreter runs it (the console script may not be on PATH)."""
    from host.bench.processes import self_command

    return self_command(*args)


def module(name: str, *args: str) -> list[str]:
    """``python -m NAME ARGS`` with this interpreter (``can.logger``, ``cantools``, ...)."""
    return [sys.executable, "-m", name, *args]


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

    def wait_ready(self, timeout: float = HANG_S) -> None:
        """A pneubench node's ``ready`` line."""
        self.wait_line(lambda ln: ln == "ready", timeout)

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
        for stream in (self.proc.stdout, self.proc.stderr):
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
