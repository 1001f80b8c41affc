"""Calibration in a bench test: read, push, refuse and store gains over XCP, judged.

``bench.gains`` (:class:`GainsAccess`) talks to the firmware's XCP slave as a calibration
tool would (:class:`host.gains.GainsClient` over a connection of its own on the test's
bus).  Values are physical, in the parameter table's units, by table or short name
(``{"ilc_m0": 50}``).  In lock-step the commit is staged between two ticks and the bench
runs the tick that applies it (``push(..., tick=...)``); in real time the exchange runs
beside the ticking bench.

:meth:`GainsAccess.expect_applied` and :meth:`GainsAccess.expect_refused` are the
commit rules as expectations: a refused set must leave the active set as it was (read
back over XCP, never assumed), and the firmware's reason is recorded beside the check.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from contextlib import AbstractContextManager, contextmanager
from typing import Protocol, TypeVar

import can

from firmware_model.params import PARAMS, Params
from host.analysis.verdict import Check, Verdict
from host.benchtest.record import Event, Evidence
from host.gains import GainsClient, GainsRejected, push
from host.gains.client import PushResult
from host.gains.units import format_physical, short_name, to_raw
from host.gains.units import resolve as resolve_param

T = TypeVar("T")


class Calibrated(Protocol):
    """What the calibration needs of the bench (:class:`~host.benchtest.session.BenchSession`)."""

    events: list[Event]

    @property
    def realtime(self) -> bool: ...

    @property
    def now(self) -> float: ...

    def master(self) -> AbstractContextManager[can.BusABC]: ...

    def during(self, fn: Callable[[], T]) -> T: ...

    def tick(self) -> None: ...

    def record(self, check: Check, evidence: Evidence | None, start_s: float) -> Check: ...


def raw_changes(changes: Mapping[str, float]) -> dict[str, int]:
    """Physical values by (short) name -> raw values by table name (the C type must fit)."""
    return {resolve_param(k).name: to_raw(resolve_param(k), v) for k, v in changes.items()}


def physical(params: Params) -> dict[str, float]:
    """A parameter set in physical units, by short name."""
    raw = params.as_dict()
    return {short_name(p): float(format_physical(p, raw[p.name])) for p in PARAMS}


def _describe(changes: Mapping[str, float]) -> str:
    return ", ".join(f"{k} = {v:g}" for k, v in changes.items())


class GainsAccess:
    """The firmware's calibration as a test sees it (module docstring)."""

    def __init__(self, bench: Calibrated) -> None:
        self.bench = bench

    def read(self) -> dict[str, float]:
        """The active set, physical, by short name."""
        return physical(self.read_raw())

    def read_raw(self) -> Params:
        """The active set as the firmware holds it (raw)."""

        def read() -> Params:
            with self.bench.master() as bus, GainsClient(bus) as client:
                return client.read_active()

        return self.bench.during(read)

    def push(self, changes: Mapping[str, float], *, store: bool = False) -> PushResult:
        """Write, commit and verify ``changes``; GainsRejected if the firmware refuses them."""
        raw = raw_changes(changes)
        b = self.bench
        b.events.append(Event(b.now, f"push {_describe(changes)}", "xcp"))
        if b.realtime:

            def beside() -> PushResult:
                with b.master() as bus:
                    return push(bus, raw, store=store)

            return b.during(beside)
        with b.master() as bus:
            return push(bus, raw, tick=b.tick, store=store)

    def store(self) -> None:
        """SET_REQUEST STORE_CAL_REQ: the active set into the firmware's NVM (verified)."""
        b = self.bench
        b.events.append(Event(b.now, "store", "xcp"))

        def store() -> None:
            with b.master() as bus, GainsClient(bus) as client:
                client.store()

        b.during(store)

    @contextmanager
    def session(self) -> Iterator[GainsClient]:
        """An XCP session held open (connected and unlocked) for the block; opened and closed
        between two ticks in lock-step, beside the ticking bench in real time (its calls in
        the block go through :meth:`~host.benchtest.session.BenchSession.during` likewise)."""
        b = self.bench
        with b.master() as bus:
            client = GainsClient(bus)
            b.during(client.__enter__)
            try:
                yield client
            finally:
                b.during(lambda: client.__exit__(None, None, None))

    def expect_applied(self, changes: Mapping[str, float], *, name: str = "") -> Check:
        """The firmware takes ``changes``: applied at a tick boundary and read back."""
        b = self.bench
        title = name or f"applies {_describe(changes)}"
        try:
            result = self.push(changes)
        except GainsRejected as exc:
            check = Check(title, Verdict.FAIL, f"refused: {exc}", t_s=b.now)
        else:
            written = ", ".join(result.written) or "nothing to change"
            check = Check(title, Verdict.PASS, f"applied and read back ({written})", t_s=b.now)
        return b.record(check, None, b.now)

    def expect_refused(
        self, changes: Mapping[str, float], *, rule: str | None = None, name: str = ""
    ) -> Check:
        """The firmware refuses ``changes`` (by ``rule``, a commit rule's name, if given) and
        keeps its active set (read back after the refusal)."""
        b = self.bench
        title = name or f"refuses {_describe(changes)}" + (f" ({rule})" if rule else "")
        before = self.read_raw()
        try:
            self.push(changes)
        except GainsRejected as exc:
            after = self.read_raw()
            if after != before:
                verdict, detail = Verdict.FAIL, f"refused, but the active set changed: {exc}"
            elif rule is not None and exc.rule.name != rule.upper():
                verdict, detail = Verdict.FAIL, f"refused by {exc.rule.name}, not {rule}: {exc}"
            else:
                verdict, detail = Verdict.PASS, f"refused ({exc.rule.name}), set kept: {exc}"
        else:
            verdict, detail = Verdict.FAIL, "applied: the firmware took a set it must refuse"
        return b.record(Check(title, verdict, detail, t_s=b.now), None, b.now)
