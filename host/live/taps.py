"""Where the live view's frames come from, read beside the bench and never inside its loop.

- :class:`ListTap`: the lock-step bench's recorder keeps every frame of a tick in a
  list (:attr:`host.nodes.recorder.FrameRecorder.records`); the tap reads what was
  appended since its last call, from the view's own thread.  The loop does no work
  for it: a list that only grows is read by index.
- :class:`BusTap`: a python-can connection of the view's own on the bench's bus (a
  node process run's bus server), drained by a thread of its own as fast as frames
  come, so the bus server never queues for it; what it read waits in a list for
  :meth:`BusTap.poll`.  Its frames carry the bus's timestamps, as the log node's do.
"""

from __future__ import annotations

import logging
import socket
import threading
from collections.abc import Callable, Sequence

import can

from host.analysis.trace import Record

log = logging.getLogger(__name__)

RECV_TIMEOUT_S = 0.1
"""How long the tap's reader blocks in one ``recv`` (it checks for a stop between)."""
GIVE_UP_ERRORS = 20
"""Errors in a row after which the tap takes the bus for gone (its server stopped)."""


def shutdown_quietly(bus: can.BusABC) -> None:
    """Shut ``bus`` down; a connection whose far end is already gone may raise anything from
    its backend: logged, not raised, and the bus is shut down all the same.

    python-can-remote's ``RemoteBus.shutdown`` closes its websocket before it marks the bus
    shut down; when the bus server has already ended (a real-time run's feed closes its tap
    after the run), the close raises and the bus stays open: python-can's ``__del__`` then
    said "RemoteBus was not properly shut down" at exit, and the socket was left unclosed.
    So after such an error the bus is marked shut down (python-can's own ``shutdown``) and
    the connection's socket closed here.
    """
    try:
        bus.shutdown()
    except Exception as exc:  # noqa: BLE001 - any backend's error on a dead connection
        log.debug("shutdown of %s: %s", bus, exc)
        ws = getattr(getattr(bus, "remote_protocol", None), "_ws", None)
        sock = getattr(ws, "socket", None)
        if isinstance(sock, socket.socket):
            sock.close()
        can.BusABC.shutdown(bus)  # marks it shut down (python-can's __del__ reads that)


class ListTap:
    """The frames appended to ``records`` since the last :meth:`poll` (a list that only grows).

    ``records`` is a callable so that the tap can be made before the bench has built
    its recorder (None until then).
    """

    def __init__(self, records: Callable[[], Sequence[Record] | None]) -> None:
        self._records = records
        self._cursor = 0

    def poll(self) -> list[Record]:
        records = self._records()
        if records is None:
            return []
        n = len(records)
        out = records[self._cursor : n]
        self._cursor = n
        return out if isinstance(out, list) else list(out)

    def close(self) -> None:
        pass


class BusTap:
    """Reads a bus of its own in a thread; :meth:`poll` returns what came since the last call.

    Parameters
    ----------
    bus : can.BusABC
        An open bus connection, the tap's alone (shut down by :meth:`close`).
    """

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.errors = 0
        self._buf: list[Record] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, name="live-bus-tap", daemon=True)
        self._thread.start()

    def _read(self) -> None:
        recv = self.bus.recv
        in_row = 0
        while not self._stop.is_set():
            try:
                msg = recv(timeout=RECV_TIMEOUT_S)
            except Exception:  # noqa: BLE001 - a backend's error: the bus is going or gone
                if self._stop.is_set():
                    return
                self.errors += 1
                in_row += 1
                if in_row >= GIVE_UP_ERRORS:
                    return
                self._stop.wait(RECV_TIMEOUT_S)
                continue
            in_row = 0
            if msg is None or msg.is_error_frame:
                continue
            rec = Record(float(msg.timestamp), int(msg.arbitration_id), bytes(msg.data))
            with self._lock:
                self._buf.append(rec)

    def poll(self) -> list[Record]:
        with self._lock:
            out, self._buf = self._buf, []
        return out

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        shutdown_quietly(self.bus)
