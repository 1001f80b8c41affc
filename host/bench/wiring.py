"""Each node's bus connection on a bench, through the fault layer where a fault names the node.

A fault spec (:mod:`host.interfaces.faultspec`) names the node whose connection it acts
on; :class:`NodeFaults` opens that node's bus as a ``faulty`` bus over the run's bus, on
the run's clock, with a random stream of its own (seeded from the run's seed, the node and
the connection's number), and gathers afterwards what every fault did.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Callable
from typing import Any

import can

from host.interfaces.busopts import open_bus
from host.interfaces.faultspec import FaultSpec
from host.interfaces.inprocess import INTERFACE

BusConfig = dict[str, Any]
"""Keyword arguments of ``can.Bus`` (python-can's own configuration keys)."""


def private_bus(interface: str = INTERFACE) -> BusConfig:
    """Bus options of an in-process channel of this run's own (the default bench bus).

    ``interface``: the zero-copy ``inprocess`` (default) or python-can's ``virtual``.
    """
    channel = f"pneubench-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    return {"interface": interface, "channel": channel, "preserve_timestamps": True}


class NodeFaults:
    """Each node's bus connection, through the fault layer when a fault names the node.

    ``open(node)`` opens the connection of plant, firmware, host or xcp (each
    gain push's master); with faults on that node it is a
    :class:`~host.interfaces.faulty.FaultyBus` over the run's bus, on the run's clock.
    :meth:`report` gathers what every fault did.
    """

    def __init__(
        self,
        specs: tuple[FaultSpec, ...],
        seed: int,
        bus_config: dict[str, Any],
        clock: Callable[[], float],
        span_s: float,
    ) -> None:
        self.specs = tuple(specs)
        self.seed = seed
        self.bus_config = bus_config
        self.clock = clock
        self.span_s = span_s
        self.opened: list[tuple[str, Any]] = []

    def open(self, node: str) -> can.BusABC:
        specs = [f for f in self.specs if f.node == node]
        if not specs:
            return open_bus(self.bus_config)
        n = sum(1 for name, _ in self.opened if name == node)  # each push its own streams
        bus = open_bus(
            {
                "interface": "faulty",
                "inner": self.bus_config,
                "faults": specs,
                "seed": f"{self.seed}/{node}/{n}",
                "clock": self.clock,
                "span": self.span_s,
                "node": node,
                # the recorder traces the host's own frames: those that reached the bus
                "keep_sent": node == "host",
            }
        )
        self.opened.append((node, bus))
        return bus

    def counted(self, name: str, what: str) -> int:
        """How many frames the faults named ``name`` have ``what`` (``injected``,
        ``corrupted``...) so far, summed over every connection they are on."""
        return sum(
            fault.counts[what]
            for _, bus in self.opened
            for fault in bus.faults
            if fault.spec.name == name
        )

    def report(self) -> dict[str, object]:
        """The faults, their seed, what each did (summed over a node's connections), windows."""
        by_fault: dict[str, dict[str, Any]] = {}
        windows: list[dict[str, Any]] = []
        for node, bus in self.opened:
            for fault in bus.faults:
                entry = by_fault.setdefault(
                    fault.spec.describe(),
                    {"node": node, "windows": 0, "injected": {}, "affected_periods": []},
                )
                for what, n in fault.counts.items():
                    entry["injected"][what] = entry["injected"].get(what, 0) + n
                entry["windows"] = len(fault.windows)
                entry["affected_periods"] += fault.affected()
        first: dict[str, Any] = {}
        for node, bus in self.opened:
            first.setdefault(node, bus)
        for node, bus in first.items():
            for name, a, b in bus.windows():
                windows.append({"fault": name, "node": node, "from_s": a, "to_s": round(b, 6)})
        return {"seed": self.seed, "faults": by_fault, "windows": windows}
