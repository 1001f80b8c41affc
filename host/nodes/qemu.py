"""The emulated MCU: ``qemu-system-arm`` running the firmware's Cortex-M4 image, its UART an
slcan adapter on a loopback port.

:func:`start_emulated_mcu` (or ``pneubench firmware --target qemu``) starts QEMU's
``mps2-an386`` board (a Cortex-M4) with the image of :mod:`firmware_c.target`,
UART0 on ``127.0.0.1:PORT`` (a TCP server; port 0: one the kernel picks, read
back over QMP) and waits until the firmware answers on it.  The bench then
reaches it exactly as it would a board behind an slcan adapter, with
python-can's own ``slcan`` interface::

    with start_emulated_mcu(trigger="frame") as mcu:
        bus = can.Bus(**mcu.bus_config())   # interface slcan, socket://127.0.0.1:PORT
        ...
        figures = mcu.figures()             # the tick probe and the stack, from its memory

Two triggers (the board reads its start-up arguments over semihosting):

- ``timer`` (real time): the control task runs on SysTick at 100 Hz, aligned
  to the first position frame (mcu/main.c); QEMU's virtual clock is the host's.
- ``frame`` (lock-step): the control task runs on each PLANT_FEEDBACK and the
  bench waits for its answer; QEMU counts instructions (``-icount shift=6``: 64 ns
  of virtual time each, so that the board's 25 MHz timer, 40 ns a count, tells
  every instruction apart) and the tick probe reads in instructions, +-1.

The NVM page is a host file (``nvm``, read at boot, written by an XCP store) or
an image to boot from (``boot_image``: a scenario's gains, never written); with
neither the firmware boots on the table's defaults with the NVM fault flag.

QEMU is never left running: it is started with ``PR_SET_PDEATHSIG`` (the kernel
sends it SIGTERM when the thread that started it ends, a SIGKILLed parent
included), in a process group of its own (a Ctrl-C reaches the bench, which
stops it in order), and :meth:`EmulatedMcu.stop` ends it (QMP ``quit``, then
SIGTERM, then SIGKILL).  Start it from a thread that outlives it (the main
thread): the death signal follows the starting thread.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import re
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING

from qemu.qmp.legacy import QEMUMonitorProtocol

from firmware_c import target
from host.base.errors import DeviceError, UnavailableError, UsageError

if TYPE_CHECKING:  # the link is python-can's slcan bus (the caller's)
    from can.interfaces.slcan import slcanBus

QEMU = "qemu-system-arm"
QEMU_PACKAGES = ("qemu-system-arm",)
MACHINE = "mps2-an386"
TRIGGERS = ("timer", "frame")
ICOUNT_SHIFT = 6
"""Lock-step: 2^6 ns of virtual time per instruction (an emulated 15.6 MIPS core)."""
NS_PER_COUNT = 1e9 / target.CLOCK_HZ
"""The board's timer: 40 ns a count."""
BOOT_TIMEOUT_S = 10.0
"""The UART must answer this soon after QEMU starts (the image booted)."""
ANSWER_TIMEOUT_S = 2.0
STOP_TIMEOUT_S = 5.0
STACK_PAINT = 0xA5A5A5A5
"""The stack's fill at reset (mcu/mps2_an386/board.h)."""
TICK_PROBE_WORDS = 9
SLCAN_COUNTERS = (
    "frames_in",
    "frames_out",
    "tx_closed",
    "refused",
    "dropped_extended",
    "dropped_remote",
    "dropped_fd",
    "dropped_malformed",
    "dropped_closed",
)
"""The first nine words of the board's fw_board_slcan (fw_slcan_t), in order."""
_PR_SET_PDEATHSIG = 1


def require_qemu() -> str:
    """The emulator's path; UnavailableError (one line, the package to install) if missing."""
    path = shutil.which(QEMU)
    if path is None:
        raise UnavailableError(
            f"no {QEMU} here: install Debian's {' '.join(QEMU_PACKAGES)} "
            f"(apt-get install {' '.join(QEMU_PACKAGES)})"
        )
    return path


def prepared_image() -> target.Image:
    """The Cortex-M4 image of these sources (built once into the cache); UnavailableError
    naming the Debian packages if there is no cross toolchain."""
    try:
        return target.image()
    except target.ToolchainMissing as exc:
        raise UnavailableError(str(exc)) from None
    except target.TargetBuildError as exc:
        raise UnavailableError(f"the Cortex-M4 image does not build: {exc}") from None


_PRCTL = ctypes.CDLL(None, use_errno=True).prctl if sys.platform.startswith("linux") else None
"""libc's prctl, looked up here: the child between fork and exec only calls it."""


def _die_with_parent() -> None:
    """In the child before exec: SIGTERM when the thread that started it dies."""
    if _PRCTL is not None:
        _PRCTL(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)


@dataclass
class McuFigures:
    """What the emulated MCU's memory says after a run (its tick probe, stack, slcan line)."""

    trigger: str
    ticks: int
    tick_counts: dict[str, float] = field(default_factory=dict)
    """min, mean, max of one control tick in timer counts (40 ns), and the worst tick's index."""
    instructions: dict[str, float] | None = None
    """Lock-step only: the same in instructions (QEMU's count, +-1); None in real time."""
    stack_high_water_bytes: int = 0
    stack_bytes: int = 0
    rx_fifo_overflows: int = 0
    tx_ring_overflows: int = 0
    slcan: dict[str, int] = field(default_factory=dict)

    def as_dict(self) -> dict[str, object]:
        return {
            "trigger": self.trigger,
            "ticks": self.ticks,
            "tick_counts": self.tick_counts,
            "instructions_per_tick": self.instructions,
            "stack_high_water_bytes": self.stack_high_water_bytes,
            "stack_bytes": self.stack_bytes,
            "rx_fifo_overflows": self.rx_fifo_overflows,
            "tx_ring_overflows": self.tx_ring_overflows,
            "slcan": self.slcan,
        }


class EmulatedMcu:
    """One ``qemu-system-arm`` running the firmware image; see the module docstring."""

    def __init__(
        self,
        *,
        trigger: str = "timer",
        nvm: Path | None = None,
        boot_image: bytes | None = None,
        port: int = 0,
        image: target.Image | None = None,
    ) -> None:
        if trigger not in TRIGGERS:
            raise UsageError(f"trigger must be one of {', '.join(TRIGGERS)}, got {trigger!r}")
        if nvm is not None and boot_image is not None:
            raise UsageError("the emulated MCU boots from its NVM file or from an image, not both")
        if not 0 <= port < 65536:
            raise UsageError(f"port must be 0..65535, got {port}")
        self.trigger = trigger
        self.nvm = Path(nvm).resolve() if nvm is not None else None
        if self.nvm is not None:
            _check_semihost_path(self.nvm)
        self.boot_image = boot_image
        self.requested_port = port
        self.image = image
        self.port = 0
        self.proc: subprocess.Popen[bytes] | None = None
        self._dir: Path | None = None
        self._qmp: QEMUMonitorProtocol | None = None

    # -- start ---------------------------------------------------------
    def argv(self, qemu: str, img: target.Image, workdir: Path) -> list[str]:
        """The emulator's command line."""
        args = ["pneubench-fw", f"trigger={self.trigger}"]
        if self.nvm is not None:
            args.append(f"nvm={self.nvm}")
        elif self.boot_image is not None:
            boot = workdir / "boot.nvm"
            boot.write_bytes(self.boot_image)
            args.append(f"boot={boot}")
        semihosting = ",".join(["enable=on", "target=native", *(f"arg={a}" for a in args)])
        argv = [
            qemu,
            "-M", MACHINE,
            "-nodefaults", "-display", "none", "-monitor", "none",
            "-kernel", str(img.elf),
            "-chardev",
            f"socket,id=uart0,host=127.0.0.1,port={self.requested_port},server=on,wait=off,"
            "nodelay=on",
            "-serial", "chardev:uart0",
            "-semihosting-config", semihosting,
            "-qmp", f"unix:{workdir / 'qmp.sock'},server=on,wait=off",
        ]  # fmt: skip
        if self.trigger == "frame":
            argv += ["-icount", f"shift={ICOUNT_SHIFT},sleep=on"]
        return argv

    def start(self, *, timeout_s: float = BOOT_TIMEOUT_S) -> EmulatedMcu:
        """Start QEMU and wait (at most ``timeout_s``) until the firmware answers on its UART.

        UnavailableError without QEMU or the cross toolchain; DeviceError (one line, QEMU's
        last words) if the image does not boot or the UART never answers.
        """
        qemu = require_qemu()
        img = self.image or prepared_image()
        self.image = img
        self._dir = Path(tempfile.mkdtemp(prefix="pneubench-mcu-"))
        log = open(self._dir / "qemu.log", "wb")  # noqa: SIM115 - closed below
        try:
            self.proc = subprocess.Popen(
                self.argv(qemu, img, self._dir),
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                preexec_fn=_die_with_parent,  # one prctl call between fork and exec
                process_group=0,
            )
        finally:
            log.close()
        try:
            deadline = time.monotonic() + timeout_s
            self._qmp = self._connect_qmp(deadline)
            self.port = self._uart_port()
            self._wait_answer(deadline)
        except BaseException:
            self.stop()
            raise
        return self

    def _failed(self, what: str) -> DeviceError:
        return DeviceError(f"the emulated MCU ({self.image.elf if self.image else '?'}) {what}")

    def last_words(self) -> str:
        """QEMU's last line of output (a fault report, or why it stopped), or ''."""
        if self._dir is None:
            return ""
        try:
            lines = (self._dir / "qemu.log").read_text(errors="replace").splitlines()
        except OSError:
            return ""
        lines = [ln.strip() for ln in lines if ln.strip()]
        return lines[-1] if lines else ""

    def _exited(self) -> str | None:
        if self.proc is None or self.proc.poll() is None:
            return None
        words = self.last_words()
        return f"exited with status {self.proc.returncode}" + (f": {words}" if words else "")

    def _connect_qmp(self, deadline: float) -> QEMUMonitorProtocol:
        assert self._dir is not None
        path = str(self._dir / "qmp.sock")
        while True:
            gone = self._exited()
            if gone is not None:
                raise self._failed(gone)
            if os.path.exists(path):
                qmp = QEMUMonitorProtocol(path)
                try:
                    qmp.connect()
                    return qmp
                except Exception:  # noqa: BLE001 - not listening yet: try again
                    with contextlib.suppress(Exception):
                        qmp.close()
            if time.monotonic() > deadline:
                raise self._failed("did not start its monitor in time")
            time.sleep(0.02)

    def _uart_port(self) -> int:
        assert self._qmp is not None
        try:
            devices: list[dict[str, str]] = self._qmp.cmd("query-chardev")  # type: ignore[assignment]
        except Exception as exc:  # noqa: BLE001 - QEMU went away under the monitor
            deadline = time.monotonic() + 2.0  # its exit status, once it is reaped
            while self._exited() is None and time.monotonic() < deadline:
                time.sleep(0.02)
            raise self._failed(self._exited() or f"lost its monitor: {exc}") from None
        for dev in devices:
            if dev.get("label") == "uart0":
                m = re.search(r":(\d+),server", dev.get("filename", ""))
                if m:
                    return int(m.group(1))
        raise self._failed("has no UART socket (query-chardev)")

    def _wait_answer(self, deadline: float) -> None:
        """The firmware's slcan line answers ``V`` with its version: it has booted."""
        reply = b""
        while time.monotonic() < deadline:
            gone = self._exited()
            if gone is not None:
                raise self._failed(gone)
            try:
                with socket.create_connection(("127.0.0.1", self.port), timeout=0.5) as s:
                    s.sendall(b"\rV\r")
                    s.settimeout(0.2)
                    reply = b""
                    end = time.monotonic() + 0.5
                    while time.monotonic() < end and not re.search(rb"V\d{4}\r", reply):
                        with contextlib.suppress(TimeoutError):
                            reply += s.recv(64)
                    if re.search(rb"V\d{4}\r", reply):
                        return
            except OSError:
                pass
            time.sleep(0.05)
        gone = self._exited()
        words = f"; QEMU said: {self.last_words()}" if self.last_words() else ""
        raise self._failed(
            gone
            or f"did not answer on its UART (127.0.0.1:{self.port}) within the deadline"
            f"{words}: the image does not boot, or its UART is not set up"
        )

    # -- use -----------------------------------------------------------
    @property
    def channel(self) -> str:
        return f"socket://127.0.0.1:{self.port}"

    def bus_config(self) -> dict[str, object]:
        """python-can configuration of its link: ``can.Bus(**mcu.bus_config())``.

        ``sleep_after_open=0``: python-can's slcan waits 2 s after opening a serial port by
        default (a USB adapter resets on open); a socket does not.
        """
        return {"interface": "slcan", "channel": self.channel, "sleep_after_open": 0}

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def read_memory(self, address: int, length: int) -> bytes:
        """``length`` bytes of the MCU's memory at ``address`` (QMP ``pmemsave``)."""
        if self._qmp is None or self._dir is None or not self.alive():
            raise self._failed(self._exited() or "is not running")
        out = self._dir / "mem.bin"
        try:
            self._qmp.cmd("pmemsave", val=address, size=length, filename=str(out))
            data = out.read_bytes()
        except Exception as exc:  # noqa: BLE001 - QMP's many kinds: one line for the user
            raise self._failed(f"could not give its memory ({exc})") from None
        if len(data) != length:
            raise self._failed(f"gave {len(data)} of {length} bytes of its memory")
        return data

    def figures(self) -> McuFigures:
        """The tick probe, the stack's high-water mark and the line's counters, read now."""
        assert self.image is not None
        sym = self.image.symbols
        probe = struct.unpack(f"<{TICK_PROBE_WORDS}I", self.read_memory(sym["fw_tick_probe"], 36))
        magic, ticks, _last, tmin, tmax, max_tick, lo, hi, rx_over = probe
        if magic != 0x50524F42:
            raise self._failed("has no tick probe in its memory (a foreign image?)")
        fig = McuFigures(self.trigger, ticks, stack_bytes=self.image.stack_bytes)
        if ticks:
            mean = ((hi << 32) | lo) / ticks
            fig.tick_counts = {
                "min": tmin,
                "mean": round(mean, 1),
                "max": tmax,
                "max_tick": max_tick,
            }
            if self.trigger == "frame":
                per = NS_PER_COUNT / (1 << ICOUNT_SHIFT)
                fig.instructions = {
                    "min": round(tmin * per),
                    "mean": round(mean * per, 1),
                    "max": round(tmax * per),
                    "max_tick": max_tick,
                }
        fig.rx_fifo_overflows = rx_over
        stack = self.read_memory(sym["_stack_bottom"], self.image.stack_bytes)
        painted = 0
        for (word,) in struct.iter_unpack("<I", stack):
            if word != STACK_PAINT:
                break
            painted += 4
        fig.stack_high_water_bytes = self.image.stack_bytes - painted
        counters = struct.unpack("<9I", self.read_memory(sym["fw_board_slcan"], 36))
        fig.slcan = dict(zip(SLCAN_COUNTERS, counters, strict=True))
        (fig.tx_ring_overflows,) = struct.unpack(
            "<I", self.read_memory(sym["fw_board_tx_overflows"], 4)
        )
        return fig

    def reset(self, link: slcanBus, *, timeout_s: float = BOOT_TIMEOUT_S) -> None:
        """Power-cycle the MCU (QMP ``system_reset``: the board resets, the image boots again
        and reads its NVM page) and open its slcan channel again on ``link`` (python-can's
        slcan bus on its UART, which nothing else may read meanwhile).

        Its RAM starts over: the tick probe and the stack's high-water mark count from the
        reset.  DeviceError (one line) if it does not answer by ``timeout_s``.
        """
        if self._qmp is None or not self.alive():
            raise self._failed(self._exited() or "is not running")
        deadline = time.monotonic() + timeout_s
        try:
            self._qmp.clear_events()
            self._qmp.cmd("system_reset")
            while not any(e.get("event") == "RESET" for e in self._qmp.get_events(wait=0.2)):
                if time.monotonic() > deadline:
                    raise self._failed("did not reset in time (no RESET event)")
        except DeviceError:
            raise
        except Exception as exc:  # noqa: BLE001 - QMP's many kinds: one line for the user
            raise self._failed(self._exited() or f"could not be reset ({exc})") from None
        while link.get_version(0.2) == (None, None):  # its UART answers: it has booted
            if time.monotonic() > deadline or not self.alive():
                raise self._failed(
                    self._exited()
                    or f"did not answer on its UART within {timeout_s:g} s of its reset"
                )
        link.open()  # the channel a reset closed (python-can opened it at connect)

    # -- stop ----------------------------------------------------------
    def stop(self) -> int | None:
        """End QEMU (QMP quit, SIGTERM, SIGKILL) and remove its files; its exit status."""
        rc = None
        if self._qmp is not None:
            with contextlib.suppress(Exception):
                if self.alive():
                    self._qmp.cmd("quit")
            with contextlib.suppress(Exception):
                self._qmp.close()
            self._qmp = None
        if self.proc is not None:
            for sig in (None, signal.SIGTERM, signal.SIGKILL):
                if sig is not None and self.proc.poll() is None:
                    with contextlib.suppress(ProcessLookupError):
                        self.proc.send_signal(sig)
                try:
                    rc = self.proc.wait(STOP_TIMEOUT_S if sig != signal.SIGKILL else None)
                    break
                except subprocess.TimeoutExpired:
                    continue
        if self._dir is not None:
            shutil.rmtree(self._dir, ignore_errors=True)
            self._dir = None
        return rc

    def __enter__(self) -> EmulatedMcu:
        if self.proc is None:
            self.start()
        return self

    def __exit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.stop()


def _check_semihost_path(path: Path) -> None:
    """The board reads its arguments split at spaces, into 240 characters a path."""
    text = str(path)
    if any(c.isspace() for c in text) or len(text) > 240:
        raise UsageError(
            f"the emulated MCU's NVM path must have no spaces and at most 240 characters: {text}"
        )


def start_emulated_mcu(
    *,
    trigger: str = "timer",
    nvm: Path | None = None,
    boot_image: bytes | None = None,
    port: int = 0,
    timeout_s: float = BOOT_TIMEOUT_S,
) -> EmulatedMcu:
    """Start the emulated MCU and return it once its UART answers (use it as a context manager,
    or call :meth:`EmulatedMcu.stop`).  Its python-can configuration: ``mcu.bus_config()``."""
    return EmulatedMcu(trigger=trigger, nvm=nvm, boot_image=boot_image, port=port).start(
        timeout_s=timeout_s
    )


@contextlib.contextmanager
def emulated_mcu(
    *,
    trigger: str = "timer",
    nvm: Path | None = None,
    boot_image: bytes | None = None,
    port: int = 0,
    timeout_s: float = BOOT_TIMEOUT_S,
) -> Iterator[EmulatedMcu]:
    """:func:`start_emulated_mcu` as a context manager: stopped at exit, whatever happened."""
    mcu = start_emulated_mcu(
        trigger=trigger, nvm=nvm, boot_image=boot_image, port=port, timeout_s=timeout_s
    )
    try:
        yield mcu
    finally:
        mcu.stop()
