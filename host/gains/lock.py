"""One XCP master at a time: a lock file per bus for the masters of this machine.

XCP on CAN has one pair of identifiers per slave, so two masters on one bus
take each other's responses (measured on the bench: two ``gains set`` at once
failed, or reported failure for a set that was active).  Every pneubench
master (``pneubench gains``, the bench's gain pushes, ``pneubench host``)
takes an exclusive ``flock`` on a file named after the bus before it sends
CONNECT, and holds it for the whole session; a second one fails at once with
:class:`MasterBusy`, before anything is sent.  The kernel drops the lock when
its holder exits or is killed, so a crashed master never leaves the bus
locked.

The lock is keyed on what the bus is, not on how it was named
(:func:`channel_key`): a bus server reached as ``ws://127.0.0.1:P/`` or
``ws://localhost:P/`` is one bus (the key is the address the connection
actually reached, any loopback address as one, and the server's own channel);
a bus through the fault layer is its inner bus; an in-process channel is this
process's.

Masters on other machines (or tools that do not take the lock) are the
slave's side of the rule: it answers no CONNECT while a session is live
(:mod:`firmware_model.xcp_slave`).

The files live in ``$XDG_RUNTIME_DIR/pneubench-xcp/`` (else the temporary
directory), one per channel: ``<channel, sanitised>-<hash>.lock``, holding
the pid of the master in session.
"""

from __future__ import annotations

import fcntl
import hashlib
import ipaddress
import os
import re
import socket
import tempfile
from pathlib import Path

import can

from host.base.errors import DeviceError

LOCK_DIR_NAME = "pneubench-xcp"


class MasterBusy(DeviceError):
    """Another master of this machine is in session with the firmware on this bus."""


def lock_dir() -> Path:
    base = os.environ.get("XDG_RUNTIME_DIR") or tempfile.gettempdir()
    return Path(base) / LOCK_DIR_NAME


IN_PROCESS_BUSES = ("VirtualBus", "InProcessBus")
"""Bus classes whose channels live inside one process (python-can's ``virtual``, the
project's ``inprocess``)."""


def channel_key(bus: can.BusABC) -> str:
    """What names a bus for the lock: what it is, however the user spelt it.

    A connection to a bus server (python-can-remote) is keyed on the address its
    socket reached (every loopback address as ``loopback``) and the channel the
    server reports; a wrapper (the fault layer) on its inner bus; a channel that
    lives inside one process (``virtual``, ``inprocess``) carries the pid, so that
    two processes' channels of one name do not lock each other; any other bus on
    its interface class and channel description.
    """
    inner = getattr(bus, "inner", None)  # a wrapper (the fault layer) locks its inner bus
    if isinstance(inner, can.BusABC):
        return channel_key(inner)
    name = type(bus).__name__
    remote = _remote_key(bus)
    if remote is not None:
        return remote
    key = f"{name}:{bus.channel_info}"
    return f"{key}:pid{os.getpid()}" if name in IN_PROCESS_BUSES else key


def _remote_key(bus: can.BusABC) -> str | None:
    """``remote:<server's channel>@<address>:<port>`` of a bus-server connection, else None."""
    sock = getattr(bus, "socket", None)
    if not isinstance(sock, socket.socket):
        return None
    try:
        host, port = sock.getpeername()[:2]
    except OSError:
        return None
    address = ipaddress.ip_address(host.split("%")[0])
    if isinstance(address, ipaddress.IPv6Address) and address.ipv4_mapped is not None:
        address = address.ipv4_mapped
    where = "loopback" if address.is_loopback else str(address)
    served = str(bus.channel_info).rsplit(" on ", 1)[0]  # "<server's bus> on <url as typed>"
    return f"remote:{served}@{where}:{port}"


def lock_path(bus: can.BusABC) -> Path:
    key = channel_key(bus)
    readable = re.sub(r"[^A-Za-z0-9._-]+", "_", key)[:60]
    digest = hashlib.sha1(key.encode()).hexdigest()[:12]
    return lock_dir() / f"{readable}-{digest}.lock"


class MasterLock:
    """The exclusive right to be the XCP master on one bus channel (this machine)."""

    def __init__(self, bus: can.BusABC) -> None:
        self.path = lock_path(bus)
        self.key = channel_key(bus)
        self._fd: int | None = None

    def acquire(self) -> None:
        """Take the lock or raise :class:`MasterBusy` naming the holder; never waits."""
        self.path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o600)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise MasterBusy(
                f"firmware busy with another master (pid {holder} is in an XCP session on "
                f"{self.key}); try again when it has finished"
            ) from None
        except BaseException:
            os.close(fd)
            raise
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._fd = fd

    def release(self) -> None:
        if self._fd is not None:
            fd, self._fd = self._fd, None
            os.ftruncate(fd, 0)
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)

    def __enter__(self) -> MasterLock:
        self.acquire()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()
