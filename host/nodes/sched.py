"""What a real-time node process asks the OS for, and says it got: scheduling, memory, CPUs.

A hardware-in-the-loop bench holds its period because it asks the operating
system for it.  :func:`request` asks, in this order, and never fails:

1. its memory locked, first (``mlockall`` takes tens of milliseconds: not at a
   real-time priority), then a watchdog (``RLIMIT_RTTIME``, soft :data:`WATCHDOG_SOFT_S`, hard
   :data:`WATCHDOG_HARD_S` of CPU time without a blocking call): a real-time
   loop that runs away is demoted and stopped at the soft limit (SIGXCPU,
   :func:`watchdog`), killed by the kernel at the hard one, and can never
   starve the machine (this kernel's RT throttling may be off:
   ``sched_rt_runtime_us`` = ``sched_rt_period_us``);
2. ``SCHED_FIFO`` (or ``SCHED_RR``) at :data:`RT_PRIORITY` for the calling
   thread (threads it starts later inherit it), granted to root, to
   CAP_SYS_NICE and under an ``RLIMIT_RTPRIO`` limit;
3. otherwise a negative nice, :data:`NICE` (root, CAP_SYS_NICE, ``RLIMIT_NICE``);
4. the CPUs of ``cpus`` (``sched_setaffinity``), when given.

Memory is locked with ``mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT)`` (pages
stay resident once touched, nothing untouched is pulled in) where CAP_IPC_LOCK or
an unlimited ``RLIMIT_MEMLOCK`` allows it: with a limit, ``MCL_FUTURE`` would turn
a later allocation past it into a MemoryError.

What was granted comes back as :class:`Granted`, whose :meth:`Granted.note`
is the one line a run prints and keeps in metrics.json.

:class:`QuietCollector` keeps Python's cyclic garbage collector out of the
ticks: everything alive after start-up is frozen (``gc.freeze``: never
scanned again), automatic collection is off, and the loop collects the
young generations in the idle part of each period, as the automatic
thresholds would have, only later and never inside a deadline.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import dataclasses
import gc
import os
import resource
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from host.base.argtypes import Number
from host.base.options import option
from host.nodes.realtime import Percentiles

__all__ = [
    "NICE",
    "POLICIES",
    "RT_PRIORITY",
    "Granted",
    "MissContext",
    "MissFigures",
    "QuietCollector",
    "SchedRequest",
    "kernel_preemption",
    "request",
]

POLICIES = ("fifo", "rr", "nice", "off")
"""``fifo``/``rr``: a real-time class, else a negative nice; ``nice``: never a real-time
class; ``off``: ask for nothing (the run as before this module)."""
RT_PRIORITY = 10
"""Real-time priority of the node loops (1-99): above every ordinary process, below the
kernel's threaded interrupt handlers (50) and its watchdog and migration threads (99)."""
NICE = -10
"""Nice value asked for where no real-time class is granted (-20..19; lower runs first)."""
WATCHDOG_SOFT_S = 0.5
"""CPU time a real-time loop may run without blocking before it is demoted and stopped.
A node blocks on its bus every period (10 ms); its longest work, the learning ILC's
trial-end update, takes 1-3 ms."""
WATCHDOG_HARD_S = 2.0
"""The kernel's SIGKILL, for a loop stuck where the soft limit's handler cannot run."""

MCL_CURRENT, MCL_FUTURE, MCL_ONFAULT = 1, 2, 4
CAP_SYS_NICE, CAP_IPC_LOCK = 23, 14
_POLICY_NAMES = {
    getattr(os, "SCHED_OTHER", 0): "SCHED_OTHER",
    getattr(os, "SCHED_FIFO", 1): "SCHED_FIFO",
    getattr(os, "SCHED_RR", 2): "SCHED_RR",
}


def parse_cpus(text: str) -> frozenset[int]:
    """``"0-2,5"`` -> ``{0, 1, 2, 5}``; ValueError on anything else."""
    cpus: set[int] = set()
    for part in text.split(","):
        lo, sep, hi = part.strip().partition("-")
        if not lo.isdigit() or (sep and not hi.isdigit()):
            raise ValueError(f"not a CPU list: {text!r} (e.g. 0 or 0-1 or 0,2)")
        cpus.update(range(int(lo), int(hi if sep else lo) + 1))
    if not cpus:
        raise ValueError(f"not a CPU list: {text!r}")
    return frozenset(cpus)


RT_PRIORITY_ARG = Number(1, 99, integer=True)
"""A real-time priority (SCHED_FIFO and SCHED_RR take 1..99 on Linux)."""


@dataclass(frozen=True)
class SchedRequest:
    """What a node asks for (the node programs' ``--sched``, ``--rt-priority``, ``--cpus``).

    Parameters
    ----------
    policy : {"fifo", "rr", "nice", "off"}
        See :data:`POLICIES`.
    priority : int, 1..99
        The real-time priority asked for (:data:`RT_PRIORITY`).
    nice : int, -20..19
        The nice value asked for where no real-time class is granted (:data:`NICE`).
    cpus : frozenset of int or None
        CPUs to run on; None: wherever the OS puts it.
    lock_memory : bool
        Ask for locked memory.
    watchdog_s : (float, float)
        Soft and hard CPU time without blocking, s (``RLIMIT_RTTIME``).
    """

    policy: str = option(
        "fifo",
        "--sched",
        "the loop's scheduling: fifo or rr (a real-time class at --rt-priority where "
        f"the OS grants it, else nice {NICE}), nice (never a real-time class), off (ask "
        "nothing); memory locked where allowed; the grant is said in one line",
        choices=POLICIES,
    )
    priority: int = option(
        RT_PRIORITY, "--rt-priority", "real-time priority 1..99", type=RT_PRIORITY_ARG, metavar="N"
    )
    nice: int = NICE
    cpus: frozenset[int] | None = option(
        None,
        "--cpus",
        "run on these CPUs only (e.g. 1 or 0-1 or 0,2; default: any)",
        metavar="LIST",
        parse=parse_cpus,
    )
    lock_memory: bool = True
    watchdog_s: tuple[float, float] = (WATCHDOG_SOFT_S, WATCHDOG_HARD_S)

    def __post_init__(self) -> None:
        if self.policy not in POLICIES:
            raise ValueError(f"scheduling policy must be one of {', '.join(POLICIES)}")
        if not 1 <= self.priority <= 99:
            raise ValueError(f"real-time priority must be 1..99, got {self.priority}")
        if not -20 <= self.nice <= 19:
            raise ValueError(f"nice must be -20..19, got {self.nice}")
        if self.cpus is not None and not self.cpus:
            raise ValueError("cpus: name at least one CPU")

    def above(self, steps: int = 1) -> SchedRequest:
        """The same request ``steps`` real-time priorities higher (within 1..99)."""
        return dataclasses.replace(self, priority=min(max(self.priority + steps, 1), 99))

    def args(self) -> list[str]:
        """The node programs' command-line options that ask for this (for a child process)."""
        out = ["--sched", self.policy, "--rt-priority", str(self.priority)]
        if self.cpus is not None:
            out += ["--cpus", format_cpus(self.cpus)]
        return out


@dataclass
class Granted:
    """What the OS granted a node process; :meth:`note` says it in one line."""

    asked: str
    policy: str
    priority: int
    nice: int
    memory_locked: bool
    cpus: tuple[int, ...]
    refused: list[str] = field(default_factory=list)
    """One phrase per thing asked for and refused, with the OS's reason."""
    watchdog_s: tuple[float, float] | None = None
    watchdog_fired: bool = False

    @property
    def real_time(self) -> bool:
        """A real-time scheduling class was granted."""
        return self.policy in ("SCHED_FIFO", "SCHED_RR")

    @property
    def complete(self) -> bool:
        """Everything asked for was granted (``off`` asks for nothing, so it is complete)."""
        return not self.refused

    def note(self) -> str:
        """One line: ``SCHED_FIFO priority 10, memory locked, cpus 0-1, watchdog 0.5/2 s``."""
        if self.real_time:
            parts = [f"{self.policy} priority {self.priority}"]
        else:
            parts = [f"{self.policy} nice {self.nice}"]
        parts.append("memory locked" if self.memory_locked else "memory not locked")
        parts.append(f"cpus {format_cpus(self.cpus)}")
        if self.watchdog_s is not None:
            parts.append(f"watchdog {self.watchdog_s[0]:g}/{self.watchdog_s[1]:g} s")
        text = ", ".join(parts)
        if self.asked == "off":
            return f"{text} (nothing asked: --sched off)"
        if self.refused:
            text += "; refused: " + "; ".join(self.refused)
        if self.watchdog_fired:
            text += "; the watchdog fired (demoted to SCHED_OTHER)"
        return text

    def to_json(self) -> dict[str, object]:
        return {
            "asked": self.asked,
            "policy": self.policy,
            "priority": self.priority,
            "nice": self.nice,
            "memory_locked": self.memory_locked,
            "cpus": list(self.cpus),
            "refused": list(self.refused),
            "watchdog_s": list(self.watchdog_s) if self.watchdog_s else None,
            "watchdog_fired": self.watchdog_fired,
            "real_time": self.real_time,
            "note": self.note(),
        }


def format_cpus(cpus: frozenset[int] | tuple[int, ...] | set[int]) -> str:
    """``{0, 1, 2, 5}`` -> ``"0-2,5"`` (the kernel's list format)."""
    out: list[str] = []
    for c in sorted(cpus):
        if out and "-" not in out[-1] and int(out[-1]) == c - 1:
            out[-1] = f"{out[-1]}-{c}"
        elif out and "-" in out[-1] and int(out[-1].split("-")[1]) == c - 1:
            out[-1] = f"{out[-1].split('-')[0]}-{c}"
        else:
            out.append(str(c))
    return ",".join(out)


def _has_capability(bit: int) -> bool:
    """The effective capability ``bit`` (linux/capability.h) of this process."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("CapEff:"):
                    return bool(int(line.split()[1], 16) >> bit & 1)
    except OSError:
        pass
    return False


def _libc() -> ctypes.CDLL | None:
    if not sys.platform.startswith("linux"):
        return None
    return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)


def _reason(exc: OSError) -> str:
    return exc.strerror or str(exc)


def _set_watchdog(soft_s: float, hard_s: float) -> str | None:
    """``RLIMIT_RTTIME`` (us); the refusal's reason, or None when set."""
    try:
        resource.setrlimit(resource.RLIMIT_RTTIME, (round(soft_s * 1e6), round(hard_s * 1e6)))
    except (OSError, ValueError, AttributeError) as exc:
        return f"watchdog (RLIMIT_RTTIME): {exc}"
    return None


def _lock_memory() -> str | None:
    """mlockall where it cannot turn later allocations into MemoryErrors; why not, or None."""
    soft, _ = resource.getrlimit(resource.RLIMIT_MEMLOCK)
    if not _has_capability(CAP_IPC_LOCK) and soft != resource.RLIM_INFINITY:
        return f"memory lock: no CAP_IPC_LOCK and RLIMIT_MEMLOCK is {soft // 1024} KiB"
    libc = _libc()
    if libc is None:
        return "memory lock: not on Linux"
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT) != 0:
        err = ctypes.get_errno()
        return f"memory lock: {os.strerror(err)}"
    return None


def request(req: SchedRequest, *, on_watchdog: Callable[[], None] | None = None) -> Granted:
    """Ask for ``req`` for the calling thread (and the threads it starts later); never raises.

    ``on_watchdog``: called (from the SIGXCPU handler, main thread only) when
    the soft watchdog fires, after the thread has been demoted to SCHED_OTHER.
    """
    refused: list[str] = []
    watchdog: tuple[float, float] | None = None
    locked = False
    if req.cpus is not None:
        try:
            os.sched_setaffinity(0, req.cpus)
        except OSError as exc:
            refused.append(f"cpus {format_cpus(req.cpus)}: {_reason(exc)}")
    if req.policy != "off" and req.lock_memory:  # before real time: it takes tens of ms
        why = _lock_memory()
        locked = why is None
        if why is not None:
            refused.append(why)
    if req.policy in ("fifo", "rr"):
        why = _set_watchdog(*req.watchdog_s)
        if why is None:
            watchdog = req.watchdog_s
        else:
            refused.append(why)
        name = "SCHED_FIFO" if req.policy == "fifo" else "SCHED_RR"
        policy = os.SCHED_FIFO if req.policy == "fifo" else os.SCHED_RR
        if watchdog is not None:  # never real time without the watchdog
            try:
                os.sched_setscheduler(0, policy, os.sched_param(req.priority))
            except OSError as exc:
                refused.append(f"{name} priority {req.priority}: {_reason(exc)}")
    if req.policy != "off" and not _current_is_real_time():
        watchdog = None
        _ask_nice(req.nice, refused)
    granted = Granted(req.policy, "", 0, 0, locked, (), refused, watchdog)
    _fill_current(granted)
    if granted.real_time:
        _install_watchdog_handler(granted, on_watchdog)
    return granted


def release() -> None:
    """Back to SCHED_OTHER for the calling thread, once its loop is over; never raises.

    A node's teardown (its final figures, closing its bus, the interpreter's exit) takes
    milliseconds of CPU.  At the nodes' real-time priority it kept a node still in its
    last period off the CPU: every ``run --processes`` on an idle 2-core machine missed
    one host deadline, 10-13 ms, in the scenario's last period, while the plant and the
    firmware, which stop there by themselves, tore down.
    """
    try:
        if _current_is_real_time():
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except OSError:
        pass  # the teardown then keeps the class the loop had


def _ask_nice(nice: int, refused: list[str]) -> None:
    try:
        current = os.getpriority(os.PRIO_PROCESS, 0)
        if current > nice:
            os.setpriority(os.PRIO_PROCESS, 0, nice)
    except OSError as exc:
        refused.append(f"nice {nice}: {_reason(exc)}")


def _current_is_real_time() -> bool:
    return os.sched_getscheduler(0) in (os.SCHED_FIFO, os.SCHED_RR)


def _fill_current(granted: Granted) -> None:
    """The policy, priority, nice and CPUs this thread has now."""
    policy = os.sched_getscheduler(0)
    granted.policy = _POLICY_NAMES.get(policy, f"policy {policy}")
    granted.priority = os.sched_getparam(0).sched_priority
    granted.nice = os.getpriority(os.PRIO_PROCESS, 0)
    granted.cpus = tuple(sorted(os.sched_getaffinity(0)))


def current() -> Granted:
    """What this thread runs with now, nothing asked (a node with ``--sched off``)."""
    granted = Granted("off", "", 0, 0, _memory_locked(), ())
    _fill_current(granted)
    return granted


def _memory_locked() -> bool:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmLck:"):
                    return int(line.split()[1]) > 0
    except OSError:
        pass
    return False


def _install_watchdog_handler(granted: Granted, then: Callable[[], None] | None) -> None:
    """SIGXCPU (the soft RLIMIT_RTTIME): demote to SCHED_OTHER, say so once, call ``then``."""

    def fired(signum: int, frame: object) -> None:
        try:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        except OSError:
            pass
        granted.watchdog_fired = True
        granted.policy = "SCHED_OTHER"
        print(
            f"warning: the real-time watchdog fired ({granted.watchdog_s} s of CPU without "
            "blocking): demoted to SCHED_OTHER, stopping",
            file=sys.stderr,
            flush=True,
        )
        if then is not None:
            then()

    try:
        signal.signal(signal.SIGXCPU, fired)
    except (ValueError, AttributeError):  # not the main thread: the kernel's SIGXCPU ends it
        pass


class QuietCollector:
    """Python's cyclic collector kept out of the ticks (see the module docstring).

    :meth:`start` after start-up (collect, freeze, disable); :meth:`idle` in
    the idle part of each period (collects what the automatic thresholds
    would have asked for); :meth:`stop` gives the collector back.  The cost
    of each collection is kept (``cost``, percentiles).
    """

    FORCE_FACTOR = 10
    """Collect even outside the idle part once a generation is this far over its threshold
    (a loop that is never idle must not grow without bound)."""

    def __init__(self, *, perf: Callable[[], float] = time.perf_counter) -> None:
        self._perf = perf
        self.thresholds = gc.get_threshold()
        self.collections = [0, 0, 0]
        self.cost = Percentiles()
        self.frozen = 0
        self.active = False

    def start(self) -> None:
        gc.collect()
        gc.freeze()
        self.frozen = gc.get_freeze_count()
        gc.disable()
        self.active = True

    def due(self) -> int | None:
        """The oldest generation whose count is over its threshold, or None."""
        counts = gc.get_count()
        for gen in (2, 1, 0):
            if self.thresholds[gen] and counts[gen] >= self.thresholds[gen]:
                return gen
        return None

    def overdue(self) -> bool:
        counts = gc.get_count()
        return bool(self.thresholds[0]) and counts[0] >= self.FORCE_FACTOR * self.thresholds[0]

    def idle(self) -> float:
        """Collect what is due (called with time to spare); the cost in seconds (0: nothing)."""
        if not self.active:
            return 0.0
        gen = self.due()
        if gen is None:
            return 0.0
        t0 = self._perf()
        gc.collect(gen)
        cost = self._perf() - t0
        self.collections[gen] += 1
        self.cost.add(cost)
        return cost

    def stop(self) -> None:
        if self.active:
            gc.enable()
            self.active = False

    def figures(self) -> dict[str, object]:
        return {
            "quiet": self.active,
            "frozen_objects": self.frozen,
            "collections": list(self.collections),
            "cost_ms": self.cost.summary(),
        }


class RunQueue:
    """How long this thread waited to run while it could (s): the kernel's run-queue delay.

    Linux keeps, per thread, the time spent on a CPU and the time spent
    runnable but waiting for one (``/proc/thread-self/schedstat``, ns); the
    difference between two readings is how long the process was not
    scheduled though it had work.  Open in the thread to be measured; a
    reading costs about a microsecond.  Elsewhere :meth:`read` gives None.
    """

    PATH = "/proc/thread-self/schedstat"

    def __init__(self, path: str = PATH) -> None:
        try:
            self._fd: int | None = os.open(path, os.O_RDONLY)
        except OSError:
            self._fd = None

    @property
    def available(self) -> bool:
        return self._fd is not None

    def read(self) -> tuple[float, float] | None:
        """(on a CPU, waiting for one), seconds since the thread started; None if unknown."""
        if self._fd is None:
            return None
        try:
            fields = os.pread(self._fd, 96, 0).split()
            return int(fields[0]) * 1e-9, int(fields[1]) * 1e-9
        except (OSError, ValueError, IndexError):
            return None

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


@dataclass(frozen=True)
class MissFigures:
    """What else happened over a missed period (:class:`MissContext`), to tell its causes apart.

    ``steal_s``: the most any one CPU lost to the hypervisor (the VM's host ran something
    else on it) over ``window_s``, counted by the kernel in whole ``tick_s`` (so the true
    figure is within one tick of it); ``preempted``: the times the thread was taken off
    a CPU while it could run (a higher real-time priority: the relay, a kernel thread);
    ``faults``: page faults of the thread (minor, major); ``cpu``: where it woke.
    """

    window_s: float
    steal_s: float | None
    steal_by_cpu_s: tuple[float, ...]
    tick_s: float
    preempted: int | None
    faults: tuple[int, int] | None
    cpu: int | None

    @property
    def steal_at_least_s(self) -> float:
        """Steal the counts prove (one tick less than they show, never below 0)."""
        return max((self.steal_s or 0.0) - self.tick_s, 0.0)

    def fields(self) -> dict[str, object]:
        """The event log's fields (ms, rounded)."""
        return {
            "window_ms": round(self.window_s * 1e3, 3),
            "steal_ms": round(self.steal_s * 1e3, 1) if self.steal_s is not None else None,
            "steal_ms_by_cpu": [round(x * 1e3, 1) for x in self.steal_by_cpu_s],
            "preempted": self.preempted,
            "faults": list(self.faults) if self.faults is not None else None,
            "cpu": self.cpu,
        }


def _thread_usage() -> tuple[int, int, int] | None:
    """(involuntary context switches, minor faults, major faults) of the calling thread."""
    try:
        r = resource.getrusage(resource.RUSAGE_THREAD)  # type: ignore[attr-defined,unused-ignore]
    except (AttributeError, OSError, ValueError):
        return None
    return r.ru_nivcsw, r.ru_minflt, r.ru_majflt


def _current_cpu() -> int | None:
    libc = _libc()
    if libc is None:
        return None
    cpu = libc.sched_getcpu()
    return int(cpu) if cpu >= 0 else None


class MissContext:
    """The machine's steal and the thread's switches and faults since a mark, for a missed period.

    A period can start late because a bench process was not scheduled for many
    reasons that look alike from inside it: the VM's host took the CPU (steal), a
    higher real-time priority ran (the thread was preempted), kernel work its CPU
    does not preempt held it (no steal, no preemption: a kernel booted with
    ``preempt=none``), page faults.  :meth:`mark` takes a reading in the idle part of
    a period (reading ``/proc/stat`` costs tens of microseconds: never inside a
    deadline), :meth:`since` another at a late wake, and the difference goes into the
    overrun's event.  Open in the thread to be measured; readers are injected in tests.
    """

    STAT = "/proc/stat"

    def __init__(
        self,
        *,
        stat_path: str = STAT,
        usage: Callable[[], tuple[int, int, int] | None] = _thread_usage,
        cpu: Callable[[], int | None] = _current_cpu,
        mono: Callable[[], float] = time.monotonic,
        tick_s: float | None = None,
    ) -> None:
        self._usage = usage
        self._cpu = cpu
        self._mono = mono
        try:
            self.tick_s = tick_s if tick_s is not None else 1.0 / os.sysconf("SC_CLK_TCK")
        except (OSError, ValueError):
            self.tick_s = 0.01
        try:
            self._fd: int | None = os.open(stat_path, os.O_RDONLY)
        except OSError:
            self._fd = None
        self._mark: tuple[float, tuple[float, ...], tuple[int, int, int] | None] | None = None

    def steal(self) -> tuple[float, ...]:
        """Each CPU's steal so far (s); empty where unknown."""
        if self._fd is None:
            return ()
        try:
            text = os.pread(self._fd, 1 << 16, 0).decode("ascii", "replace")
        except OSError:
            return ()
        out = []
        for line in text.splitlines():
            if not line.startswith("cpu"):
                break
            fields = line.split()
            if fields[0] == "cpu" or len(fields) < 9:
                continue
            try:
                out.append(int(fields[8]) * self.tick_s)
            except ValueError:
                return ()
        return tuple(out)

    def mark(self) -> None:
        self._mark = (self._mono(), self.steal(), self._usage())

    def since(self) -> MissFigures | None:
        """The figures since the last :meth:`mark` (None before the first)."""
        if self._mark is None:
            return None
        t0, steal0, use0 = self._mark
        steal1, use1 = self.steal(), self._usage()
        by_cpu = (
            tuple(max(b - a, 0.0) for a, b in zip(steal0, steal1, strict=True))
            if steal0 and len(steal0) == len(steal1)
            else ()
        )
        both = use0 is not None and use1 is not None
        return MissFigures(
            window_s=self._mono() - t0,
            steal_s=max(by_cpu) if by_cpu else None,
            steal_by_cpu_s=by_cpu,
            tick_s=self.tick_s,
            preempted=use1[0] - use0[0] if both else None,  # type: ignore[index]
            faults=(use1[1] - use0[1], use1[2] - use0[2]) if both else None,  # type: ignore[index]
            cpu=self._cpu(),
        )

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def kernel_preemption(
    *,
    debugfs: str = "/sys/kernel/debug/sched/preempt",
    cmdline: str = "/proc/cmdline",
    version: str | None = None,
) -> str | None:
    """How this kernel lets a real-time task preempt kernel code running on its CPU.

    ``"none"`` or ``"voluntary"``: a real-time task woken on a CPU busy in the kernel
    (another process's system call, a kernel thread) waits until that code reaches a
    point that yields, milliseconds at times; ``"full"``, ``"lazy"`` or ``"rt"``
    (PREEMPT_RT): it runs at once.  Read from debugfs where mounted, else the kernel's
    command line (``preempt=``), else its build (``uname -v``); None where unknown.
    """
    try:
        with open(debugfs) as f:
            for word in f.read().split():
                if word.startswith("(") and word.endswith(")"):
                    return word[1:-1]
    except OSError:
        pass
    try:
        with open(cmdline) as f:
            for word in f.read().split():
                if word == "--":
                    break
                if word.startswith("preempt="):
                    return word.partition("=")[2]
    except OSError:
        pass
    v = version if version is not None else os.uname().version
    if "PREEMPT_RT" in v:
        return "rt"
    if "PREEMPT_DYNAMIC" in v:
        return None  # chosen at boot: the build does not say which
    if "PREEMPT" in v.split():
        return "full"
    return None  # none or voluntary: the build does not say which
