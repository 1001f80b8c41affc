"""Fault specifications: ``NAME[:key=value,...]`` (the CLI) or a ``[[fault]]`` table (a scenario).

A fault acts on one node's bus connection (``node``), on what that node
receives (``rx``) or sends (``tx``), within time windows, drawing from its
own seeded random stream.  The names and their parameters (defaults in
brackets):

==================  ====  ===============================================================
name                side  what it does (its own parameters)
==================  ====  ===============================================================
``drop``            rx    loses a frame with probability ``p`` [0.1]; ``burst`` [1] frames
                          in a row once it starts
``delay``           rx    holds a frame ``periods`` [2] periods with probability ``p``
``duplicate``       rx    delivers a frame twice with probability ``p``
``reorder``         rx    swaps a frame with the next of its id, probability ``p``
``bitflip``         rx    flips ``bits`` [1] distinct bits of the payload, probability ``p``
``freeze-counter``  rx    the sender's alive counter stuck (CRC recomputed: only the
                          counter is wrong), in the windows
``skip-counter``    rx    the alive counter runs ahead of time: ``step`` [2] counts per
                          frame from the window's first frame on (CRC recomputed)
``bad-crc``         rx    the CRC byte wrong (payload and counter intact), probability
                          ``p`` [1]
``replay``          rx    beside the frame, a copy of the one ``age`` [15] frames older of
                          its id, probability ``p``, before or after it at random
``out-of-range``    rx    a signal beyond its DBC range, E2E intact, probability ``p``
``flood``           rx    ``rate`` [20] frames per period on unknown ids (``ids``: fixed)
``malformed``       rx    ``rate`` [5] frames per period on the node's own ids of ``kind``
                          [length]: length, remote, extended, fd, error
``send-fail``       tx    the node's send raises ``can.CanError``, probability ``p``
``silent``          tx    every frame the node sends is lost, in the windows
``stall``           tx    every frame the node sends is held in the windows, then all go
                          at once (a task that stalled, then flushed its queue)
==================  ====  ===============================================================

Common parameters: ``node`` (plant, firmware, host, xcp: the calibration
master's bus; default per fault: firmware for rx faults, plant for
``silent``, firmware for ``stall`` and ``send-fail``), ``ids`` (frame ids,
``0x100/0x120`` on the command line, a list in TOML; default: the protected
frames the node receives), and the windows: ``from`` and ``to`` (s, default
the whole run), or ``at`` N instants, one at a random time in the first
half of each of N equal slots of the run, each ``for`` [0.05] s long.  ``p``
is a probability in [0, 1], ``rate`` an integer of frames per period.
"""

from __future__ import annotations

import math
import random
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import dbc
from host.base.errors import InputError

NODES = ("plant", "firmware", "host", "xcp")
RX_IDS: dict[str, tuple[int, ...]] = {
    "plant": (dbc.VALVE_COMMAND_ID,),
    "firmware": (dbc.PLANT_FEEDBACK_ID, dbc.SETPOINT_ID),
    "host": (dbc.CONTROLLER_STATUS_ID,),
    "xcp": (dbc.XCP_SLAVE_ID,),
}
"""What each node takes from the bus: the default ``ids`` of an rx fault on it."""
MALFORMED_KINDS = ("length", "remote", "extended", "fd", "error")
MAX_RATE = 1000
"""Injected frames per period at most (100,000 frames/s)."""


@dataclass(frozen=True)
class FaultKind:
    side: str
    node: str
    params: dict[str, float]
    """Own parameters and their defaults."""


KINDS: dict[str, FaultKind] = {
    "drop": FaultKind("rx", "firmware", {"p": 0.1, "burst": 1}),
    "delay": FaultKind("rx", "firmware", {"p": 0.1, "periods": 2}),
    "duplicate": FaultKind("rx", "firmware", {"p": 0.1}),
    "reorder": FaultKind("rx", "firmware", {"p": 0.1}),
    "bitflip": FaultKind("rx", "firmware", {"p": 0.1, "bits": 1}),
    "freeze-counter": FaultKind("rx", "firmware", {}),
    "skip-counter": FaultKind("rx", "firmware", {"step": 2}),
    "bad-crc": FaultKind("rx", "firmware", {"p": 1.0}),
    "replay": FaultKind("rx", "firmware", {"p": 0.1, "age": 15}),
    "out-of-range": FaultKind("rx", "firmware", {"p": 0.1}),
    "flood": FaultKind("rx", "firmware", {"rate": 20}),
    "malformed": FaultKind("rx", "firmware", {"rate": 5}),
    "send-fail": FaultKind("tx", "firmware", {"p": 0.1}),
    "silent": FaultKind("tx", "plant", {}),
    "stall": FaultKind("tx", "firmware", {}),
}
WINDOW_KEYS = ("from", "to", "at", "for")
INT_PARAMS = ("burst", "periods", "bits", "age", "rate", "at", "step")


class FaultSpecError(InputError):
    """A fault that cannot be used; one line naming it and the parameter."""


@dataclass(frozen=True)
class FaultSpec:
    """One fault as written: its name, node, ids, own parameters and window settings."""

    name: str
    node: str
    ids: tuple[int, ...] | None
    params: dict[str, float] = field(default_factory=dict)
    kind: str = "length"
    """``malformed`` only: which kind of malformed frame."""
    t_from: float = 0.0
    t_to: float = math.inf
    at: int = 0
    for_s: float = 0.05

    @property
    def side(self) -> str:
        return KINDS[self.name].side

    def windows(self, span_s: float, rng: random.Random) -> list[tuple[float, float]]:
        """The fault's active intervals [start, end) in seconds of a run ``span_s`` long."""
        if not self.at:
            return [(self.t_from, min(self.t_to, span_s))]
        slot = span_s / self.at
        return [
            (t0, t0 + self.for_s)
            for i in range(self.at)
            for t0 in [i * slot + rng.uniform(0.0, max(slot / 2 - self.for_s, 0.0))]
        ]

    def describe(self) -> str:
        own = ",".join(f"{k}={_fmt(v)}" for k, v in self.params.items())
        if self.name == "malformed":
            own = f"kind={self.kind}" + (f",{own}" if own else "")
        ids = "/".join(f"0x{i:03X}" for i in self.ids) if self.ids is not None else "default"
        return f"{self.name}:{own + ',' if own else ''}node={self.node},ids={ids}"


def _fmt(v: float) -> str:
    return str(int(v)) if float(v).is_integer() else f"{v:g}"


def parse(text: str) -> FaultSpec:
    """``drop:p=0.1,ids=0x100`` -> a FaultSpec (FaultSpecError naming what is wrong)."""
    name, _, rest = text.strip().partition(":")
    values: dict[str, Any] = {}
    for item in filter(None, (s.strip() for s in rest.split(","))):
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise FaultSpecError(f"fault {text!r}: expected key=value, got {item!r}")
        if key.strip() in values:  # the last would win unseen
            raise FaultSpecError(f"fault {text!r}: {key.strip()!r} given twice")
        values[key.strip()] = value.strip()
    return from_mapping(name.strip(), values, where=f"fault {name.strip()!r}")


def parse_many(text: str) -> list[FaultSpec]:
    """``drop:p=0.1;bitflip:bits=2`` (the ``faults`` bus keyword) -> FaultSpecs."""
    return [parse(t) for t in text.split(";") if t.strip()]


def from_mapping(name: str, values: Mapping[str, object], *, where: str) -> FaultSpec:
    """A fault from its name and raw parameter values (CLI text or TOML values)."""
    if name not in KINDS:
        raise FaultSpecError(f"{where}: unknown fault; one of {', '.join(KINDS)}")
    kind = KINDS[name]
    values = dict(values)
    node = values.pop("node", kind.node)
    if node not in NODES:
        raise FaultSpecError(f"{where}.node: one of {', '.join(NODES)}, got {node!r}")
    if node == "host" and kind.side == "rx":
        raise FaultSpecError(
            f"{where}.node: the host's receiving connection is the bench's trace; "
            "an rx fault goes on plant, firmware or xcp"
        )
    ids = _ids(values.pop("ids", None), f"{where}.ids")
    malformed = str(values.pop("kind", "length"))
    if name == "malformed" and malformed not in MALFORMED_KINDS:
        raise FaultSpecError(f"{where}.kind: one of {', '.join(MALFORMED_KINDS)}")
    window = {k: _number(values.pop(k), f"{where}.{k}") for k in WINDOW_KEYS if k in values}
    params = dict(kind.params)
    for key, value in values.items():
        if key not in params:
            known = ", ".join([*kind.params, "node", "ids", *WINDOW_KEYS])
            raise FaultSpecError(f"{where}: unknown parameter {key!r} (known: {known})")
        params[key] = _number(value, f"{where}.{key}")
    _check(params, window, where)
    return FaultSpec(
        name=name,
        node=node,
        ids=ids,
        params=params,
        kind=malformed,
        t_from=window.get("from", 0.0),
        t_to=window.get("to", math.inf),
        at=int(window.get("at", 0)),
        for_s=window.get("for", 0.05),
    )


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool):
        raise FaultSpecError(f"{where}: expected a number, got {value!r}")
    try:
        if isinstance(value, str):
            text = value.strip().lower()
            x = float(int(text, 0)) if text.startswith("0x") else float(text)
        else:
            x = float(value)
    except (TypeError, ValueError, OverflowError):
        raise FaultSpecError(f"{where}: expected a number, got {value!r}") from None
    if not math.isfinite(x):
        raise FaultSpecError(f"{where}: expected a finite number, got {value!r}")
    return x


def _ids(value: Any, where: str) -> tuple[int, ...] | None:
    if value is None:
        return None
    items = value if isinstance(value, list) else str(value).split("/")
    out = []
    for item in items:
        try:
            i = item if isinstance(item, int) and not isinstance(item, bool) else int(str(item), 0)
        except ValueError:
            raise FaultSpecError(f"{where}: {item!r} is not a frame id") from None
        if not 0 <= i <= 0x7FF:
            raise FaultSpecError(f"{where}: 0x{i:X} is not an 11-bit id")
        out.append(i)
    if not out:
        raise FaultSpecError(f"{where}: no ids")
    return tuple(out)


def _check(params: dict[str, float], window: dict[str, float], where: str) -> None:
    for key in INT_PARAMS:
        for source in (params, window):
            if key in source and not float(source[key]).is_integer():
                raise FaultSpecError(f"{where}.{key}: expected a whole number")
    if "p" in params and not 0.0 <= params["p"] <= 1.0:
        raise FaultSpecError(f"{where}.p: a probability in [0, 1], got {params['p']:g}")
    bounds = {
        "burst": (1, 10_000),
        "periods": (1, 1000),
        "bits": (1, 64),
        "age": (1, 1000),
        "rate": (0, MAX_RATE),
        "step": (2, 15),
    }
    for key, (lo, hi) in bounds.items():
        if key in params and not lo <= params[key] <= hi:
            raise FaultSpecError(f"{where}.{key}: must be in [{lo}, {hi}], got {params[key]:g}")
    if window.get("from", 0.0) < 0 or window.get("to", math.inf) <= window.get("from", 0.0):
        raise FaultSpecError(f"{where}: needs 0 <= from < to")
    if not 0 <= window.get("at", 0) <= 100_000:
        raise FaultSpecError(f"{where}.at: must be in [0, 100000]")
    if not 0.0 < window.get("for", 0.05) <= 3600.0:
        raise FaultSpecError(f"{where}.for: must be in (0, 3600] s")
