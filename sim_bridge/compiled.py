"""The plant's integrator compiled with numba: the same functions as the pure-Python plant.

One source: the physics is the module-level functions of :mod:`sim_bridge.valve`,
:mod:`sim_bridge.chambers` and :mod:`sim_bridge.integrator` (:data:`PHYSICS`).
:func:`load` makes a copy of each function whose global names point to the
compiled copies of the others, compiles the copies with ``numba.njit`` and
leaves the originals untouched: they stay the pure-Python reference, and the
tests hold the two equal (bit for bit, in practice: no fast-math, the same
IEEE operations in the same order).

A compiled call is cheap only if its arguments are: tuples of floats (not
lists, which numba would reflect), plain ints and floats.  The entry point
(:func:`advance_tuples`) takes the state as tuples, makes the lists the
physics works on, and returns :class:`~sim_bridge.integrator.Advance`; it
runs uncompiled too.

Each Runge-Kutta pair gets a compiled copy of its own, in which the other
pair's step function is this pair's: :func:`~sim_bridge.integrator.advance`
branches on the pair at run time, and without this numba would compile both
pairs' steps (seconds) to run one.

Machine code is cached on disk (``cache=True``), under a directory named by
a hash of the compiled source files (:func:`cache_dir`): numba checks only
the source file of each function it caches, not those of the functions it
calls, and a cache per content hash keeps an edit of ``valve.py`` from
reusing a stale ``derivatives``.  The first use compiles (seconds); later
processes load the cache.

If numba is not installed, or cannot compile, :func:`load` or
:class:`CompiledIntegrator` raises :class:`CompileUnavailable` with a
one-line reason, and :class:`~sim_bridge.plant.Plant` runs in pure Python.

A compile takes longer than a whole run of a shipped scenario with the
pure-Python plant, and the two give the same trace.  So a command that
would otherwise wait for it can ask :func:`choose` instead: the compiled
plant if its machine code is cached (:func:`ready`), else the pure plant for
this run while a process of its own compiles the cache for the next runs
(:func:`compile_in_background`, one at a time per cache, under a lock).
"""

from __future__ import annotations

import fcntl
import functools
import hashlib
import importlib.util
import os
import subprocess
import sys
import types
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from sim_bridge import chambers, integrator, valve
from sim_bridge.chambers import (
    ModelConstants,
    constants_tuple,
    derivatives,
    held_input,
    model_constants,
)
from sim_bridge.integrator import PAIRS, Advance, advance
from sim_bridge.params import PlantParams

PHYSICS: dict[types.ModuleType, tuple[str, ...]] = {
    valve: ("orifice_area", "series_area", "effective_areas", "mass_flow"),
    chambers: ("held_input", "derivatives"),
    integrator: (
        "bs32_step", "dp54_step", "error_norm", "grown_step", "shrunk_step", "impact_retry",
        "pull_off_force", "lift_off_retry", "follow_stop", "settled_stop", "keep_air_mass",
        "advance", "come_to_rest",
    ),
}  # fmt: skip
"""The functions compiled, by the module that owns them: every function the entry point reaches."""

STEP_FUNCTIONS = {"bs32": "bs32_step", "dp54": "dp54_step"}
_LOCALS: dict[str, dict[str, Any]] = {"advance": {"stop": "int64"}}
"""Local types numba is told: the rod mode assigned a constant (``stop = FREE``) would
otherwise be a literal, and the calls made with it would compile a second ``derivatives``."""


class CompileUnavailable(RuntimeError):
    """The compiled plant cannot run here; the message says why in one line."""


def advance_tuples(
    pair: int, y: tuple, dydt: tuple, fresh: bool, h: float, duration_s: float, stop: int,
    s_target: float, inv_m: float, f_gravity: float, c: tuple, atol: tuple, rtol: float,
    clamp_tolerance_m: float,
) -> Advance:  # fmt: skip
    """:func:`~sim_bridge.integrator.advance` from tuples, the input made by
    :func:`~sim_bridge.chambers.held_input`.

    ``dydt``: ``f(y)`` in mode ``stop``, unless ``fresh`` (then any tuple of
    N_STATES floats: it is computed here).
    """
    u = held_input(s_target, inv_m, f_gravity, c)
    ys = list(y)
    k1 = derivatives(ys, c, u, stop) if fresh else list(dydt)
    return advance(pair, ys, k1, h, duration_s, stop, u, c, atol, rtol, clamp_tolerance_m)


# ---------------------------------------------------------------------- compiling
def cache_dir() -> Path:
    """Where the machine code is cached: one directory per content of the compiled sources.

    Under ``$NUMBA_CACHE_DIR`` if set, else the user's cache directory
    (``$XDG_CACHE_HOME`` or ``~/.cache``): ``pneubench/numba-<hash>``.
    """
    digest = hashlib.sha256()
    for mod in (*PHYSICS, sys.modules[__name__]):
        digest.update(Path(mod.__file__ or "").read_bytes())
    base = os.environ.get("NUMBA_CACHE_DIR") or os.environ.get("XDG_CACHE_HOME")
    root = Path(base) if base else Path.home() / ".cache"
    return root / "pneubench" / f"numba-{digest.hexdigest()[:16]}"


def _writable(path: Path) -> bool:
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return False
    return os.access(path, os.W_OK)


@functools.cache
def load(method: str) -> Callable[..., Advance]:
    """:func:`advance_tuples` compiled for one pair ("bs32" or "dp54"), once per process.

    The copies compile at their first call, or load from the cache.  Raises
    :class:`CompileUnavailable` if numba cannot be imported.
    """
    try:
        import numba
        from numba.core import config
    except Exception as exc:  # ImportError, or a numba/llvmlite that fails to load
        raise CompileUnavailable(f"numba is not usable: {type(exc).__name__}: {exc}") from None
    where = cache_dir()
    cache = _writable(where)
    jitted: dict[str, Any] = {}
    namespaces = []
    previous = config.CACHE_DIR  # type: ignore[attr-defined]
    config.CACHE_DIR = str(where)  # type: ignore[attr-defined]  # read as each dispatcher below sets up its cache
    try:
        for mod, names in (*PHYSICS.items(), (sys.modules[__name__], ("advance_tuples",))):
            ns = dict(vars(mod))
            namespaces.append(ns)
            for name in names:
                f = ns[name]
                copy = types.FunctionType(f.__code__, ns, f.__name__, f.__defaults__)
                copy.__qualname__ = f"{f.__qualname__}_{method}"  # its own cache entry
                copy.__module__ = f.__module__
                entry = name == "advance_tuples"
                local_types = {k: getattr(numba, v) for k, v in _LOCALS.get(name, {}).items()}
                jitted[name] = numba.njit(  # type: ignore[call-overload]
                    cache=cache, no_cpython_wrapper=not entry, locals=local_types
                )(copy)
    finally:
        config.CACHE_DIR = previous  # type: ignore[attr-defined]
    for other in STEP_FUNCTIONS.values():
        jitted[other] = jitted[STEP_FUNCTIONS[method]]
    for ns in namespaces:
        ns.update(jitted)
    return jitted["advance_tuples"]


# ---------------------------------------------------------------------- compiling in the background
def _ready_file(method: str) -> Path:
    return cache_dir() / f"ready-{method}"


def _failed_file(method: str) -> Path:
    return cache_dir() / f"failed-{method}"


def _lock_file() -> Path:
    return cache_dir() / "compile.lock"


def log_file(method: str) -> Path:
    """What the background compile of ``method`` printed (numba's warnings, a failure)."""
    return cache_dir() / f"compile-{method}.log"


def ready(method: str) -> bool:
    """Whether ``method``'s machine code is in the cache (a process loads it in about a second).

    Marked by the first :class:`CompiledIntegrator` of ``method`` that ran in
    this cache, so a compile killed halfway is not taken for a cache.
    """
    return _ready_file(method).is_file()


def _mark(path: Path, text: str) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
        tmp.write_text(text)
        os.replace(tmp, path)
    except OSError:  # a read-only cache: the next process compiles again (as numba would)
        pass


def compiling() -> int | None:
    """The pid of the process compiling in this cache now, or None."""
    try:
        fd = os.open(_lock_file(), os.O_RDONLY)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError:
        text = os.pread(fd, 32, 0).decode(errors="replace").strip()
        return int(text) if text.isdigit() else -1
    finally:
        os.close(fd)
    return None


def compile_in_background(method: str) -> int | None:
    """Start a process that compiles ``method`` into the cache; its pid (None: one runs already).

    The process runs at a lower priority (nice 10), in a session of its own (it
    outlives the command that started it, as a build would), writes
    :func:`log_file`, and exits at once if another holds the cache's lock.
    """
    if compiling() is not None:
        return None
    where = cache_dir()
    where.mkdir(parents=True, exist_ok=True)
    root = str(Path(__file__).resolve().parent.parent)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        p for p in (root, os.environ.get("PYTHONPATH", "")) if p)}  # fmt: skip
    with open(log_file(method), "wb") as log:
        child = subprocess.Popen(
            [sys.executable, "-c", "import os, sys; os.nice(10); "
             "from sim_bridge.compiled import warm; sys.exit(warm(sys.argv[1]))", method],
            stdin=subprocess.DEVNULL, stdout=log, stderr=log, env=env,
            start_new_session=True, close_fds=True,
        )  # fmt: skip
    return child.pid


def warm(method: str) -> int:
    """The background compile: ``method``'s machine code into the cache, under the cache's lock.

    Exit status 0 when compiled (or another process holds the lock), 1 when
    numba cannot compile here (the reason in ``failed-METHOD``, which
    :func:`choose` reports instead of compiling again).
    """
    path = _lock_file()
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return 0  # another process compiles this cache (its pid stays in the file)
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode(), 0)

        try:
            CompiledIntegrator(model_constants(PlantParams()), method, (1e-8,) * 7)
        except CompileUnavailable as exc:
            _mark(_failed_file(method), str(exc))
            print(exc, file=sys.stderr)
            return 1
        return 0
    finally:
        os.ftruncate(fd, 0)
        os.close(fd)


WORTH_TICKS = 20_000
"""The fewest periods a run needs for the compiled plant to repay loading it.

Loading numba and the cached plant takes a process about 1.1 s; in the
bench the compiled plant saves about 56 us a period (paper-tracking: 264
against 320 us a tick), so a run shorter than about 200 s of simulated time
finishes sooner with the pure plant (whole process, ``pneubench run`` of
paper-tracking: 3.0 s against 4.0 s, and 95 against 213 MiB)."""


def choose(
    method: str, *, ticks: int | None = None, start: Callable[[str], int | None] | None = None
) -> tuple[str, str]:
    """The plant a run should use now: ("compiled" | "pure", a one-line note, "" for none).

    Pure Python, without a note, for a run of fewer than :data:`WORTH_TICKS`
    ``ticks`` (None: a run of unknown length, worth it); else compiled if
    ``method``'s machine code is cached, or if the cache cannot be written
    (each run compiles for itself, as numba does then); pure Python if numba is not
    installed or failed to compile in this cache; otherwise pure Python for
    this run while :func:`compile_in_background` (or ``start``) builds the
    cache for the next runs.
    """
    if ticks is not None and ticks < WORTH_TICKS:
        return "pure", ""
    if ready(method):
        return "compiled", ""
    if not _writable(cache_dir()):  # nothing a background compile could keep: compile here
        return "compiled", ""
    if importlib.util.find_spec("numba") is None:
        return "pure", "numba is not installed"
    failed = _failed_file(method)
    if failed.is_file():
        reason = failed.read_text(errors="replace").strip().splitlines()[:1]
        return "pure", f"{reason[0] if reason else 'numba could not compile the plant'} ({failed})"
    running = compiling()
    if running is not None:
        who = f"pid {running}" if running > 0 else "another process"
        return "pure", f"its compiled code is not cached yet; {who} is compiling it"
    pid = (start or compile_in_background)(method)
    return "pure", (
        f"its compiled code is not cached yet: compiling it in the background for the next "
        f"runs, pid {pid}, log {log_file(method)}; --plant compiled waits for it"
    )


class CompiledIntegrator:
    """The compiled twin of :class:`sim_bridge.integrator.Integrator` (the same ``advance``).

    Compiles (or loads the cache) on construction, with a first call, so that
    a failure shows here and not in the middle of a run.

    Raises
    ------
    CompileUnavailable
        numba is not installed or cannot compile the plant here.
    """

    compiled = True

    def __init__(self, constants: ModelConstants, method: str, atol: Sequence[float]) -> None:
        self._c = constants_tuple(constants)
        self._pair = PAIRS[method]
        self._atol = tuple(float(a) for a in atol)
        self._entry = load(method)
        try:  # a zero-length hold: compiles (or loads) without integrating anything
            y = (0.0, 0.0, 1e5, 1e5, 293.15, 293.15, 0.0, 0.0, 0.0)
            self._entry(self._pair, y, y, True, 1e-4, 0.0, 0, 0.0, 0.1, 0.0, self._c,
                        self._atol, 1e-6, 1e-7)  # fmt: skip
        except Exception as exc:  # numba's errors have many types
            text = str(exc).strip()
            first = text.splitlines()[0] if text else type(exc).__name__
            raise CompileUnavailable(f"numba could not compile the plant: {first}") from None
        if not ready(method):
            _mark(_ready_file(method), f"{os.getpid()}\n")

    def advance(
        self, y: list[float], dydt: list[float] | None, h: float, duration_s: float, stop: int,
        s_target: float, inv_m: float, f_gravity: float, rtol: float, clamp_tolerance_m: float,
    ) -> Advance:  # fmt: skip
        """As :meth:`sim_bridge.integrator.Integrator.advance`, compiled."""
        ys = tuple(y)
        return self._entry(
            self._pair, ys, ys if dydt is None else tuple(dydt), dydt is None, h, duration_s,
            stop, s_target, inv_m, f_gravity, self._c, self._atol, rtol, clamp_tolerance_m,
        )  # fmt: skip
