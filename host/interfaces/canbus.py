"""What a node takes from its CAN bus besides frames: its acceptance filter, the kernel's
receive timestamp where the bus has one, and the classes of the error frames it reports.

- **Acceptance filters.** Each node program opens its bus with ``can_filters``
  for the identifiers it reads (:func:`acceptance_filters`), as an MCU sets its
  CAN controller's acceptance filter.  On SocketCAN the kernel applies them
  (``CAN_RAW_FILTER``: a frame for no one here never wakes the node); on every
  other bus python-can applies the same filters in software, so a node sees the
  same frames on every bus.  The filters name the 11 identifier bits without
  "extended", so a 29-bit frame carrying a node's bits still reaches the node
  and is dropped and counted there (``dropped["extended"]``), as on any bus.
  Error frames pass every filter (python-can's SocketCAN bus asks the kernel
  for all of them).
- **Receive timestamps.** python-can's SocketCAN bus stamps each frame with the
  kernel's receive time (``SO_TIMESTAMPNS``, on the wall clock): the moment
  the frame reached the socket, not the moment the node got round to reading
  it.  :func:`kernel_stamped` says whether a bus does; other buses' stamps are
  the sender's or the server's, so there the node stamps arrival itself.
- **Error frames.** A CAN controller reports bus errors, error-passive and
  bus-off as error frames (``linux/can/error.h``: the class in the identifier
  bits); :func:`error_classes` names them, for counting.
- **Receive queues.** A kernel socket (SocketCAN's, or the ``peers`` interface's UDP
  socket) queues received frames until the process reads them, up to its receive buffer:
  Linux's default, 212992 bytes, holds 278 CAN frames (measured on a 6.1 kernel's vcan),
  2.2 s of a ``--time-scale 4`` run's traffic.  A frame arriving at a full queue is
  dropped by the kernel, and counted (the socket's ``sk_drops``, read with
  ``SO_MEMINFO``).  :func:`deepen_receive_queue` asks for a deeper queue where a reader
  must not lose anything (the recorders of a trace), and :func:`receive_queue` gives its size and
  drops, so a process that was not scheduled in time is seen to have lost frames.
"""

from __future__ import annotations

import socket
import struct

import can

import dbc
from host.interfaces.faultspec import RX_IDS

FILTER_IDS: dict[str, tuple[int, ...]] = {
    "plant": (*RX_IDS["plant"], dbc.EXPERIMENT_ID, dbc.EXPERIMENT_INFO_ID),
    "firmware": (
        *RX_IDS["firmware"],
        dbc.EXCITATION_ID,
        dbc.EXPERIMENT_INFO_ID,
        dbc.XCP_MASTER_ID,
    ),
    "host": (*RX_IDS["host"], dbc.PLANT_FEEDBACK_ID),
}
"""The identifiers each node program reads: what it uses (:data:`RX_IDS`), the host's
experiment frames the plant takes its payload from and the firmware checks its scenario
against, the excitation and XCP requests the firmware answers, the feedback the host
watches."""

STANDARD_MASK = 0x7FF

SO_RCVBUFFORCE = 33
"""``linux/asm-generic/socket.h``: a receive buffer past ``net.core.rmem_max``
(CAP_NET_ADMIN); Python's socket module has no name for it."""
SO_MEMINFO = 55
"""``linux/asm-generic/socket.h``: the socket's memory figures, ``SK_MEMINFO_*`` u32s."""
SK_MEMINFO_DROPS = 8
"""Index of ``sk_drops`` in ``SO_MEMINFO``: packets the kernel dropped for this socket."""
_MEMINFO = struct.Struct("9I")
RECORDER_QUEUE_BYTES = 4 << 20
"""Receive queue a recorder asks for (the logger node, the in-process bench's recorder; the
kernel reports twice this): about 10900 CAN frames, 22 s of a real-time run's traffic, 87 s
at ``--time-scale 4``.  Without CAP_NET_ADMIN the kernel caps it at ``net.core.rmem_max``."""

ERROR_CLASSES: dict[int, str] = {
    0x001: "tx_timeout",
    0x002: "lost_arbitration",
    0x004: "controller",
    0x008: "protocol",
    0x010: "transceiver",
    0x020: "no_ack",
    0x040: "bus_off",
    0x080: "bus_error",
    0x100: "restarted",
}
"""Error classes of a SocketCAN error frame (``CAN_ERR_*`` in ``linux/can/error.h``): bits
of its identifier."""


def acceptance_filters(node: str) -> list[dict[str, int]]:
    """python-can ``can_filters`` passing exactly ``node``'s identifiers (:data:`FILTER_IDS`)."""
    return [{"can_id": can_id, "can_mask": STANDARD_MASK} for can_id in FILTER_IDS[node]]


def kernel_stamped(bus: can.BusABC) -> bool:
    """True if ``bus`` stamps each frame with the kernel's receive time (python-can's
    SocketCAN bus), on the wall clock."""
    return type(bus).__module__.startswith("can.interfaces.socketcan")


def error_classes(msg: can.Message) -> list[str]:
    """The classes an error frame reports (``[]`` for a frame that is not one; ``other``
    for an error frame with no known class bit)."""
    if not msg.is_error_frame:
        return []
    found = [name for bit, name in ERROR_CLASSES.items() if msg.arbitration_id & bit]
    return found or ["other"]


def _kernel_socket(bus: object) -> socket.socket | None:
    """The kernel socket ``bus`` receives its frames on, one frame a packet (python-can's
    SocketCAN bus, the peers bus's UDP socket), else None: a bus whose queue is not the
    kernel's (virtual, in-process), or a stream (python-can-remote's TCP connection, whose
    ``sk_drops`` are segments TCP sends again, never a frame lost)."""
    for name in ("socket", "sock"):
        sock = getattr(bus, name, None)
        if isinstance(sock, socket.socket) and (
            sock.family == getattr(socket, "AF_CAN", -1) or sock.type == socket.SOCK_DGRAM
        ):
            return sock
    return None


def deepen_receive_queue(bus: object, nbytes: int) -> int | None:
    """Ask for a receive queue of ``nbytes`` on ``bus``'s kernel socket; its size after.

    ``SO_RCVBUFFORCE`` first (root or CAP_NET_ADMIN: past ``net.core.rmem_max``), else
    ``SO_RCVBUF`` (capped there by the kernel).  Returns the size the kernel reports (twice
    what is asked: it counts its own bookkeeping), None for a bus without a kernel socket.
    """
    sock = _kernel_socket(bus)
    if sock is None:
        return None
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, nbytes)
    except OSError:
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, nbytes)
        except OSError:
            pass  # the kernel's default, then: said by the size returned
    return sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)


def receive_queue(bus: object) -> dict[str, int] | None:
    """``{"bytes": size, "dropped": frames}`` of ``bus``'s kernel receive queue: its size and
    the frames the kernel dropped since the socket opened because it was full; None for a
    bus without a kernel socket (or a kernel without ``SO_MEMINFO``, before Linux 4.6)."""
    sock = _kernel_socket(bus)
    if sock is None:
        return None
    try:
        raw = sock.getsockopt(socket.SOL_SOCKET, SO_MEMINFO, _MEMINFO.size)
    except OSError:
        return None
    if len(raw) < _MEMINFO.size:
        return None
    dropped = _MEMINFO.unpack(raw)[SK_MEMINFO_DROPS]
    return {"bytes": sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF), "dropped": dropped}
