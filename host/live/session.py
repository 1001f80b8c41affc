"""The bench the live page shows: its current run, the run's samples, judgement and calibration.

:class:`LiveBench` owns everything a page reads, so that any number of pages (or none)
can watch, and a page that closes changes nothing: the run, its feed and its files go on.

With ``remote`` (the command line's way: the view in a process of its own,
:mod:`host.live.view`), a run's frames are only taken, raw (:class:`Forwarder`), and sent
by :class:`host.live.forward.BenchLink`; the feed and the judge below run in the view's
process.  Without it (a view in this process), three threads of its own, none of them the
bench's loop:

- the **feed** (every :data:`FEED_PERIOD_S`): the run's new frames (its tap) decoded into
  samples (:class:`~host.live.stream.TickDecoder`), kept (:class:`~host.live.stream.SampleStore`)
  and sent over UDP (:class:`~host.live.udp.UdpStream`, where asked); when the run has
  ended, the last frames and the final metrics;
- the **judge**: the verdict so far (:func:`host.live.judge.so_far`), paced to a share
  of a core (:class:`host.live.judge.Pacer`);
- the **calibration** worker: the page's pushes and reads over XCP, one at a time.

A push is checked here first (:func:`host.gains.units.to_raw_in_range`): a value that
is not a number, or outside the table's range, is refused with the range, and nothing is
sent.  Everything else is the firmware's to judge.
"""

from __future__ import annotations

import math
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from datetime import datetime
from pathlib import Path
from typing import Any, Protocol

from dbc import PERIOD_S
from dbc.enums import NodeState, controller_name
from firmware_model.measurements import MeasDef
from firmware_model.params import PARAMS, Params
from host.analysis.events import PROBLEMS
from host.analysis.metrics_types import EventRecord
from host.analysis.trace import Record
from host.base.errors import InputError, PneubenchError, UsageError
from host.base.options import option
from host.bench.lockstep import BenchOptions, check_measure
from host.gains.units import format_physical, range_text, resolve, short_name, to_raw_in_range
from host.live.judge import FrameLog, Pacer, SoFar, so_far
from host.live.runs import SPEEDS, LiveRun, LockstepRun, ProcessRun, PushOutcome, check_speed
from host.live.stream import SampleStore, TickDecoder
from host.live.udp import UdpStream
from host.scenarios.scenario import CONTROLLERS, Scenario, load

PROCESS_STARTUP_S = 10.0
"""Time the node processes get to start before tick 0 (the page shows the run starting)."""
FEED_PERIOD_S = 0.02
"""How often the feed takes the run's new frames."""
READ_RETRY_S = 0.5
"""A first read of the active set that fails (a firmware still starting) is tried again."""
READ_TRIES = 20
FORWARD_END_S = 2.0
"""A run that has ended has its last frames taken for a view in another process within this
(:data:`host.live.forward.LINK_PERIOD_S`); a new run waits for that, no longer."""


@dataclass(frozen=True)
class RunRequest:
    """A run as the page (or the command line) chooses it."""

    scenario: str = "paper-tracking"
    controller: str | None = None
    """None: the scenario's own."""
    processes: bool = False
    """One process per node in real time (else lock-step, paced to ``speed``)."""
    speed: str = option(
        "1x",
        "--speed",
        "lock-step pacing: 1x real time, 10x, or max (as fast as it goes); the page "
        "decimates to keep up, the bench never waits for it",
        choices=tuple(SPEEDS),
    )
    duration_s: float | None = None
    firmware: str = "python"
    kills: tuple[tuple[str, float], ...] = ()
    measure: tuple[MeasDef, ...] = ()
    """XCP DAQ of these firmware variables, plotted (lock-step only; no pushes then)."""
    prescaler: int = 1

    def check(self) -> None:
        """UsageError, in one line, for what the bench cannot run together: the one place
        the command line (``run --live``, ``live``) and the page are refused."""
        if self.processes and self.speed != "1x":
            raise UsageError("--processes runs in real time: --speed applies to lock-step only")
        if self.processes and self.measure:
            raise UsageError("the page's --measure runs in lock-step: drop --processes")
        if self.kills and not self.processes:
            raise UsageError("--kill applies to --processes runs only")

    def scenario_obj(self) -> Scenario:
        """The scenario to run (UsageError / InputError in one line if it cannot be)."""
        self.check()
        if self.controller is not None and self.controller not in CONTROLLERS:
            raise UsageError(
                f"unknown controller {self.controller!r}: one of {', '.join(sorted(CONTROLLERS))}"
            )
        check_speed(self.speed)
        sc = load(self.scenario, duration_s=self.duration_s)
        sc = sc.replace(controller=self.controller) if self.controller else sc
        if self.measure:  # what the bench would refuse, said before anything starts
            check_measure(
                BenchOptions(scenario=sc, out_dir=Path(), firmware=self.firmware,
                             measure=self.measure, measure_prescaler=self.prescaler)
            )  # fmt: skip
        return sc


@dataclass(frozen=True)
class Note:
    """One line of the calibration log the page shows."""

    wall: str
    status: str
    """``refused on the page``, ``pushing``, ``committed``, ``refused``, ``failed``, ``read``."""
    detail: str


@dataclass
class Snapshot:
    """What a page shows, taken at once under the bench's lock."""

    run_id: int
    request: RunRequest
    state: str
    error: str | None
    out_dir: str | None
    ticks: int
    n_ticks: int
    t0: float | None
    counters: dict[str, Any]
    latest: dict[str, float]
    events: list[EventRecord]
    so_far: SoFar | None
    metrics: dict[str, Any] | None
    notes: list[Note]
    active: Params | None
    active_note: str
    udp: dict[str, int] | None
    keys: list[str] = field(default_factory=list)
    dropped: dict[str, int] = field(default_factory=dict)
    """What the view's channel dropped for the page (a view in its own process)."""


@dataclass
class BenchState:
    """What a page shows of the bench that the bench's process alone knows (the view process
    gets it whole, again and again, over :mod:`host.live.wire`)."""

    run_id: int
    request: RunRequest
    state: str
    error: str | None
    out_dir: str | None
    n_ticks: int
    t0: float | None
    metrics: dict[str, Any] | None
    notes: list[Note]
    active: Params | None
    active_note: str
    page_events: list[EventRecord]
    gain_changes: list[dict[str, object]]
    fed_all: bool = False
    """Every frame of the run has been sent to the view, or dropped: the view has it all."""
    dropped: dict[str, int] = field(default_factory=dict)
    """Messages and frames the view's channel could not take (dropped for the page only)."""


class Forwarder:
    """One run's frames and measured samples for a view in another process, taken as they come
    (:meth:`take`, by :class:`host.live.forward.BenchLink`'s thread) and never decoded here.

    Stands where :class:`Feed` stands for a view in this process: :attr:`complete` once the
    run has ended and its last frames have been taken."""

    def __init__(self, run: LiveRun) -> None:
        self.run = run
        self.sources: list[Callable[[], list[tuple[float, dict[str, float]]]]] = []
        self.complete = threading.Event()
        self.frames = 0
        self._lock = threading.Lock()

    def take(self) -> tuple[list[Record], list[tuple[float, dict[str, float]]], bool]:
        """(new frames, new measured samples, whether they are the run's last)."""
        with self._lock:
            if self.complete.is_set():
                return [], [], True
            ended = self.run.ended
            records = self.run.poll_records()
            if records:
                self.run.set_running()  # a node process run: frames are on the bus
            samples = [s for source in self.sources for s in source()]
            self.frames += len(records)
            if ended:
                if isinstance(self.run, ProcessRun):
                    self.run.close_tap()
                self.complete.set()
            return records, samples, ended

    def close(self) -> None:
        """The run is over for the view (a new run, or the bench closes): its tap too."""
        with self._lock:
            if isinstance(self.run, ProcessRun):
                self.run.close_tap()
            self.complete.set()


class FeedRun(Protocol):
    """What a :class:`Feed` reads of its run: a :class:`~host.live.runs.LiveRun` in this
    process, or the view process's stand-in for one (:class:`host.live.view.RemoteRun`)."""

    scenario: Scenario
    t0: float | None

    @property
    def ended(self) -> bool: ...

    def poll_records(self) -> list[Record]: ...

    def set_running(self) -> None: ...

    def gain_changes(self) -> list[dict[str, object]]: ...


class Feed:
    """One run's feed and judge (see the module docstring)."""

    def __init__(self, run: FeedRun, udp: UdpStream | None) -> None:
        self.run = run
        self.udp = udp
        self.decoder = TickDecoder(run.t0)
        self.store = SampleStore()
        self.records: list[Record] = []
        self.latest: dict[str, float] = {}
        self.done_ticks = 0
        self.so_far: SoFar | None = None
        self.complete = threading.Event()
        """Set once the run has ended, every frame of it is in the store, and the whole run has
        been judged (:attr:`so_far`)."""
        self.sources: list[Callable[[], list[tuple[float, dict[str, float]]]]] = []
        """Other decoded streams (time on the frames' clock, values): merged into the ticks."""
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._judged = FrameLog()
        """The frames judged so far, as arrays, under ``_judging``."""
        self._judging = threading.Lock()
        """One judgement at a time (the judge's thread's, and the feed's last one)."""
        self._threads = [
            threading.Thread(target=self._feed, name="live-feed", daemon=True),
            threading.Thread(target=self._judge, name="live-judge", daemon=True),
        ]
        for t in self._threads:
            t.start()

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=5.0)
        if isinstance(self.run, ProcessRun):  # a feed closed before its run ended, too
            self.run.close_tap()

    def _feed(self) -> None:
        while not self._stop.is_set():
            ended = self.run.ended
            self._take(self.run.poll_records())
            if ended:
                self._take([], final=True)
                if isinstance(self.run, ProcessRun):
                    self.run.close_tap()
                self._judge_once()  # the whole run, its last step too, before it is complete
                self.complete.set()
                return
            self._stop.wait(FEED_PERIOD_S)

    def _take(self, records: list[Record], *, final: bool = False) -> None:
        decoder = self.decoder
        rows = decoder.feed(records)
        if self.run.t0 is None and decoder.t0 is not None:
            self.run.t0 = decoder.t0
        if rows:
            self.run.set_running()  # a node process run: its first tick is on the bus
        for source in self.sources:
            for t_s, values in source():
                rows += decoder.merge(t_s, values)
        if final:
            rows += decoder.flush()
        with self._lock:
            self.records.extend(records)
        if rows:
            rows.sort(key=lambda r: r["tick"])
            self.store.append(rows)
            self.latest.update({k: v for k, v in rows[-1].items() if not math.isnan(v)})
            self.done_ticks = int(rows[-1]["tick"]) + 1
            if self.udp is not None:
                self.udp.send(rows)

    def _judge(self) -> None:
        pacer = Pacer()
        judged = -1
        while not self._stop.is_set() and not self.complete.is_set():
            self._stop.wait(FEED_PERIOD_S * 5)
            if not pacer.due() or self.done_ticks == judged:
                continue
            started = pacer.now()
            judged = self._judge_once()
            pacer.measure(started)

    def _judge_once(self) -> int:
        """Judge the ticks done so far (:func:`host.live.judge.so_far`); the ticks judged."""
        with self._judging:
            done = self.done_ticks
            frames = self._judged
            with self._lock:  # the frames since the last judgement, converted once
                new = self.records[len(frames) :]
            frames.add(new)
            try:
                result = so_far(
                    self.run.scenario,
                    frames.table(),
                    done=done,
                    t0=self.decoder.t0,
                    gain_changes=self.run.gain_changes(),
                )
            except PneubenchError:
                result = None  # too few frames to place the ticks yet
        with self._lock:  # a judgement of fewer ticks, finished later, never replaces it
            if result is not None and (self.so_far is None or result.ticks >= self.so_far.ticks):
                self.so_far = result
        return done


class PageBench(Protocol):
    """What the page (:mod:`host.live.page`) reads and calls: a :class:`LiveBench` in this
    process, or the view process's stand-in for one (:class:`host.live.view.ViewBench`)."""

    @property
    def request(self) -> RunRequest: ...

    @property
    def measure(self) -> tuple[MeasDef, ...]: ...

    @property
    def prescaler(self) -> int: ...

    @property
    def feed(self) -> Feed | Forwarder | None: ...

    def start(self, request: RunRequest) -> object: ...

    def stop(self) -> None: ...

    def set_speed(self, speed: str) -> None: ...

    def request_push(self, name: str, text: str) -> Note: ...

    def snapshot(self) -> Snapshot: ...


class LiveBench:
    """The live page's bench (see the module docstring).

    Parameters
    ----------
    out_root : Path
        Each run writes into a folder of its own here.
    udp_port : int or None
        Send every sample to 127.0.0.1:PORT (None: no UDP stream).
    measure, prescaler
        What the page's lock-step runs measure over XCP DAQ (``--measure``; none by default).
    remote : bool
        The view is in another process (:mod:`host.live.view`): each run's frames are
        forwarded raw (:class:`Forwarder`), not decoded or judged here.
    """

    def __init__(
        self,
        out_root: Path,
        *,
        udp_port: int | None = None,
        plant: str = "auto",
        measure: tuple[MeasDef, ...] = (),
        prescaler: int = 1,
        remote: bool = False,
    ) -> None:
        self.out_root = Path(out_root)
        self.remote = remote
        self.udp = UdpStream(udp_port) if udp_port is not None else None
        self.plant = plant
        self.measure = measure
        self.prescaler = prescaler
        self.request = RunRequest(measure=measure, prescaler=prescaler)
        self.run: LiveRun | None = None
        self.feed: Feed | Forwarder | None = None
        self.run_id = 0
        self.notes: list[Note] = []
        self.page_events: list[EventRecord] = []
        self.active: Params | None = None
        self.active_note = "not read yet"
        self._lock = threading.RLock()
        self._jobs: queue.SimpleQueue[Callable[[], None] | None] = queue.SimpleQueue()
        self._worker = threading.Thread(target=self._work, name="live-calibration", daemon=True)
        self._worker.start()

    @property
    def lock(self) -> threading.RLock:
        """Held while the bench changes runs (:meth:`start`) and takes its state."""
        return self._lock

    # -- runs ------------------------------------------------------------------------
    def start(self, request: RunRequest, *, out_dir: Path | None = None) -> LiveRun:
        """Start a run (UsageError while one is running, or if the request is not runnable).

        ``out_dir``: where it writes (default: a folder of its own under ``out_root``)."""
        last = self.feed
        if isinstance(last, Forwarder) and self.run is not None and self.run.ended:
            # its run's last frames go to the view first (taken by the link's thread, which
            # needs the lock: waited for outside it)
            last.complete.wait(FORWARD_END_S)
        with self._lock:
            if self.run is not None and not self.run.ended:
                raise UsageError("a run is running: stop it first")
            sc = request.scenario_obj()
            out = (
                out_dir if out_dir is not None else self.out_root / _run_name(sc, request.processes)
            )
            run: LiveRun
            if request.processes:
                run = ProcessRun(
                    sc,
                    out,
                    firmware=request.firmware,
                    kills=request.kills,
                    startup_s=PROCESS_STARTUP_S,
                )
            else:
                run = LockstepRun(
                    sc, out, speed=request.speed, firmware=request.firmware, plant=self.plant,
                    measure=request.measure, prescaler=request.prescaler,
                )  # fmt: skip
            if self.feed is not None:
                self.feed.close()
            self.request = request
            self.run = run
            self.run_id += 1
            self.page_events = []
            self.active, self.active_note = None, "not read yet"
            self.feed = Forwarder(run) if self.remote else Feed(run, self.udp)
            if isinstance(run, LockstepRun) and run.measure:
                self.feed.sources.append(run.daq_samples)
            run.start()
            self._jobs.put(self._first_read)
            return run

    def stop(self) -> None:
        with self._lock:
            if self.run is not None:
                self.run.stop()

    def set_speed(self, speed: str) -> None:
        """The lock-step run's pacing, from now on (and the next run's)."""
        with self._lock:
            check_speed(speed)
            self.request = replace(self.request, speed=speed)
            if isinstance(self.run, LockstepRun):
                self.run.speed = speed

    def wait(self, timeout: float) -> bool:
        """Wait for the current run to end and its feed to be complete; False on timeout."""
        feed = self.feed
        return feed is None or feed.complete.wait(timeout)

    def close(self) -> None:
        """Stop the run (written, marked interrupted), wait for it, stop every thread."""
        self.stop()
        run = self.run
        if run is not None:
            run.join()
        if self.feed is not None:
            self.feed.complete.wait(10.0)
            self.feed.close()
        self._jobs.put(None)
        self._worker.join(timeout=5.0)
        if self.udp is not None:
            self.udp.close()

    # -- calibration -----------------------------------------------------------------
    def request_push(self, name: str, text: str) -> Note:
        """Check ``name = text`` here; if it passes, queue its push; the note says which."""
        try:
            p = resolve(name)
            raw = to_raw_in_range(p, text)
        except InputError as exc:
            return self._note("refused on the page", f"{exc}: nothing sent")
        run = self.run
        if run is None or run.state != "running":
            why = "no run is running" if run is None or run.ended else "the run is starting"
            return self._note("refused on the page", f"{why}: nothing sent")
        if isinstance(run, LockstepRun) and run.measure:
            return self._note(
                "refused on the page",
                "the run's measurement holds the firmware's one XCP session (XCP on CAN has "
                "one master at a time): nothing sent",
            )
        shown = f"{short_name(p)} = {format_physical(p, raw)} {p.unit}".rstrip()
        self._jobs.put(lambda: self._push(run, {p.name: raw}))
        return self._note("pushing", f"{shown} (range {range_text(p)})")

    def _push(self, run: LiveRun, changes: dict[str, int]) -> None:
        try:
            outcome = run.push(changes)
        except UsageError as exc:
            self._note("failed", str(exc))
            return
        self._record_push(run, outcome)

    def _record_push(self, run: LiveRun, outcome: PushOutcome) -> None:
        entry = outcome.entry
        kind = {"committed": "gain_change", "refused": "gain_change_refused"}.get(
            outcome.status, "gain_change_failed"
        )
        with self._lock:
            if run is not self.run:
                return
            self.page_events.append(
                {"t_s": entry["t_s"], "node": "host", "kind": kind, "detail": outcome.detail}
            )
            if outcome.active is not None:
                self.active = outcome.active
                self.active_note = f"read over XCP after the push at t = {entry['t_s']:.2f} s"
        self._note(outcome.status, outcome.detail)

    def _first_read(self) -> None:
        run = self.run
        for _ in range(READ_TRIES):
            if run is None or run.ended:
                return
            if run.state == "running":
                try:
                    active = run.read_active()
                except (PneubenchError, OSError) as exc:
                    note = f"could not read it over XCP: {exc}"
                else:
                    with self._lock:
                        if run is self.run:
                            self.active = active
                            self.active_note = (
                                "read over XCP by the measurement's session at its start"
                                if isinstance(run, LockstepRun) and run.measure
                                else "read over XCP at the run's start"
                            )
                    return
                with self._lock:
                    self.active_note = note
            time.sleep(READ_RETRY_S)

    def _work(self) -> None:
        while (job := self._jobs.get()) is not None:
            try:
                job()
            except Exception as exc:  # noqa: BLE001 - said on the page; the worker goes on
                self._note("failed", f"{type(exc).__name__}: {exc}")

    def _note(self, status: str, detail: str) -> Note:
        note = Note(datetime.now().strftime("%H:%M:%S"), status, detail)
        with self._lock:
            self.notes.append(note)
            del self.notes[:-50]
        return note

    # -- what a page reads -----------------------------------------------------------
    def state(self) -> BenchState:
        """The bench's part of a snapshot (all of it but the view's samples and judgement)."""
        with self._lock:
            run, feed = self.run, self.feed
            result = run.result if run is not None else None
            return BenchState(
                run_id=self.run_id,
                request=self.request,
                state=run.state if run is not None else "idle",
                error=run.error if run is not None else None,
                out_dir=str(run.out_dir) if run is not None else None,
                n_ticks=run.scenario.n_ticks if run is not None else 0,
                t0=run.t0 if run is not None else None,
                metrics=result.metrics if result is not None else None,
                notes=list(self.notes),
                active=self.active,
                active_note=self.active_note,
                page_events=list(self.page_events),
                gain_changes=list(run.pusher.log) if run is not None else [],
                fed_all=isinstance(feed, Forwarder) and feed.complete.is_set(),
            )

    def snapshot(self) -> Snapshot:
        with self._lock:
            feed = self.feed
            return snapshot_of(self.state(), feed if isinstance(feed, Feed) else None, self.udp)


def snapshot_of(st: BenchState, feed: Feed | None, udp: UdpStream | None) -> Snapshot:
    """What a page shows: the bench's state and the view's samples and judgement (``feed``)."""
    return Snapshot(
        run_id=st.run_id,
        request=st.request,
        state=st.state,
        error=st.error,
        out_dir=st.out_dir,
        ticks=feed.done_ticks if feed is not None else 0,
        n_ticks=st.n_ticks,
        t0=st.t0,
        counters=feed.decoder.counters.as_dict() if feed is not None else {},
        latest=dict(feed.latest) if feed is not None else {},
        events=_events(feed, st.metrics, st.page_events),
        so_far=feed.so_far if feed is not None else None,
        metrics=st.metrics,
        notes=st.notes,
        active=st.active,
        active_note=st.active_note,
        udp={"sent": udp.sent, "dropped": udp.dropped} if udp is not None else None,
        keys=feed.store.keys if feed is not None else [],
        dropped=st.dropped,
    )


def _events(
    feed: Feed | None, metrics: dict[str, Any] | None, page: list[EventRecord]
) -> list[EventRecord]:
    """The run's events: the final metrics' once it has ended, else the judgement so far's
    and the page's own pushes (the runner's entries say the same of those at the end)."""
    if metrics is not None:
        return list(metrics.get("events") or [])
    found = list(feed.so_far.events) if feed is not None and feed.so_far is not None else []
    return sorted(found + page, key=lambda e: e["t_s"])


def node_state(latest: dict[str, float]) -> str:
    """The firmware's NodeState name from the newest sample ("-" before any)."""
    v = latest.get("CONTROLLER_STATUS.NodeState")
    if v is None:
        return "-"
    try:
        return NodeState(int(v)).name
    except ValueError:
        return f"state {int(v)}"


def active_controller(latest: dict[str, float]) -> str:
    v = latest.get("CONTROLLER_STATUS.ActiveController")
    if v is None:
        return "-"
    try:
        return controller_name(int(v))
    except ValueError:
        return f"code {int(v)}"


def is_problem(event: EventRecord) -> bool:
    return event.get("kind") in PROBLEMS


def _run_name(sc: Scenario, processes: bool) -> str:
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    return f"{sc.name}-{sc.controller}{'-processes' if processes else ''}-{stamp}"


def parameter_rows(active: Params | None) -> list[tuple[str, str, str, str]]:
    """(short name, active value, unit, range) of every parameter, for the gains table."""
    rows = []
    for p in PARAMS:
        value = "-" if active is None else format_physical(p, getattr(active, p.name))
        rows.append((short_name(p), value, p.unit, range_text(p)))
    return rows


def tick_time(ticks: int) -> float:
    return ticks * PERIOD_S
