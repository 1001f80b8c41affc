"""One run on the bench, started, paced and stopped from the live page, calibrated over XCP.

Two kinds, as ``pneubench run`` has them:

- :class:`LockstepRun`: the in-process bench (:class:`host.bench.lockstep.Bench`)
  in a thread of its own, ticked in lock-step and paced to a speed (``1x`` real
  time, ``10x``, ``max``: as fast as it goes).  The pacing sleeps between ticks, to
  an absolute due time, and never makes up for lost time in a burst: a bench that
  cannot keep the speed runs as fast as it goes.  The view reads the recorder's
  frames (:class:`host.live.taps.ListTap`), so the loop does nothing for it.
- :class:`ProcessRun`: one process per node on the wall clock
  (:func:`host.bench.processes.run_processes`), the view a node of its own on the
  run's bus (:class:`host.live.taps.BusTap`).

Either way the run writes what ``pneubench run`` writes (trace, metrics.json, plots)
when it ends, or is stopped (marked interrupted), whether or not a page is open.

Calibration from the page goes the way of ``pneubench gains set``: a pyxcp session on
a bus connection of its own beside the running bench (:func:`host.gains.push`, through
the run's :class:`~host.nodes.calibrator.GainPusher`, whose log is the run's
``gain_changes`` in metrics.json, ``source: live``), then the active set read back over
XCP.  :class:`PushOutcome` says what the firmware did: committed (read back and equal),
refused (the firmware's reason), or failed (the error; the outcome as read back).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dbc import PERIOD_S
from firmware_model.measurements import MeasDef
from firmware_model.params import PARAM_BY_NAME, Params
from host.analysis.artifacts import write_artifacts
from host.analysis.trace import Record
from host.base.errors import DeviceError, PneubenchError, UsageError
from host.bench.lockstep import Bench, BenchOptions, BenchResult, RunInterrupted
from host.bench.processes import ProcessOptions, run_processes
from host.gains import read_active
from host.gains.daq import event_of
from host.gains.daq import short_name as daq_short_name
from host.gains.units import format_physical, short_name
from host.interfaces.busopts import open_bus
from host.live.taps import BusTap, ListTap, shutdown_quietly
from host.nodes.calibrator import GainPusher
from host.nodes.realtime import StopFlag
from host.scenarios.scenario import GainChange, Scenario
from sim_bridge import compiled
from sim_bridge.plant import DEFAULT_METHOD

SPEEDS: dict[str, float] = {"1x": 1.0, "10x": 10.0, "max": math.inf}
"""Lock-step pacing: simulated time per wall time."""
LAG_RESET_S = 0.1
"""A paced run this far behind its due time starts counting again from now (no burst)."""
DAQ_PREFIX = "daq."
"""The measured variables' keys in the samples (``daq.<name>``)."""
STATES = ("starting", "running", "finished", "stopped", "failed")


@dataclass(frozen=True)
class PushOutcome:
    """What the firmware did with a push from the page."""

    status: str
    """``committed`` (read back and equal), ``refused`` (the firmware's reason) or ``failed``."""
    detail: str
    """One line for the page."""
    entry: dict[str, Any]
    """The push's entry in the run's ``gain_changes``."""
    active: Params | None = None
    """The active set read back over XCP after the push (None if it could not be read)."""


class LiveRun:
    """What the page needs of a run (see the module docstring); subclasses run it."""

    processes = False

    def __init__(self, scenario: Scenario, out_dir: Path, *, firmware: str = "python") -> None:
        self.scenario = scenario
        self.out_dir = Path(out_dir)
        self.firmware = firmware
        self.state = "starting"
        self.error: str | None = None
        self.result: BenchResult | None = None
        self.stop_flag = StopFlag()
        self.t0: float | None = None
        """Time of tick 0 on the frames' clock, once known."""
        self.tap: ListTap | BusTap | None = None
        self.pusher = GainPusher(self._xcp_bus)
        self._push_lock = threading.Lock()
        self._state_lock = threading.Lock()
        self._thread = threading.Thread(target=self._main, name="live-run", daemon=True)

    # -- life ------------------------------------------------------------------------
    def start(self) -> LiveRun:
        self._thread.start()
        return self

    def stop(self) -> None:
        """End the run after the tick in progress; what it ran is written, marked interrupted."""
        self.stop_flag.set()

    def join(self, timeout: float | None = None) -> bool:
        self._thread.join(timeout)
        return not self._thread.is_alive()

    @property
    def ended(self) -> bool:
        return self.state in ("finished", "stopped", "failed")

    def set_running(self) -> None:
        """Starting -> running (the bench is built, or its first tick is on the bus)."""
        with self._state_lock:
            if self.state == "starting":
                self.state = "running"

    def _end(self, state: str, error: str | None = None) -> None:
        with self._state_lock:
            self.error = error
            self.state = state

    def _main(self) -> None:
        try:
            self.result = self._run()
            self._end("stopped" if self.stop_flag else "finished")
        except RunInterrupted as stopped:
            self.result = stopped.result
            self._end("stopped")
        except (PneubenchError, OSError, ValueError) as exc:
            self._end("failed", str(exc))
        except BaseException as exc:  # a bug: said on the page, not lost in a thread
            self._end("failed", f"{type(exc).__name__}: {exc}")
            raise

    def _run(self) -> BenchResult:
        raise NotImplementedError

    def ticks(self) -> int:
        """Ticks run so far (an estimate from the wall clock across processes)."""
        raise NotImplementedError

    def poll_records(self) -> list[Record]:
        return self.tap.poll() if self.tap is not None else []

    def gain_changes(self) -> list[dict[str, object]]:
        """The run's pushes so far (its ``gain_changes`` in metrics.json)."""
        return list(self.pusher.log)

    # -- calibration -----------------------------------------------------------------
    def _xcp_bus(self) -> Any:
        raise NotImplementedError

    def read_active(self) -> Params:
        """The firmware's active set, read over XCP on a connection of its own."""
        bus = self._xcp_bus()
        try:
            return read_active(bus)
        finally:
            shutdown_quietly(bus)

    def push(self, changes: Mapping[str, int]) -> PushOutcome:
        """Write, commit and verify ``changes`` (raw, by table name) on the running firmware."""
        with self._push_lock:
            if self.state != "running":
                raise UsageError(f"the run is {self.state}: there is no firmware to calibrate")
            k = self.ticks()
            entry = self.pusher.push(
                GainChange(round(k * PERIOD_S, 6), dict(changes)), k, k * PERIOD_S, source="live"
            )
            try:
                active = self.read_active()
            except (DeviceError, OSError) as exc:
                return PushOutcome(*_outcome(entry, None, str(exc)), entry, None)
            return PushOutcome(*_outcome(entry, active, None), entry, active)

    def wait_pushes(self) -> None:
        """Wait for a push in flight (the bench must not close under it)."""
        with self._push_lock:
            pass


def _outcome(
    entry: dict[str, Any], active: Params | None, read_error: str | None
) -> tuple[str, str]:
    """(status, one line) of a push's entry and the set read back after it."""
    if "rejected" in entry:
        return "refused", str(entry["rejected"])
    if not entry.get("applied"):
        return "failed", str(entry.get("error", "push failed"))
    if active is None:
        return (
            "committed",
            f"committed and verified by the push; the read-back after failed: {read_error}",
        )
    parts, differs = [], []
    for name, raw in entry["gains_raw"].items():
        p = PARAM_BY_NAME[name]
        now = getattr(active, name)
        parts.append(f"{short_name(p)} = {format_physical(p, now)} {p.unit}".rstrip())
        if now != raw:
            differs.append(short_name(p))
    if differs:
        return "failed", (
            f"committed, but read back now as {'; '.join(parts)}: another tool changed "
            f"{', '.join(differs)}"
        )
    return "committed", f"committed: {'; '.join(parts)} (read back over XCP, equal)"


class LockstepRun(LiveRun):
    """The in-process bench in lock-step, paced to :attr:`speed` (a key of :data:`SPEEDS`)."""

    def __init__(
        self,
        scenario: Scenario,
        out_dir: Path,
        *,
        speed: str = "1x",
        firmware: str = "python",
        plant: str = "auto",
        epoch_s: float | None = None,
        measure: tuple[MeasDef, ...] = (),
        prescaler: int = 1,
    ) -> None:
        super().__init__(scenario, out_dir, firmware=firmware)
        self.speed = check_speed(speed)
        self.measure = measure
        """XCP DAQ of these firmware variables (``run --live --measure``): the measurement's
        master holds the firmware's one XCP session for the whole run, so the page reads
        the active set it read at its start and pushes nothing."""
        self.prescaler = prescaler
        self._daq_seen: list[int] = []
        if plant == "auto":  # as `pneubench run` chooses: pure for a short run, no numba load
            choice, _ = compiled.choose(DEFAULT_METHOD, ticks=scenario.n_ticks)
            plant = "auto" if choice == "compiled" else "pure"
        self.plant = plant
        self.epoch_s = float(math.floor(time.time())) if epoch_s is None else epoch_s
        self.t0 = self.epoch_s
        self.bench: Bench | None = None
        """Set once built (its recorder exists then)."""
        self.tap = ListTap(lambda: self.bench.recorder.records if self.bench is not None else None)

    def ticks(self) -> int:
        return self.bench.k if self.bench is not None else 0

    def _xcp_bus(self) -> Any:
        if self.bench is None:
            raise UsageError("the bench is not built yet")
        return open_bus(self.bench.bus_config)

    def _run(self) -> BenchResult:
        opts = BenchOptions(
            scenario=self.scenario,
            out_dir=self.out_dir,
            xcp=True,  # the page's calibration: the firmware's XCP slave on the bus
            epoch_s=self.epoch_s,
            firmware=self.firmware,
            plant=self.plant,
            measure=self.measure,
            measure_prescaler=self.prescaler,
        )
        with Bench(opts) as bench:
            self.pusher = bench.pusher  # the page's pushes in the run's gain_changes
            self.bench = bench
            self.set_running()
            self._paced(bench)
            self.wait_pushes()
            bench.finish()
        result = bench.result(interrupted=bool(self.stop_flag))
        return BenchResult(result, write_artifacts(result, self.out_dir, plots=opts.plots))

    def daq_samples(self) -> list[tuple[float, dict[str, float]]]:
        """The measured variables decoded since the last call: (time on the frames' clock,
        ``{"daq.<name>": physical value}``), in the A2L's units (a :class:`Feed` source)."""
        daq = self.bench.daq if self.bench is not None else None
        if daq is None:
            return []
        if not self._daq_seen:
            self._daq_seen = [0] * len({event_of(m) for m in self.measure})
        return [
            (t, {DAQ_PREFIX + daq_short_name(m): raw * m.scale_num / m.scale_den})
            for m, t, raw in daq.samples_since(self._daq_seen)
        ]

    def read_active(self) -> Params:
        """With a measurement: the set its master read over XCP at its start (no session of
        our own can open beside it); else a read of our own."""
        if not self.measure:
            return super().read_active()
        daq = self.bench.daq if self.bench is not None else None
        raw = daq.calibration if daq is not None else None
        if raw is None:
            raise UsageError("the measurement's session has not read the active set yet")
        return Params(**raw)

    def _paced(self, bench: Bench) -> None:
        speed = self.speed
        wall0, k0 = time.perf_counter(), bench.k
        while not bench.done and not self.stop_flag:
            if self.speed != speed:
                speed, wall0, k0 = self.speed, time.perf_counter(), bench.k
            rate = SPEEDS[speed]
            if math.isfinite(rate):
                delay = wall0 + (bench.k - k0) * PERIOD_S / rate - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
                elif delay < -LAG_RESET_S:
                    wall0, k0 = time.perf_counter(), bench.k
            bench.tick()


class ProcessRun(LiveRun):
    """One process per node in real time; the view joins the run's bus."""

    processes = True

    def __init__(
        self,
        scenario: Scenario,
        out_dir: Path,
        *,
        firmware: str = "python",
        kills: tuple[tuple[str, float], ...] = (),
        startup_s: float | None = None,
    ) -> None:
        super().__init__(scenario, out_dir, firmware=firmware)
        self.kills = list(kills)
        self.startup_s = startup_s
        self.bus: dict[str, Any] | None = None

    def ticks(self) -> int:
        if self.t0 is None:
            return 0
        return max(0, min(round((time.time() - self.t0) / PERIOD_S), self.scenario.n_ticks))

    def _xcp_bus(self) -> Any:
        if self.bus is None:
            raise UsageError("the run's bus is not up yet")
        return open_bus(self.bus)

    def _on_bus(self, config: dict[str, Any]) -> None:
        """The bus is up, no node yet: the view joins it (``running`` once frames come)."""
        self.bus = config
        self.tap = BusTap(open_bus(config))

    def _run(self) -> BenchResult:
        opts = BenchOptions(scenario=self.scenario, out_dir=self.out_dir, firmware=self.firmware)
        popts = ProcessOptions(
            kills=self.kills,
            announce_bus=False,
            stop=self.stop_flag,
            on_bus=self._on_bus,
            pusher=self.pusher,
        )
        if self.startup_s is not None:
            popts.startup_s = self.startup_s
        try:
            return run_processes(opts, popts)
        finally:
            self.wait_pushes()

    def close_tap(self) -> None:
        if isinstance(self.tap, BusTap):
            self.tap.close()


def check_speed(speed: str) -> str:
    """``speed`` if it is a key of :data:`SPEEDS`, else UsageError naming them."""
    if speed not in SPEEDS:
        raise UsageError(f"speed must be one of {', '.join(SPEEDS)}, got {speed!r}")
    return speed
