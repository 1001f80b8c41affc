"""A bench test's bench: drive the device, run for a time or until a condition, expect, judge.

:class:`BenchSession` is what the ``bench`` fixture gives a test: one lock-step (or
real-time) bench (:class:`host.bench.lockstep.Bench`) on a private bus of its own, built
from a bench file (:mod:`host.benchtest.benchfile`), with the test's faults on the nodes'
connections (:mod:`host.interfaces.faulty`).  In the DBC's terms:

- drive: :meth:`~BenchSession.drive` (setpoint, Enable, controller, payload, TrialStart),
  :meth:`~BenchSession.play` (a scenario's profiles), :meth:`~BenchSession.send` (any
  frame, E2E-protected or deliberately not), :meth:`~BenchSession.reboot`;
- run: :meth:`~BenchSession.run` (a time), :meth:`~BenchSession.run_until` (a condition);
- expect, each judged into a :class:`~host.analysis.verdict.Check` that records when it
  was decided, what was measured and its limits: :meth:`~BenchSession.expect` (a condition
  within a deadline), :meth:`~BenchSession.expect_always` and
  :meth:`~BenchSession.expect_band` (over a window from now), :meth:`~BenchSession.expect_absent`,
  :meth:`~BenchSession.expect_value` (a number the test computed) and
  :meth:`~BenchSession.check` (any expectation of :mod:`host.analysis.expect`, over any
  window already run);
- calibrate over XCP: :attr:`~BenchSession.gains` (:mod:`host.benchtest.xcp`).

Verdicts: a check that FAILs raises :class:`RequirementFailed` (an ``AssertionError``: the
test stops there, as pytest's own asserts do).  In real time a check is INCONCLUSIVE,
whatever it measured, when the bench could not hold its clock: a tick of the bench that
started late (a missed deadline) or, for a firmware that runs on this machine, an overrun
of the firmware's own timer (CONTROLLER_STATUS.OverrunCount): inside the check's window
for a PASS on an in-process firmware (whose frames a late bench only stamps later), at any
time before the decision for a FAIL (whose cause may lie earlier) and for a device on its
own clock (which a stalled bench starved of its inputs).  The device is never blamed for
the bench's machine.  Signal and message names are checked against the DBC at first use;
an unknown one is an :class:`~host.base.errors.InputError` naming the nearest.
"""

from __future__ import annotations

import contextlib
import math
import threading
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path
from typing import Any, TypeVar

import can

import dbc
from dbc import e2e
from dbc.codec import codec
from firmware_model import nvm
from firmware_model.params import Params, default_params
from host.analysis.expect import (
    Absent,
    Always,
    Condition,
    Expectation,
    InBand,
    Reaches,
    RunFrames,
    Value,
)
from host.analysis.measurement import MF4_NAME, Measurement
from host.analysis.signals import Samples, message_id, resolve, samples
from host.analysis.trace import Record
from host.analysis.verdict import Check, Judgement, Verdict
from host.base.errors import BenchError, InputError, UnavailableError
from host.base.jsonfile import write_bytes
from host.bench.external import ExternalDevice, RigPlant
from host.bench.lockstep import Bench, BenchOptions, DeviceSlot
from host.bench.nodeproc import PLANT_SENDS, ProcessNode, firmware_argv, plant_argv
from host.benchtest.benchfile import BenchSpec
from host.benchtest.daq import (
    OPS,
    BenchDaq,
    InBenchDaq,
    Measured,
    RemoteDaq,
    journal_of,
    judge,
    qualify,
    variables_of,
)
from host.benchtest.record import (
    CannotMeasure,
    Event,
    Evidence,
    Judged,
    RequirementFailed,
    Unsupported,
)
from host.benchtest.source import LiveSource
from host.benchtest.xcp import GainsAccess, physical
from host.interfaces.faultspec import FaultSpec
from host.nodes.gateway import frame_trigger_refusal
from host.scenarios.scenario import MAX_DURATION_S, Scenario, freeze
from host.scenarios.scenario import load as load_scenario

PERIOD_S = dbc.PERIOD_S
EPS_S = 1e-9
DEFAULT_SPAN_S = 600.0
"""The longest a bench test may run (simulated or real seconds)."""
T = TypeVar("T")


def bench_scenario(spec: BenchSpec, span_s: float = DEFAULT_SPAN_S) -> Scenario:
    """The experiment a bench test runs: the bench file's plant, the test's own commands."""
    n = round(min(span_s, MAX_DURATION_S) / PERIOD_S)
    return Scenario(
        name=f"benchtest-{spec.name}" if spec.name.replace("-", "").isalnum() else "benchtest",
        description=f"bench test on {spec.label}",
        duration_s=n * PERIOD_S,
        controller="ilc",
        reference=(0.0,) * n,
        trial_starts=(0,),
        payload=((0.0, 10.0),),
        plant=dict(spec.plant_params),
        gains={},
    )


def starting_set(spec: BenchSpec) -> Params:
    """The set the firmware boots with: the table's defaults, the bench file's [gains] over them."""
    values = default_params().as_dict()
    values.update(spec.gains)
    return Params(**values)


class BenchSession:
    """One test's bench (module docstring).  Use :meth:`open` and :meth:`close`, or ``with``.

    Parameters
    ----------
    spec : BenchSpec
        The bench file.
    out_dir : Path
        The test's folder: its trace (``trace.blf``), the firmware's NVM image
        (``fw.nvm``), node programs' logs.
    faults : tuple of FaultSpec
        Faults on the nodes' connections, with their windows in s from tick 0.
    seed : int
        Seed of the faults' random streams.
    """

    def __init__(
        self,
        spec: BenchSpec,
        out_dir: Path,
        *,
        faults: tuple[FaultSpec, ...] = (),
        seed: int = 0,
        span_s: float = DEFAULT_SPAN_S,
    ) -> None:
        self.spec = spec
        self.out_dir = Path(out_dir)
        self.faults = tuple(faults)
        self.seed = seed
        self.span_s = span_s
        self.source = LiveSource()
        self.judged: list[Judged] = []
        self.events: list[Event] = [
            Event(f.t_from, f"fault {fault_text(f)}", "fault", min(f.t_to, span_s))
            for f in self.faults
        ]
        self.nvm_path: Path | None = None
        self._bench: Bench | None = None
        self._closed: Bench | None = None
        self._counters: dict[int, int] = {}
        self.gains = GainsAccess(self)
        self.measure_vars: tuple[Any, ...] = ()
        self.measure_prescaler = 1
        self.daq: BenchDaq | None = None
        """The test's XCP DAQ measurement while it runs (:mod:`host.benchtest.daq`)."""
        self.measurement: Measurement | None = None
        """What it measured, once the bench is closed."""
        self._daq_bus: contextlib.ExitStack | None = None
        self.cannot_measure: str | None = None
        """Why the device cannot be measured (the test is INCONCLUSIVE), None if it can."""

    def measure(self, names: Sequence[object], *, prescaler: int = 1) -> None:
        """Measure these firmware variables over XCP DAQ from tick 0 on (before :meth:`open`;
        the ``measure`` marker's names and prescaler)."""
        if self._bench is not None:
            raise InputError("measure before the bench opens (the @pytest.mark.measure marker)")
        if (
            isinstance(prescaler, bool)
            or not isinstance(prescaler, int)
            or not 1 <= prescaler <= 255
        ):
            raise InputError(f"@pytest.mark.measure: prescaler must be 1..255, got {prescaler!r}")
        if self.spec.device.firmware == "qemu" and not self.spec.realtime:
            # known before the device is asked: its lock-step image does not offer DAQ
            raise Unsupported(
                "the emulated MCU on the frame trigger (lock-step) offers XCP calibration only; "
                "it measures over XCP DAQ on its own timer, in real time"
            )
        self.measure_vars = variables_of(names)
        self.measure_prescaler = prescaler

    # -- lifecycle ---------------------------------------------------------------------
    def open(self) -> BenchSession:
        spec = self.spec
        self.out_dir.mkdir(parents=True, exist_ok=True)
        device: DeviceSlot | None = None
        firmware = spec.device.firmware if spec.device.firmware in ("c", "qemu") else "python"
        if spec.device.firmware != "external":
            self.nvm_path = self.out_dir / "fw.nvm"
            write_bytes(self.nvm_path, nvm.encode(starting_set(spec)))
        if spec.device.firmware == "process":
            assert self.nvm_path is not None
            device = ProcessNode(
                "firmware",
                firmware_argv(spec.device.implementation, self.nvm_path, spec.device.command),
                self.out_dir / "nodes",
                ready_timeout_s=spec.device.ready_timeout_s,
            )
        elif spec.device.firmware == "external" and spec.realtime:
            where = ", ".join(f"{k}={v}" for k, v in spec.bus.items()) or "python-can's default"
            device = ExternalDevice(
                spec.bus,
                where,
                answer_timeout_s=spec.device.answer_timeout_s,
                plant_too=spec.plant == "none",
            )
        elif spec.device.firmware in ("external", "qemu") and not spec.realtime:
            refusal = frame_trigger_refusal(self.faults)
            if refusal is not None:
                raise Unsupported(f"{refusal}; a bench file in real time can test it")
        scenario = bench_scenario(spec, self.span_s)
        opts = BenchOptions(
            scenario=scenario,
            out_dir=self.out_dir,
            clock=spec.clock,
            firmware_bus=(
                dict(spec.bus) if spec.device.firmware == "external" and not spec.realtime else None
            ),
            plots=False,
            xcp=True,
            nvm_path=self.nvm_path,
            firmware=firmware,
            faults=self.faults,
            fault_seed=self.seed,
            host_source=self.source,
            rearm=False,
            firmware_node=spec.node_factory(),
            device=device,
            plant_device=self._plant_slot(scenario),
            measure=self.measure_vars if self._in_bench_daq else (),
            measure_prescaler=self.measure_prescaler,
        )
        bench = Bench(opts)
        bench.__enter__()
        self._bench = bench
        if self.measure_vars:
            self._start_daq(bench)
        return self

    @property
    def _in_bench_daq(self) -> bool:
        """The firmware runs in the bench's process: the bench's own DAQ node measures it."""
        return self.spec.device.firmware in ("model", "c")

    def _start_daq(self, bench: Bench) -> None:
        if self._in_bench_daq:
            node = bench.daq_node
            assert node is not None
            self.daq = InBenchDaq(node, bench.opts.epoch_s)
            return
        stack = contextlib.ExitStack()
        try:
            bus = stack.enter_context(self.master())
            daq = RemoteDaq(
                bus,
                self.measure_vars,
                prescaler=self.measure_prescaler,
                start_k=bench.k,
                realtime=self.realtime,
                journal=journal_of(self.out_dir),
            )
        except CannotMeasure as exc:
            stack.close()
            self.cannot_measure = str(exc)
            names = ", ".join(v.name for v in self.measure_vars)
            check = Check(f"measure {names}", Verdict.INCONCLUSIVE, str(exc), t_s=0.0)
            self.judged.append(Judged(check, None))
            return
        except BaseException:
            stack.close()
            raise
        self.daq = daq
        self._daq_bus = stack
        if self.realtime and bench.k == 0:  # the setup's round trips are not the bench's lateness
            bench.clock.restart(align_s=PERIOD_S)  # type: ignore[union-attr]

    def _plant_slot(self, scenario: Scenario) -> DeviceSlot | None:
        """The plant as a program of its own (``[plant] run = "process"``) or the rig's."""
        if self.spec.plant == "process":
            nodes = self.out_dir / "nodes"
            nodes.mkdir(parents=True, exist_ok=True)
            path = freeze(scenario, nodes / "plant-scenario.json")
            return ProcessNode(
                "plant",
                plant_argv(path),
                nodes,
                ready_timeout_s=self.spec.device.ready_timeout_s,
                sends=PLANT_SENDS,
            )
        if self.spec.plant == "none":
            return RigPlant(", ".join(f"{k}={v}" for k, v in self.spec.bus.items()) or "the bus")
        return None

    def close(self) -> None:
        """Finish the bench: its trace keeps its final name whatever the test's outcome."""
        bench, self._bench = self._bench, None
        if bench is None:
            return
        daq, self.daq = self.daq, None
        try:
            if daq is not None:
                self.measurement = daq.finish()
            bench.finish()
            if self.measurement is None:
                self.measurement = bench.measurement
        finally:
            try:
                if daq is not None:
                    daq.close()
                if self._daq_bus is not None:
                    self._daq_bus.close()
                    self._daq_bus = None
            finally:
                bench.__exit__(None, None, None)
            self._closed = bench
        self._write_measurement()

    def _write_measurement(self) -> None:
        """The test's measurement as MF4 beside its trace (its journal then goes); kept as
        the journal where asammdf is not installed."""
        measured = self.measurement
        if measured is None or not measured.groups:
            return
        try:
            measured.write_mf4(self.out_dir / MF4_NAME)
        except UnavailableError:
            pass  # the journal beside the trace holds every sample (pneubench measure --recover)

    def __enter__(self) -> BenchSession:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def bench(self) -> Bench:
        if self._bench is None:
            raise BenchError("the bench is not open")
        return self._bench

    @property
    def trace_path(self) -> Path:
        return self.out_dir / "trace.blf"

    @property
    def records(self) -> list[Record]:
        bench = self._bench if self._bench is not None else self._closed
        return bench.recorder.records if bench is not None else []

    @property
    def now(self) -> float:
        """Seconds from tick 0 to the next tick (what the next frames will be stamped)."""
        return round(self.bench.k * PERIOD_S, 9)

    @property
    def realtime(self) -> bool:
        return self.spec.realtime

    @property
    def judgement(self) -> Judgement:
        return Judgement(tuple(j.check for j in self.judged))

    @property
    def verdict(self) -> Verdict:
        return self.judgement.verdict

    def note(self, text: str) -> None:
        """A marker on the plots (a step of the test, in its words)."""
        self.events.append(Event(self.now, text, "note"))

    # -- running -----------------------------------------------------------------------
    def tick(self) -> None:
        """One period of the bench."""
        bench = self.bench
        if bench.done:
            raise BenchError(
                f"the test ran past the bench's longest run ({bench.scenario.duration_s:g} s)"
            )
        k = bench.k
        bench.tick()
        if self.daq is not None:
            self.daq.after_tick(k)

    def run(self, seconds: float) -> None:
        """Run the bench for ``seconds`` (whole periods)."""
        for _ in range(_periods(seconds, "run")):
            self.tick()

    def run_to(self, t_s: float) -> None:
        """Run until ``t_s`` seconds from tick 0 (nothing if already there)."""
        while self.now < t_s - EPS_S:
            self.tick()

    def run_until(
        self, signal: str, op: str, value: float | str, *, within: float, hi: float | None = None
    ) -> float | None:
        """Run until ``signal OP value`` holds at a new sample, at most ``within`` s.

        Returns the time it held (s from tick 0), None if not by the deadline.  Nothing is
        judged: a condition the test requires is an :meth:`expect`.
        """
        cond = Condition.of(signal, op, value, hi)
        now = self.now
        return self._run_until(cond, now, now + _duration(within, "within"), len(self.records))

    def _run_until(self, cond: Condition, start: float, by: float, seen: int) -> float | None:
        while True:
            got = samples(self.records[seen:], cond.ref, t0=0.0).between(start, by + 1e-6)
            seen = len(self.records)
            for t, x in zip(got.t_s, got.values, strict=True):
                if cond.holds(x):
                    return t
            if self.now > by + EPS_S:
                return None
            self.tick()

    def _in_background(self, fn: Callable[[], T], timeout_s: float = 10.0) -> T:
        """Real time: ``fn`` in a thread while this thread keeps the bench ticking."""
        box: dict[str, Any] = {}

        def body() -> None:
            try:
                box["value"] = fn()
            except BaseException as exc:  # noqa: BLE001 - handed to the test's thread
                box["error"] = exc

        thread = threading.Thread(target=body, name="bench-xcp", daemon=True)
        thread.start()
        deadline = self.now + timeout_s
        while thread.is_alive():
            if self.now > deadline:
                raise BenchError(f"an XCP exchange took longer than {timeout_s:g} s of bench time")
            self.tick()
        thread.join()
        if "error" in box:
            raise box["error"]
        value: T = box["value"]
        return value

    def during(self, fn: Callable[[], T]) -> T:
        """``fn`` (an XCP exchange): between two ticks in lock-step, beside them in real time."""
        return self._in_background(fn) if self.realtime else fn()

    # -- driving -----------------------------------------------------------------------
    def drive(
        self,
        *,
        setpoint: float | None = None,
        enable: bool | None = None,
        controller: str | int | None = None,
        payload: float | None = None,
        trial_start: bool = False,
    ) -> None:
        """What the host sends from the next period on (SETPOINT and EXPERIMENT), in m and kg;
        ``controller`` by its value-table name (``"PID"``) or code."""
        said = self.source.drive(
            setpoint=setpoint,
            enable=enable,
            controller=controller,
            payload=payload,
            trial_start=trial_start,
        )
        if said:
            self.events.append(Event(self.now, ", ".join(said)))

    def start(
        self, *, setpoint: float = 0.1, controller: str | int = "ILC", within: float = 0.5
    ) -> Check:
        """Enable the firmware at ``setpoint`` and expect RUN within ``within`` s."""
        self.drive(setpoint=setpoint, controller=controller, enable=True)
        return self.expect("NodeState", "==", "RUN", within=within, name="runs once enabled")

    def play(self, scenario: str | Scenario, *, run: bool = True) -> tuple[float, float]:
        """Drive a scenario's reference, controller, trial starts and payload from now on
        (a shipped name or a TOML file); run it to its end unless ``run`` is False.
        Returns its window ``(start, end)`` in s from tick 0."""
        sc = load_scenario(scenario) if isinstance(scenario, str) else scenario
        start = self.now
        self.source.play(sc, self.bench.k)
        self.events.append(Event(start, f"play {sc.name}"))
        end = start + sc.duration_s
        if run:
            self.run_to(end)
        return start, end

    def send(
        self,
        message: str,
        signals: Mapping[str, float | str] | None = None,
        *,
        data: bytes | None = None,
        counter: int | None = None,
        crc: int | None = None,
        length: int | None = None,
        extended: bool = False,
        fd: bool = False,
        remote: bool = False,
    ) -> can.Message:
        """Send one frame of ``message`` from the host's connection, recorded in the trace.

        ``signals`` by name (physical, or value-table names), the others 0; a protected
        message gets its CRC and the next alive counter of the test's own sequence.
        ``data`` gives the payload as it is (nothing encoded).  To send a frame that is
        wrong on purpose: ``counter`` (this alive counter), ``crc`` (this CRC byte),
        ``length`` (cut or padded with zeros), ``extended``, ``fd``, ``remote``.
        """
        frame_id = message_id(message)
        if data is None:
            payload = self._encode(message, frame_id, signals or {})
            if frame_id in dbc.PROTECTED_FRAME_IDS:
                n = self._counters.get(frame_id, 0) if counter is None else counter
                if not 0 <= n <= 15:
                    raise InputError(f"{message}: alive counter {n} is not in 0..15")
                e2e.protect(dbc.e2e_data_id(frame_id), payload, n)
                self._counters[frame_id] = (n + 1) & 0x0F
            if crc is not None:
                if not 0 <= crc <= 255:
                    raise InputError(f"{message}: CRC {crc} is not a byte")
                payload[0] = crc
        else:
            payload = bytearray(data)
        if length is not None:
            if not 0 <= length <= (64 if fd else 8):
                raise InputError(f"{message}: length {length} is not a CAN frame's")
            payload = (payload + bytes(64))[:length]
        stamp = self.bench.stamp(self.now)
        msg = can.Message(
            timestamp=stamp,
            arbitration_id=frame_id,
            data=bytes(payload),
            is_extended_id=extended,
            is_fd=fd,
            is_remote_frame=remote,
            dlc=len(payload) if remote else None,
        )
        self.bench.recorder.bus.send(msg)
        self.bench.recorder.own([msg], stamp)
        return msg

    @staticmethod
    def _encode(message: str, frame_id: int, signals: Mapping[str, float | str]) -> bytearray:
        c = codec(frame_id)
        values: dict[str, float] = dict.fromkeys(c.signals, 0)
        for name, value in signals.items():
            if name not in values:
                resolve(f"{message}.{name}")  # the DBC's word for what is wrong
            ref = resolve(f"{message}.{name}")
            values[name] = ref.value_of(value) if isinstance(value, str) else value
        try:
            return bytearray(c.encode(values))
        except ValueError as exc:
            raise InputError(f"{message}: {exc}") from None

    def nvm_file(self) -> Path:
        """The firmware's NVM image (a file the bench wrote before the boot); Unsupported
        for an external device, which keeps its own."""
        if self.nvm_path is None:
            raise Unsupported("the device keeps its NVM image itself (firmware = external)")
        return self.nvm_path

    def reboot(self) -> None:
        """Power-cycle the firmware: it boots from its NVM image (RAM, counters, trials lost;
        the emulated MCU: a board reset); Unsupported for an external device (its rig
        power-cycles it)."""
        if self.spec.device.firmware == "external":
            raise Unsupported("the device is power-cycled by its rig, not by the bench")
        if self.measure_vars:
            raise Unsupported(
                "a power cycle ends the firmware's XCP session, and with it the test's DAQ "
                "measurement: a measured test cannot reboot the firmware"
            )
        self.bench.reboot_firmware()
        self.events.append(Event(self.now, "reboot", "reboot"))

    # -- reading -----------------------------------------------------------------------
    def samples(self, signal: str, start_s: float = 0.0, end_s: float = math.inf) -> Samples:
        """Every sample of ``signal`` (E2E-checked frames) in ``[start_s, end_s)``."""
        return samples(self.records, resolve(signal), t0=0.0).between(start_s, end_s)

    def latest(self, signal: str) -> float:
        """The newest sample of ``signal``; InputError if none came yet."""
        ref = resolve(signal)
        for rec in reversed(self.records):
            if rec.can_id == ref.frame_id:
                got = samples([rec], ref, t0=0.0)
                if got.values:
                    return got.values[0]
        raise InputError(f"no valid {ref.message} frame yet")

    def fault_did(self, fault: str, what: str) -> int:
        """How many frames the test's ``fault`` (its name, as ``malformed``) has ``what``
        (``injected``, ``corrupted``, ``dropped``...) so far, over every connection it is on:
        what the device was given, which in real time may differ from the window's periods
        (a node that did not read in a period took no frame of it).  BenchError if the test
        has no such fault."""
        if not any(f.name == fault for f in self.faults):
            raise BenchError(f"this test has no {fault!r} fault")
        return self.bench.faults.counted(fault, what)

    # -- expectations ------------------------------------------------------------------
    def expect(
        self,
        signal: str,
        op: str,
        value: float | str,
        *,
        within: float,
        since: float | None = None,
        hi: float | None = None,
        name: str = "",
    ) -> Check:
        """``signal OP value`` at some sample within ``within`` s of ``since`` (default now;
        a time already run, to time a reaction from its cause), running the bench until it
        holds or the deadline passes."""
        cond = Condition.of(signal, op, value, hi)
        start = self.now if since is None else _duration(since, "since")
        if start > self.now + EPS_S:
            raise InputError(f"since = {start:g} s is ahead of the bench ({self.now:g} s)")
        by = start + _duration(within, "within")
        first = self._index_at(start)
        self._run_until(cond, start, by, first)
        check = Reaches(signal, op, value, by, after_s=start, hi=hi, name=name).judge(
            self._frames(first)
        )
        lines = (cond.value,) if cond.op not in ("in", "has", "lacks") else ()
        band = (cond.value, cond.hi) if cond.op == "in" and cond.hi is not None else None
        return self.record(check, Evidence((cond.ref.name,), start, by, band, lines), start)

    def _index_at(self, t_s: float) -> int:
        """The index of the first record stamped at or after ``t_s`` (s from tick 0)."""
        records = self.records  # stamped in s from tick 0 (the bench's epoch is 0)
        i = len(records)
        while i > 0 and records[i - 1].t_s >= t_s - EPS_S:
            i -= 1
        return i

    def expect_always(
        self,
        signal: str,
        op: str,
        value: float | str,
        *,
        for_s: float,
        hi: float | None = None,
        name: str = "",
    ) -> Check:
        """``signal OP value`` at every sample of the next ``for_s`` s (runs the bench)."""
        cond = Condition.of(signal, op, value, hi)
        start, first = self.now, len(self.records)
        self.run(for_s)
        check = Always(signal, op, value, start, self.now, hi=hi, name=name).judge(
            self._frames(first)
        )
        lines = (cond.value,) if cond.op not in ("in", "has", "lacks") else ()
        return self.record(check, Evidence((cond.ref.name,), start, self.now, None, lines), start)

    def expect_band(
        self, signal: str, lo: float, hi: float, *, for_s: float, name: str = ""
    ) -> Check:
        """``signal`` within ``[lo, hi]`` at every sample of the next ``for_s`` s."""
        ref = Condition.of(signal, "in", lo, hi).ref
        start, first = self.now, len(self.records)
        self.run(for_s)
        check = InBand(signal, lo, hi, start, self.now, name=name).judge(self._frames(first))
        return self.record(check, Evidence((ref.name,), start, self.now, (lo, hi)), start)

    def expect_absent(self, message: str, *, for_s: float, name: str = "") -> Check:
        """No frame of ``message`` in the next ``for_s`` s."""
        message_id(message)
        start, first = self.now, len(self.records)
        self.run(for_s)
        check = Absent(message, start, self.now, name=name).judge(self._frames(first))
        return self.record(check, Evidence((), start, self.now, message=message), start)

    def expect_value(
        self,
        name: str,
        measured: float,
        op: str,
        limit: float,
        *,
        unit: str = "",
        signals: tuple[str, ...] = (),
        window: tuple[float, float] | None = None,
        data: Sequence[Measured] = (),
    ) -> Check:
        """A number the test computed from the frames, against its limit (plotted with
        ``signals`` over ``window`` if given); ``data``: the measured samples it was computed
        from (:meth:`measured`), whose losses make it INCONCLUSIVE."""
        check = qualify(Value(name, measured, op, limit, unit, t_s=self.now).judge(), data)
        evidence = (
            Evidence(tuple(resolve(s).name for s in signals), window[0], window[1], lines=())
            if signals and window is not None
            else None
        )
        start = window[0] if window is not None else self.now
        return self.record(check, evidence, start)

    def check(self, expectation: Expectation) -> Check:
        """Judge any expectation of :mod:`host.analysis.expect` on every frame so far (its
        windows in s from tick 0: a window that has run, as after :meth:`play`)."""
        check = expectation.judge(RunFrames(self.records, 0.0, self.now))
        start = float(getattr(expectation, "start_s", getattr(expectation, "after_s", 0.0)))
        end = getattr(expectation, "end_s", None) or getattr(expectation, "by_s", None)
        names = tuple(
            resolve(s).name
            for s in (getattr(expectation, "signal", None), getattr(expectation, "reference", None))
            if isinstance(s, str)
        )
        evidence = Evidence(names, start, float(end) if end is not None else self.now)
        return self.record(check, evidence, start)

    def _frames(self, first: int) -> RunFrames:
        return RunFrames(self.records[first:], 0.0, self.now)

    # -- measurement -------------------------------------------------------------------
    def measured(self, name: str) -> Measured:
        """A measured variable's samples so far (s from tick 0, physical values); every DTO
        of the ticks run is waited for first."""
        return self.measured_together(name)[0]

    def measured_together(self, *names: str) -> tuple[Measured, ...]:
        """Several measured variables from one look at what arrived (a computation over
        variables of one DAQ list then sees the same samples of each)."""
        if self.cannot_measure is not None:
            raise CannotMeasure(self.cannot_measure)
        if self.daq is None:
            raise InputError(
                f"{', '.join(names)}: this test measures nothing; name its variables with "
                "@pytest.mark.measure(...)"
            )
        return self.daq.measured(*names)

    def measured_gains(self) -> dict[str, float]:
        """The active set the firmware measured on, physical, by short name (read over XCP
        as the measurement started: a measured test holds the one XCP session)."""
        if self.cannot_measure is not None:
            raise CannotMeasure(self.cannot_measure)
        raw = self.daq.calibration if self.daq is not None else None
        if raw is None:
            raise InputError("this test measures nothing: @pytest.mark.measure(...) first")
        return physical(Params(**raw))

    def expect_measured(
        self,
        variable: str,
        op: str,
        value: float,
        *,
        hi: float | None = None,
        longest: float | None = None,
        start_s: float = 0.0,
        end_s: float | None = None,
        name: str = "",
    ) -> Check:
        """Every sample of a measured variable in ``[start_s, end_s)`` (default: up to now)
        meets ``op value`` (``<``, ``<=``, ``==``, ``!=``, ``>=``, ``>``, ``in`` [value,
        hi], ``abs<=``, ``abs>=``); with ``longest``, the condition may hold but never
        for longer than ``longest`` s in a row.  INCONCLUSIVE where the measurement lost
        samples or has none in the window (module :mod:`host.benchtest.daq`)."""
        if op not in OPS:
            raise InputError(f"expect_measured: unknown condition {op!r} (one of {', '.join(OPS)})")
        if op == "in" and hi is None:
            raise InputError("expect_measured: 'in' needs hi=")
        value = _finite(value, "value")
        if hi is not None:
            hi = _finite(hi, "hi")
        if longest is not None:
            longest = _duration(longest, "longest")
        end = self.now if end_s is None else _duration(end_s, "end_s")
        start = _duration(start_s, "start_s")
        m = self.measured(variable).between(start, end)
        limit = f"{op} {value:g}" + (f"..{hi:g}" if hi is not None else "")
        title = name or (
            f"{m.name} {limit}" + (f" for at most {longest:g} s in a row" if longest else "")
        )
        check = judge(m, op, value, hi, longest=longest, title=title, start_s=start, end_s=end)
        return self.record(check, Evidence((), start, end), start)

    # -- verdicts ----------------------------------------------------------------------
    def record(self, check: Check, evidence: Evidence | None, start_s: float) -> Check:
        check = self._qualify(check, start_s)
        self.judged.append(Judged(check, evidence))
        if check.verdict is Verdict.FAIL:
            raise RequirementFailed(check)
        return check

    def bench_misses(self, start_s: float, end_s: float) -> list[tuple[float, float]]:
        """Real time: (t, how late, s; NaN when not known) in ``[start_s, end_s]`` of the
        bench's missed deadlines and, for a firmware that runs on this machine, of its own
        timer's overruns."""
        if not self.realtime:
            return []
        bench = self._bench if self._bench is not None else self._closed
        if bench is None:
            return []
        a, b = start_s - PERIOD_S, end_s + EPS_S
        out = [(t, late) for t, late in bench.missed if a <= t <= b]
        if self.spec.simulated and self.spec.device.firmware == "process":
            got = self.samples("OverrunCount", start_s, end_s + PERIOD_S)
            previous = None
            for t, x in zip(got.t_s, got.values, strict=True):
                if previous is not None and x > previous:
                    out.append((t, math.nan))
                previous = x
        return sorted(out)

    def _qualify(self, check: Check, start_s: float) -> Check:
        if not self.realtime or check.verdict not in (Verdict.PASS, Verdict.FAIL):
            return check
        decided = check.t_s if check.t_s is not None else self.now
        # a FAIL may have its cause before its window; so may anything a device on its own
        # clock did (a bench that stalled starved it of feedback: it may have gone SAFE)
        own_clock = self.spec.device.firmware in ("process", "external")
        since = 0.0 if check.verdict is Verdict.FAIL or own_clock else start_s
        misses = self.bench_misses(since, max(decided, self.now))
        if not misses:
            return check
        worst = max((late for _, late in misses if not math.isnan(late)), default=math.nan)
        how = f", the worst {worst * 1e3:.1f} ms late" if not math.isnan(worst) else ""
        return replace(
            check,
            verdict=Verdict.INCONCLUSIVE,
            detail=(
                f"the bench missed {len(misses)} deadline(s) between {since:g} and "
                f"{decided:g} s{how} (first at {misses[0][0]:g} s): the check alone said "
                f"{check.verdict.name}: {check.detail}"
            ),
        )

    # -- the report's view ---------------------------------------------------------------
    def to_json(self) -> dict[str, object]:
        """The test's bench, checks, events and trace, as the report reads them."""
        return {
            "bench": self.spec.name,
            "bench_file": str(self.spec.path) if self.spec.path else None,
            "firmware": self.spec.device.firmware,
            "clock": self.spec.clock,
            "faults": [fault_text(f) for f in self.faults],
            "verdict": self.verdict.name,
            "trace": str(self.trace_path) if self.trace_path.exists() else None,
            "checks": [j.to_json() for j in self.judged],
            "events": [
                {"t_s": e.t_s, "text": e.text, "kind": e.kind, "until_s": e.until_s}
                for e in self.events
            ],
            "sim_time_s": self.now if self._bench is not None else None,
            "measurement": self._measurement_json(),
        }

    def _measurement_json(self) -> dict[str, Any] | None:
        if not self.measure_vars:
            return None
        m = self.measurement
        mf4 = self.out_dir / MF4_NAME
        return {
            "variables": [v.name for v in self.measure_vars],
            "prescaler": self.measure_prescaler,
            "file": str(mf4) if mf4.exists() else None,
            "samples": sum(len(g.t_s) for g in m.groups) if m is not None else None,
            "problems": m.problems() if m is not None else ["the measurement was not collected"],
        }

    @contextmanager
    def master(self) -> Iterator[can.BusABC]:
        """A connection for an XCP master (reaching a process firmware at once)."""
        bench = self.bench
        if self.daq is not None:
            raise InputError(
                "this test measures over XCP DAQ, which holds the firmware's one XCP session "
                "(XCP on CAN has one master): calibrate in a test that does not measure"
            )
        bus = bench.faults.open("xcp")
        device = bench.opts.device
        wrap = getattr(device, "master_bus", None)
        conn = wrap(bus) if wrap is not None else bus
        try:
            yield conn
        finally:
            conn.shutdown()
            bus.shutdown()


def fault_text(f: FaultSpec) -> str:
    """A fault as written, with its window (``at=N`` windows are drawn at random)."""
    if f.at:
        return f"{f.describe()} at {f.at} random windows of {f.for_s:g} s"
    end = "the end" if math.isinf(f.t_to) else f"{f.t_to:g} s"
    return f"{f.describe()} from {f.t_from:g} s to {end}"


def _duration(seconds: float, what: str) -> float:
    if isinstance(seconds, bool) or not isinstance(seconds, int | float):
        raise InputError(f"{what}: expected seconds, got {seconds!r}")
    if not math.isfinite(seconds) or seconds < 0:
        raise InputError(f"{what}: expected a finite number of seconds >= 0, got {seconds!r}")
    return float(seconds)


def _finite(x: float, what: str) -> float:
    if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
        raise InputError(f"{what}: expected a finite number, got {x!r}")
    return float(x)


def _periods(seconds: float, what: str) -> int:
    return round(_duration(seconds, what) / PERIOD_S)
