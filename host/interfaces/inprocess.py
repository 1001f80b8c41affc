"""``inprocess``: a python-can interface that shares frames between buses of one process.

python-can's ``virtual`` interface deep-copies every frame once per receiving
bus and passes it through a locked ``queue.Queue``; in a lock-step bench that
is the largest cost of a tick.  :class:`InProcessBus` has the same observable
behaviour (channels by name, ``receive_own_messages``, ``preserve_timestamps``,
``rx_queue_size``, filters, ``BusState``, shutdown, any number of buses on a
channel) and shares frames instead:

- **zero-copy**: ``send`` stamps the message once (its timestamp unless
  ``preserve_timestamps``, the channel, ``is_rx = True``) and appends that
  same object to every other bus's receive queue.  A sent message is treated
  as immutable: its sender and its receivers must not modify it (python-can's
  own ``send_periodic`` tasks modify theirs, so this bus copies what they
  send).  The sender's own echo (``receive_own_messages``) is the one copy,
  with ``is_rx = False``.
- **no locks in lock-step**: a receive queue is a ``collections.deque``;
  appending and popping are atomic in CPython, so ``send`` and a
  ``recv(timeout=0)`` take no lock.  Only a ``recv`` that has to wait takes
  its bus's condition, and a ``send`` wakes it.  Without filters, ``recv``
  returns a queued frame without going through ``BusABC.recv``'s loop.

Thread safety, precisely:

- ``send`` may be called from any thread, also while other threads receive;
  each sender's frames arrive in its order; frames of concurrent senders
  interleave, as on a bus.
- ``recv`` with a timeout (or None) may wait in one thread while others send:
  python-can's ``Notifier`` (the bench's XCP slave) and pyxcp's listener
  thread read this way.  Each frame goes to exactly one ``recv`` of a bus,
  whichever thread calls it.
- ``shutdown`` may be called from any thread; a ``recv`` waiting on that bus
  wakes and raises ``CanOperationError``, as any later call on it does.
- Opening and shutting down buses of a channel is locked (rare); ``send``
  reads the channel's members as one immutable tuple.
- Not safe, by contract: changing a ``Message`` after it was sent.

Two differences from ``virtual``, both where it would block:

- a full receive queue (``rx_queue_size``) refuses a frame at once, whatever
  ``send``'s timeout (``virtual`` blocks up to the timeout, forever with
  None): a lock-step run has no other thread to drain the queue.  The frame
  still reaches every other bus, and ``send`` then raises
  ``CanOperationError``, as ``virtual`` does;
- a ``recv`` waiting on a bus that another thread shuts down raises
  ``CanOperationError`` at once (``virtual`` returns None at the end of the
  timeout, and raises on the next call).

Registered under python-can's ``can.interface`` entry point (pyproject.toml),
so ``can.Bus(interface="inprocess", channel=...)``, ``-i inprocess`` and
python-can configuration contexts open it.  Like ``virtual``, it lives inside
one process.
"""

from __future__ import annotations

import collections
import copy
import threading
import time
from collections.abc import Hashable, Sequence
from random import randint
from typing import Any

import can
import can.bus
from can import CanOperationError, CanProtocol, Message
from can.broadcastmanager import CyclicSendTaskABC, ThreadBasedCyclicSendTask

from host.base.errors import UsageError

_LOG = can.bus.LOG  # BusABC.recv logs each frame received here, at RECV_LOGGING_LEVEL

INTERFACE = "inprocess"
"""The interface name python-can knows this bus by (the entry point in pyproject.toml)."""
IN_PROCESS_INTERFACES = ("virtual", INTERFACE)
"""python-can interfaces whose buses exist only inside one process."""


class _Channel:
    """The buses open on one channel, as an immutable tuple replaced on open and shutdown."""

    __slots__ = ("members",)

    def __init__(self) -> None:
        self.members: tuple[InProcessBus, ...] = ()


_channels: dict[Hashable, _Channel] = {}
_channels_lock = threading.Lock()


class InProcessBus(can.BusABC):
    """A bus of an in-process channel that shares frames with the other buses on it.

    Parameters
    ----------
    channel : hashable
        Buses opened with the same channel in one process see each other's frames.
    receive_own_messages : bool
        Also receive the frames this bus sends (a copy, ``is_rx = False``).
    rx_queue_size : int >= 0
        Frames the receive queue holds before it refuses more; 0: no limit.
    preserve_timestamps : bool
        Keep the timestamp the sender set; else stamp ``time.time()`` on send.
    protocol : can.CanProtocol
        Reported by :attr:`protocol`; it changes nothing else.
    **kwargs
        For :class:`can.BusABC` (``can_filters``).
    """

    def __init__(
        self,
        channel: str | int = "channel-0",
        receive_own_messages: bool = False,
        rx_queue_size: int = 0,
        preserve_timestamps: bool = False,
        protocol: CanProtocol = CanProtocol.CAN_20,
        **kwargs: Any,
    ) -> None:
        if rx_queue_size < 0:
            raise UsageError(f"rx_queue_size must be >= 0, got {rx_queue_size}")
        super().__init__(channel=channel, receive_own_messages=receive_own_messages, **kwargs)
        self.channel_id = channel
        self.channel_info = f"In-process bus channel {channel}"
        self._can_protocol = protocol
        self.receive_own_messages = receive_own_messages
        self.preserve_timestamps = preserve_timestamps
        self._rx_queue_size = rx_queue_size
        self._queue: collections.deque[Message] = collections.deque()
        self._wakeup = threading.Condition(threading.Lock())
        self._waiting = 0
        self._open = True
        with _channels_lock:
            self._channel = _channels.setdefault(channel, _Channel())
            self._channel.members += (self,)

    # ------------------------------------------------------------------ transmit
    def send(self, msg: Message, timeout: float | None = None) -> None:
        """Share ``msg`` with every other bus of the channel (see the module docstring)."""
        if not self._open:
            raise CanOperationError("Cannot operate on a closed bus")
        if not self.preserve_timestamps:
            msg.timestamp = time.time()
        msg.channel = self.channel_id
        msg.is_rx = True
        refused = False
        for bus in self._channel.members:
            if bus is self:
                if not self.receive_own_messages:
                    continue
                echo = copy.copy(msg)
                echo.is_rx = False
                refused |= not bus._deliver(echo)
            else:
                refused |= not bus._deliver(msg)
        if refused:
            raise CanOperationError("Could not send message to one or more recipients")

    def _deliver(self, msg: Message) -> bool:
        """Append ``msg`` to this bus's receive queue and wake a waiting ``recv``; False if full."""
        queue = self._queue
        if self._rx_queue_size and len(queue) >= self._rx_queue_size:
            return False
        queue.append(msg)
        if self._waiting:
            with self._wakeup:
                self._wakeup.notify()
        return True

    def _send_periodic_internal(
        self,
        msgs: Sequence[Message] | Message,
        period: float,
        duration: float | None = None,
        autostart: bool = True,
        modifier_callback: Any = None,
    ) -> CyclicSendTaskABC:
        """python-can's thread-based cyclic task, sending a copy of its message each time.

        The task sends one message object over and over and lets
        ``modifier_callback`` change it in place, which a shared frame must
        not see.
        """
        return ThreadBasedCyclicSendTask(
            bus=_CopyOnSend(self),  # type: ignore[arg-type]
            lock=threading.Lock(),
            messages=msgs,
            period=period,
            duration=duration,
            autostart=autostart,
            modifier_callback=modifier_callback,
        )

    # ------------------------------------------------------------------ receive
    def recv(self, timeout: float | None = None) -> Message | None:
        """:meth:`can.BusABC.recv`, with a fast path for the lock-step loop's drains.

        Without filters, a frame already queued is returned at once, and an
        empty queue with ``timeout=0`` gives None at once: what ``BusABC.recv``
        returns then, without its clock reads and its call of
        :meth:`_recv_internal`.  Everything else (filters, waiting) is
        ``BusABC.recv``'s.
        """
        if self._filters is None and self._open:
            queue = self._queue
            if queue:
                try:
                    msg = queue.popleft()
                except IndexError:  # another thread took it
                    pass
                else:
                    if _LOG.isEnabledFor(self.RECV_LOGGING_LEVEL):
                        _LOG.log(self.RECV_LOGGING_LEVEL, "Received: %s", msg)
                    return msg
            elif timeout == 0:
                return None
        return super().recv(timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[Message | None, bool]:
        queue = self._queue
        if queue and self._open:
            try:
                return queue.popleft(), False
            except IndexError:  # another thread took it
                pass
        if not self._open:
            raise CanOperationError("Cannot operate on a closed bus")
        if timeout is not None and timeout <= 0:
            return None, False
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._wakeup:
            self._waiting += 1
            try:
                while not queue:
                    if not self._open:
                        raise CanOperationError("Cannot operate on a closed bus")
                    remaining = None if deadline is None else deadline - time.monotonic()
                    if remaining is not None and remaining <= 0:
                        return None, False
                    self._wakeup.wait(remaining)
            finally:
                self._waiting -= 1
        try:
            return queue.popleft(), False
        except IndexError:
            return None, False

    # ------------------------------------------------------------------ life cycle
    def shutdown(self) -> None:
        """Leave the channel; frames still queued are dropped, a waiting ``recv`` raises."""
        super().shutdown()
        if not self._open:
            return
        self._open = False
        self._queue.clear()
        with _channels_lock:
            self._channel.members = tuple(b for b in self._channel.members if b is not self)
            if not self._channel.members and _channels.get(self.channel_id) is self._channel:
                del _channels[self.channel_id]
        with self._wakeup:
            self._wakeup.notify_all()

    @staticmethod
    def _detect_available_configs() -> list[can.typechecking.AutoDetectedConfig]:
        """The channels in use, and one unused channel."""
        with _channels_lock:
            used = list(_channels)
        extra = f"channel-{randint(0, 9999)}"
        while extra in used:
            extra = f"channel-{randint(0, 9999)}"
        return [
            {"interface": INTERFACE, "channel": ch}  # type: ignore[typeddict-item]
            for ch in [*used, extra]
        ]


class _CopyOnSend:
    """What a cyclic task sends through: a deep copy of each message (data included)."""

    __slots__ = ("_bus",)

    def __init__(self, bus: InProcessBus) -> None:
        self._bus = bus

    def send(self, msg: Message, timeout: float | None = None) -> None:
        self._bus.send(copy.deepcopy(msg), timeout)  # a new data bytearray too
