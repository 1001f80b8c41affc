"""Which engine runs a study's bench runs: the compiled kernel or the python-can bus path.

Two engines give the same frames (tests/golden/test_golden.py):

- ``kernel`` (:mod:`host.bench.kernel`): one compiled loop, the C firmware;
  for many runs (tune, sweep, compare, learn, identify's runs);
- ``bus`` (:mod:`host.bench.lockstep`): every node on python-can; the
  reference, and what ``pneubench run``, the fault experiments, real time and
  every real bus use.

:func:`resolve` decides once per study, in the process that starts it:
the kernel where it can run (the options, the C firmware, numba, and its loop
compiled or loaded from the cache here, so that workers load it), else the
bus path with a one-line note of why, which :func:`say` prints once.  Every
run of the study then names the engine it was given (:func:`run`).
"""

from __future__ import annotations

import dataclasses
import sys
from dataclasses import dataclass
from typing import Any

from host.analysis.results import RunResult
from host.base.errors import UsageError
from host.bench import kernel, lockstep
from host.bench.firmware import IMPLEMENTATIONS
from host.bench.lockstep import BenchOptions, BenchResult

ENGINES = ("kernel", "bus")
DEFAULT = "kernel"

_said: set[str] = set()


@dataclass(frozen=True)
class Resolved:
    """The engine and firmware a study's runs use, and why not the engine asked for."""

    engine: str
    firmware: str
    asked: str
    note: str | None = None

    def as_json(self) -> dict[str, str | None]:
        return dataclasses.asdict(self)


def resolve(asked: str, firmware: str | None, probe: BenchOptions) -> Resolved:
    """The engine for runs like ``probe`` (its scenario and options), ``asked`` if it can.

    ``firmware`` None: the C firmware on the kernel, the Python model on the bus
    (the bus path's default); a firmware asked for by name is kept, so the
    kernel falls back to the bus for ``python``.  Compiles the kernel's loop
    here when it is not cached.
    """
    if asked not in ENGINES:
        raise UsageError(f"unknown engine {asked!r}; one of {', '.join(ENGINES)}")
    if firmware is not None and firmware not in IMPLEMENTATIONS:
        raise UsageError(f"unknown firmware {firmware!r}; one of {', '.join(IMPLEMENTATIONS)}")
    if asked == "bus":
        return Resolved("bus", firmware or "python", asked)
    why = kernel.unsupported(dataclasses.replace(probe, firmware=firmware or "c"))
    if why is None:
        if not kernel.cached():
            print(
                "note: compiling the kernel engine's loop (once, some seconds; later runs load "
                "it from the cache)",
                file=sys.stderr,
            )
        try:
            kernel.prepare()
        except kernel.KernelUnavailable as exc:
            why = f"its loop cannot be compiled here: {exc}"
    if why is None:
        return Resolved("kernel", firmware or "c", asked)
    return Resolved(
        "bus", firmware or "python", asked, f"the kernel engine cannot run this: {why}; "
        "these runs go on the bus path (the same frames, slower)",
    )  # fmt: skip


def say(resolved: Resolved) -> None:
    """Print the fallback's note to stderr, once per process and note."""
    if resolved.note is not None and resolved.note not in _said:
        _said.add(resolved.note)
        print(f"note: {resolved.note}", file=sys.stderr)


def simulate(opts: BenchOptions, engine: str, *, keep_records: bool = True) -> RunResult:
    """One run's result on ``engine`` (as :func:`resolve` gave it), nothing written but a trace.

    ``keep_records`` False: the kernel leaves the result's records out (the bus path
    has them anyway); for a caller that reads the metrics only.
    """
    if engine == "kernel":
        return kernel.simulate(opts, keep_records=keep_records)
    return _module(engine).simulate(opts)


def run(opts: BenchOptions, engine: str) -> BenchResult:
    """One bench run on ``engine``, its metrics.json and plots written (``pneubench run``'s)."""
    return _module(engine).run(opts)


def _module(engine: str) -> Any:
    if engine == "kernel":
        return kernel
    if engine == "bus":
        return lockstep
    raise UsageError(f"unknown engine {engine!r}; one of {', '.join(ENGINES)}")
