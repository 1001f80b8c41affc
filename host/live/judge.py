"""The verdict so far: what a run's metrics say of its finished part, while it runs.

The judgement is the one a finished run gets (:func:`host.analysis.results.assemble`:
its events and its verdict), on the frames recorded so far, with the scenario cut
where the part that can be judged ends:

- a scenario with steps: at the last setpoint step that has begun, so that every
  step judged is a whole step (the one in progress has not had its time to settle);
- a scenario without steps (holds, ramps, sines): at the newest complete tick (it is
  judged tick by tick).

So a SAFE entry, a silent node, a refused commit shows as it happens (at the next
judgement), and a step that did not settle within +-2 mm shows once the next step
begins.  :class:`Pacer` keeps the judgement's cost to a share of one core: the next
one waits at least ``COST_FACTOR`` times as long as the last took.  In lock-step that
share is taken from the bench itself (the judge runs in the bench's process, under the
same interpreter lock), so it is kept small: 5 %.

:class:`FrameLog` keeps the frames judged as arrays (:class:`host.analysis.frames.FrameTable`),
converted once each as they come, not all again at every judgement: the conversion was
half of a judgement's cost (benchmarks/live.py).
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np

from host.analysis.frames import Frames, FrameTable
from host.analysis.metrics import STEP_MIN_M
from host.analysis.metrics_types import EventRecord
from host.analysis.results import assemble
from host.analysis.trace import Record
from host.scenarios.scenario import Scenario

COST_FACTOR = 20.0
"""A judgement is made at most every ``COST_FACTOR`` times its own cost (<= 5 % of a core)."""
MIN_INTERVAL_S = 0.5
"""...and at most twice a second."""


@dataclass(frozen=True)
class SoFar:
    """The judgement of a run's first ``ticks`` ticks."""

    ticks: int
    """Ticks judged (tick 0 to ``ticks - 1``)."""
    verdict: str
    """``pass`` or ``fail``, as metrics.json's ``verdict`` would say of that part."""
    problems: list[str]
    events: list[EventRecord]
    steps_judged: int
    metrics: dict[str, Any] = field(repr=False)


def step_starts(reference: Sequence[float]) -> list[int]:
    """Ticks at which the setpoint jumps by :data:`STEP_MIN_M` or more (a step begins)."""
    return [
        k for k in range(1, len(reference)) if abs(reference[k] - reference[k - 1]) >= STEP_MIN_M
    ]


def judged_ticks(sc: Scenario, done: int) -> tuple[int, int]:
    """How many ticks can be judged when ``done`` ticks are complete, and the steps in them."""
    starts = step_starts(sc.reference)
    if not starts:
        return done, 0
    if done >= len(sc.reference):  # the run is over: its last step ran to the end
        return done, len(starts)
    begun = [k for k in starts if k <= done]
    if not begun:
        return 0, 0
    return begun[-1], len(begun) - 1


class FrameLog:
    """A run's frames so far as one :class:`FrameTable`, each frame converted once.

    :meth:`add` takes the frames that came since the last call (records, in recording
    order); :meth:`table` is every frame added, in that order.
    """

    def __init__(self) -> None:
        self._chunks: list[FrameTable] = []
        self._n = 0

    def __len__(self) -> int:
        return self._n

    def add(self, records: Sequence[Record]) -> None:
        if records:
            self._chunks.append(FrameTable.from_records(records))
            self._n += len(records)

    def table(self) -> FrameTable:
        chunks = self._chunks
        if not chunks:
            return FrameTable.from_records([])
        if len(chunks) > 1:
            width = max(c.data.shape[1] for c in chunks)
            data = [np.pad(c.data, ((0, 0), (0, width - c.data.shape[1]))) for c in chunks]
            chunks[:] = [
                FrameTable(
                    np.concatenate([c.t_s for c in chunks]),
                    np.concatenate([c.can_id for c in chunks]),
                    np.concatenate([c.length for c in chunks]),
                    np.concatenate(data),
                )
            ]
        return chunks[0]


def so_far(
    sc: Scenario,
    records: Frames,
    *,
    done: int,
    t0: float | None,
    gain_changes: Sequence[Mapping[str, object]] | None = None,
) -> SoFar | None:
    """The judgement of the run's judgeable part (None while nothing can be judged)."""
    n, steps = judged_ticks(sc, done)
    if n <= 0 or not records:
        return None
    m, _ = assemble(
        sc.replace(reference=sc.reference[:n]),
        records if isinstance(records, FrameTable) else list(records),
        clock=None,
        processes=False,
        wall_s=None,
        nodes=None,
        gain_changes=[g for g in gain_changes or [] if cast(int, g.get("tick", 0)) < n],
        t0=t0,
    )
    return SoFar(n, str(m["verdict"]), list(m["problems"]), list(m["events"]), steps, m)


class Pacer:
    """When the next judgement is due (see the module docstring); clocks injectable."""

    def __init__(self, *, clock: Any = time.monotonic) -> None:
        self._clock = clock
        self._next = 0.0

    def due(self) -> bool:
        return self._clock() >= self._next

    def measure(self, started: float) -> None:
        """A judgement that began at ``started`` (this pacer's clock) has ended."""
        now = self._clock()
        self._next = now + max(MIN_INTERVAL_S, COST_FACTOR * (now - started))

    def now(self) -> float:
        return float(self._clock())
