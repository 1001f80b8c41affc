"""The calibration tool on the bench: a scenario's ``[[gain_change]]`` entries pushed over XCP.

Each push opens its own bus connection and talks pyxcp to the firmware's
slave, as an engineer's calibration tool beside the bench would.  Two ways
to drive it:

- lock-step (the bench's loop owns the tick): :meth:`GainPusher.stage` writes
  and requests the commit between two ticks, the loop runs the tick that
  applies it, :meth:`GainPusher.confirm` verifies; so the commit applies at
  exactly the scheduled tick;
- real time (the firmware ticks on its own): :meth:`GainPusher.push` does all
  of it, polling until the firmware has applied the commit.

Every push leaves one entry in :attr:`GainPusher.log`: its time and tick, the
raw gains, and either ``applied`` with the parameters written, or the
firmware's reason for refusing the set, or the error (a push whose commit
had been requested when the error came is settled by reading the active set
back: ``applied`` is what the firmware runs, never a guess).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass

import can

from host.gains import GainsClient, GainsRejected, StagedCommit, VerifyError, XcpCommError, push
from host.gains.client import DEFAULT_TIMEOUT_S
from host.scenarios.scenario import GainChange


@dataclass
class PendingPush:
    """A push staged between two lock-step ticks, waiting for the tick that applies it."""

    entry: dict[str, object]
    bus: can.BusABC
    client: GainsClient | None = None
    staged: StagedCommit | None = None
    error: Exception | None = None
    """A failure after the commit was requested: the tick decides, :meth:`confirm` reads back."""


class GainPusher:
    """Pushes gain changes over XCP; ``open_bus()`` gives each push its own connection."""

    def __init__(
        self, open_bus: Callable[[], can.BusABC], *, timeout: float = DEFAULT_TIMEOUT_S
    ) -> None:
        self.open_bus = open_bus
        self.timeout = timeout
        self.log: list[dict[str, object]] = []
        self._lock = threading.Lock()
        self._pushing = threading.Lock()

    @staticmethod
    def _entry(change: GainChange, k: int, t: float) -> dict[str, object]:
        return {"t_s": round(t, 6), "tick": k, "gains_raw": dict(change.gains)}

    def _record(self, entry: dict[str, object]) -> dict[str, object]:
        with self._lock:
            self.log.append(entry)
        return entry

    def stage(self, change: GainChange, k: int, t: float) -> PendingPush:
        """Write and request the commit of ``change`` before tick ``k`` runs."""
        pending = PendingPush(self._entry(change, k, t), self.open_bus())
        try:
            pending.client = GainsClient(pending.bus, timeout=self.timeout).__enter__()
            pending.staged = pending.client.stage(change.gains)
        except GainsRejected as exc:
            pending.entry.update(applied=False, rejected=str(exc))
            self._close(pending)  # the session ends before the tick: nothing to confirm
            pending.client = None
        except (XcpCommError, VerifyError) as exc:
            if pending.client is None or pending.client.commit is None:
                pending.entry.update(applied=False, error=str(exc))  # nothing was committed
                self._close(pending)
            else:
                pending.error = exc  # a commit may be pending: settled after the tick
        except BaseException:
            self._close(pending)
            raise
        return pending

    def confirm(self, pending: PendingPush) -> dict[str, object]:
        """After the tick: verify the commit applied (nothing to verify for a refused set)."""
        client = pending.client
        try:
            if client is not None and (pending.staged is not None or pending.error is not None):
                try:
                    if pending.error is not None:
                        raise pending.error
                    assert pending.staged is not None
                    result = client.confirm(pending.staged)
                except (XcpCommError, VerifyError) as exc:
                    try:
                        result = client.settle(exc)
                    except (XcpCommError, VerifyError) as final:
                        pending.entry.update(applied=False, error=str(final))
                        return self._record(pending.entry)
                pending.entry.update(applied=True, written=list(result.written))
                if result.note:
                    pending.entry["note"] = result.note
        finally:
            self._close(pending)
        return self._record(pending.entry)

    def push(
        self, change: GainChange, k: int, t: float, *, source: str | None = None
    ) -> dict[str, object]:
        """The whole push against a firmware that ticks by itself (real time).

        ``source``: who asked for it, kept in the entry (``"live"``: the live page); a
        scenario's scheduled changes have none.  Every outcome is logged: applied,
        refused with the firmware's reason, or failed with the error (a failed
        read-back, another master holding the bus, a lost answer).
        """

        with self._pushing:
            return self._push(change, k, t, source)

    def wait_idle(self) -> None:
        """Return once no :meth:`push` is in flight (its entry is then in :attr:`log`)."""
        with self._pushing:
            pass

    def _push(self, change: GainChange, k: int, t: float, source: str | None) -> dict[str, object]:
        entry = self._entry(change, k, t)
        if source is not None:
            entry["source"] = source
        try:
            bus = self.open_bus()
        except (can.CanError, OSError, ValueError) as exc:
            entry.update(applied=False, error=f"the bus could not be opened: {exc}")
            return self._record(entry)
        try:
            result = push(bus, change.gains, timeout=self.timeout)
            entry.update(applied=True, written=list(result.written))
            if result.note:
                entry["note"] = result.note
        except GainsRejected as exc:
            entry.update(applied=False, rejected=str(exc))
        except (XcpCommError, VerifyError, OSError) as exc:  # MasterBusy is an OSError
            entry.update(applied=False, error=str(exc))
        finally:
            try:
                bus.shutdown()
            except Exception as exc:  # noqa: BLE001 - a backend's error on a dead connection
                entry.setdefault("note", f"the bus connection closed with an error: {exc}")
        return self._record(entry)

    @staticmethod
    def _close(pending: PendingPush) -> None:
        try:
            if pending.client is not None:
                pending.client.__exit__(None, None, None)
                pending.client = None
        finally:
            pending.bus.shutdown()  # python-can's shutdown is idempotent
