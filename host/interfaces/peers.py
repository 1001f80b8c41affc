"""``peers``: a python-can interface between the processes of one machine, with no relay.

Every bus on a channel binds a UDP socket on the loopback address and sends
each frame straight to every other bus's socket: a frame takes one kernel copy
per receiver, and no process stands between the sender and the receiver,
where python-can-remote routes every frame through its server's threads (a
process that has to be scheduled, twice per round trip).  It is the bench's
measure of what the relay costs (docs/realtime.md), and a shared bus for node
processes where neither SocketCAN nor a server is wanted.

- Channel: a directory path (created if missing), the channel's roll: a bus
  binds ``127.0.0.1:0`` and writes an empty file ``<pid>-<n>-<port>.peer``
  there, removed on shutdown; a file left by a killed process (its pid gone)
  is removed by the next member that lists the roll.
- The members are the files in the directory, re-listed when the directory
  changes (its modification time), so a bus that joins later receives from
  then on.
- Frames keep their sender's timestamp (the time it entered the bus), as a
  bus analyser stamps them; ``receive_own_messages`` echoes a bus's own.
- A datagram is one frame (``struct`` below): CAN and CAN FD frames up to 64
  bytes.  Nothing is lost while a receiver's socket buffer has room (asked
  for :data:`RCVBUF` bytes, as the kernel's ``net.core.rmem_max`` allows: a
  few hundred frames, a second or more of the bench's traffic); a sender to
  a full receiver loses the frame for it, uncounted by the sender (UDP does
  not say: the receiver's kernel counts it, ``receive_queue`` in
  :mod:`host.interfaces.canbus`), and never blocks.  (Unix datagram sockets
  were the first choice: their queue holds 10 datagrams,
  ``net.unix.max_dgram_qlen``.)

Registered under python-can's ``can.interface`` entry point (pyproject.toml):
``can.Bus(interface="peers", channel="/tmp/bench")``, ``-i peers -c /tmp/bench``.
It binds and sends to 127.0.0.1 only.
"""

from __future__ import annotations

import errno
import itertools
import os
import select
import socket
import struct
import time
from pathlib import Path
from typing import Any

import can
from can import CanOperationError, Message

from host.base.errors import UsageError

INTERFACE = "peers"
LOOPBACK = "127.0.0.1"
RCVBUF = 4 << 20
"""Receive buffer asked for (bytes); the kernel caps it at ``net.core.rmem_max``."""
FRAME = struct.Struct("<dIBB64s")
"""timestamp (Unix s), arbitration id, flags, data length, data (padded)."""
_EXTENDED, _REMOTE, _FD, _ERROR, _BRS, _ESI = 1, 2, 4, 8, 16, 32
_COUNTER = itertools.count()


def _flags(msg: Message) -> int:
    return (
        _EXTENDED * msg.is_extended_id
        | _REMOTE * msg.is_remote_frame
        | _FD * msg.is_fd
        | _ERROR * msg.is_error_frame
        | _BRS * msg.bitrate_switch
        | _ESI * msg.error_state_indicator
    )


def encode(msg: Message) -> bytes:
    """One frame as one datagram."""
    data = bytes(msg.data or b"")
    if len(data) > 64:
        raise ValueError(f"a CAN frame holds at most 64 bytes, got {len(data)}")
    return FRAME.pack(msg.timestamp, msg.arbitration_id, _flags(msg), len(data), data)


def decode(raw: bytes, channel: str) -> Message:
    t, can_id, flags, n, data = FRAME.unpack(raw)
    return Message(
        timestamp=t,
        arbitration_id=can_id,
        is_extended_id=bool(flags & _EXTENDED),
        is_remote_frame=bool(flags & _REMOTE),
        is_fd=bool(flags & _FD),
        is_error_frame=bool(flags & _ERROR),
        bitrate_switch=bool(flags & _BRS),
        error_state_indicator=bool(flags & _ESI),
        dlc=n,
        data=data[:n],
        channel=channel,
        is_rx=True,
    )


class PeersBus(can.BusABC):
    """A member of a ``peers`` channel (see the module docstring)."""

    def __init__(
        self,
        channel: str | os.PathLike[str] | None = None,
        *,
        receive_own_messages: bool = False,
        **kwargs: Any,
    ) -> None:
        if channel is None or str(channel) == "":
            raise UsageError("the peers interface needs a channel: a directory path")
        self.dir = Path(channel)
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UsageError(f"peers channel {self.dir}: {exc.strerror}") from None
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF)
        except OSError:
            pass  # the kernel's default, then
        self.sock.bind((LOOPBACK, 0))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.path = self.dir / f"{os.getpid()}-{next(_COUNTER)}-{self.port}.peer"
        self.path.touch()
        self.receive_own_messages = receive_own_messages
        self.channel_info = f"peers {self.dir}"
        self.dropped = 0
        self._peers: list[int] = []
        self._listed_at: int | None = None
        self._own: list[Message] = []
        super().__init__(channel=str(self.dir), **kwargs)

    def fileno(self) -> int:
        return self.sock.fileno()

    def _members(self) -> list[int]:
        """The other members' ports, re-listed when the roll changed."""
        try:
            stamp = os.stat(self.dir).st_mtime_ns
        except OSError:
            return self._peers
        if stamp != self._listed_at:
            self._listed_at = stamp
            ports = []
            for name in os.listdir(self.dir):
                parts = name.removesuffix(".peer").split("-")
                if (
                    not name.endswith(".peer")
                    or len(parts) != 3
                    or not all(map(str.isdigit, parts))
                ):
                    continue
                pid, _, port = (int(x) for x in parts)
                if not _alive(pid):
                    _remove(self.dir / name)
                elif port != self.port:
                    ports.append(port)
            self._peers = ports
        return self._peers

    def send(self, msg: Message, timeout: float | None = None) -> None:
        if self._is_shutdown:
            raise CanOperationError("the bus is shut down")
        msg.timestamp = time.time()
        raw = encode(msg)
        for port in self._members():
            try:
                self.sock.sendto(raw, (LOOPBACK, port))
            except BlockingIOError:
                self.dropped += 1  # our own send buffer full: this receiver loses the frame
            except OSError as exc:
                if exc.errno != errno.ECONNREFUSED:  # a closed port's late ICMP: it is gone
                    raise CanOperationError(f"peers send to port {port}: {exc.strerror}") from None
        if self.receive_own_messages:
            echo = decode(raw, str(self.dir))
            echo.is_rx = False
            self._own.append(echo)

    def _recv_internal(self, timeout: float | None) -> tuple[Message | None, bool]:
        if self._own:
            return self._own.pop(0), False
        end = None if timeout is None else time.monotonic() + timeout
        while True:
            try:
                raw = self.sock.recv(FRAME.size)
                return decode(raw, str(self.dir)), False
            except BlockingIOError:
                pass
            except ConnectionRefusedError:  # an ICMP for an earlier send to a gone member
                continue
            except OSError as exc:
                raise CanOperationError(f"peers receive: {exc.strerror}") from None
            left = None if end is None else end - time.monotonic()
            if left is not None and left <= 0:
                return None, False
            ready, _, _ = select.select([self.sock], [], [], left)
            if not ready:
                return None, False

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        self.sock.close()
        _remove(self.path)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # another user's live process
    return True


def _remove(path: Path) -> None:
    try:
        path.unlink()
    except OSError:
        pass
