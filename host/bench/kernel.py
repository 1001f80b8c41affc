"""The kernel engine: a lock-step bench run in one compiled loop, byte-equal to the bus path.

:func:`run` takes the :class:`~host.bench.lockstep.BenchOptions` of
:func:`host.bench.lockstep.run` and gives its :class:`~host.bench.lockstep.
BenchResult`: the same frames (the kernel's arrays become the recorder's
records), so the same trace, metrics (:func:`host.analysis.results.assemble`,
the one results function), metrics.json and plots.  What the loop is and why
it is byte-equal: :mod:`host.bench.kernel_loop`; how it is compiled:
:mod:`host.bench.kernel_build`.

Why numba calling the C firmware, and not a C loop calling a compiled plant:
the plant is numba code already, so the loop, the plant's physics and the
nodes' own functions compile into one machine-code function and the plant is
called without a boundary; the C firmware is one direct call per tick
(``fw_host_tick``, measured 0.25 us).  A C loop would have had to call the
plant through a numba ``cfunc`` pointer and carry the host's and the
bridge's frame rules in C, a second source of each.  The figures are in
benchmarks/kernel.py (kernel tick against the bare compiled plant's).

The metrics are computed from the loop's frame arrays as they are
(:class:`~host.analysis.frames.FrameTable`), through the results function every
run goes through (:func:`host.analysis.results.assemble`).

The Python side runs what happens between ticks: the segments of
:data:`SEGMENT_TICKS` ticks (progress and Ctrl-C are looked at between them),
and a scheduled gain change, pushed over XCP exactly as the bus path pushes it
(:class:`~host.nodes.calibrator.GainPusher` against the C firmware's XCP slave
on the same calibration pages, on a private in-process channel whose frames
are recorded and handed to the loop as the nodes would have seen them).

What the kernel cannot do (:func:`unsupported`: fault injection, real time,
the Python firmware, a bus of the caller's, a test plant, an NVM image) runs
on the bus path; :mod:`host.bench.engines` chooses and says so once.
"""

from __future__ import annotations

import contextlib
import importlib.util
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import dbc
from dbc import e2e
from dbc.enums import CONTROLLER_NAMES
from host.analysis import results
from host.analysis.artifacts import write_artifacts
from host.analysis.frames import FrameTable
from host.analysis.results import RunResult
from host.analysis.trace import Record, open_record_writer
from host.base.errors import BenchError, UnavailableError
from host.bench import firmware as firmware_impl
from host.bench import kernel_loop as L
from host.bench.lockstep import (
    BenchOptions,
    BenchResult,
    RunInterrupted,
    check_boot_source,
    partial_trace_path,
)
from host.bench.wiring import private_bus
from host.interfaces.busopts import open_bus
from host.nodes.calibrator import GainPusher
from host.nodes.excitation import excitation_payload
from host.nodes.firmware import firmware_summary
from host.nodes.realtime import StopFlag, stop_on_signals
from host.nodes.sender import info_payloads
from host.nodes.xcp_adapter import XcpAdapter
from host.scenarios.scenario import GainChange, Scenario, initial_params
from sim_bridge.chambers import FREE
from sim_bridge.compiled import CompileUnavailable
from sim_bridge.integrator import PAIRS
from sim_bridge.node import VALVE_TIMEOUT_PERIODS
from sim_bridge.params import PlantParams
from sim_bridge.plant import Plant
from sim_bridge.sensor import PositionSensor

SEGMENT_TICKS = 500
"""Ticks per call into the compiled loop (between two: progress, Ctrl-C, a gain change)."""
ENGINE = "kernel"


class KernelUnavailable(UnavailableError):
    """The kernel cannot run these options here; the message says why in one line."""


def unsupported(opts: BenchOptions) -> str | None:
    """Why the kernel cannot run ``opts`` (one line), or None when it can.

    Checks what the options ask for, then whether the C firmware and numba are
    here (without compiling anything).
    """
    sc = opts.scenario
    faults = sc.faults if opts.faults is None else opts.faults
    if faults:
        return "fault injection runs on the bus (the kernel has no bus to inject into)"
    if opts.clock != "lockstep":
        return "real time runs on the bus (the kernel is lock-step only)"
    if opts.firmware != "c":
        return f"the {opts.firmware} firmware runs on the bus (the kernel calls the C firmware)"
    if opts.bus_kwargs is not None:
        return "a bus of the caller's runs on the bus path"
    if opts.plant_model is not None:
        return "a test plant runs on the bus (the kernel steps the bench's plant)"
    if opts.nvm_path is not None:
        return "booting from an NVM image runs on the bus"
    from firmware_c import binding  # deferred: the compiled extension

    why = binding.unavailable_reason()
    if why is not None:
        return f"C firmware unavailable: {why}"
    if importlib.util.find_spec("numba") is None:
        return "numba is not installed"
    return None


def prepare(method: str = "bs32") -> float:
    """Compile (or load) the loop in this process now; the seconds it took.

    A study calls it before it sends work to its workers, so that they load the
    cache instead of compiling it each.
    """
    from host.bench import kernel_build  # deferred: numba

    t0 = time.perf_counter()
    try:
        kernel_build.loop(method)
        sc = _probe_scenario()
        _Run(BenchOptions(scenario=sc, out_dir=Path("."), firmware="c", trace_name=None,
                          plots=False)).run()  # fmt: skip
    except CompileUnavailable as exc:
        raise KernelUnavailable(str(exc)) from None
    return time.perf_counter() - t0


def cached(method: str = "bs32") -> bool:
    """Whether the loop is compiled in the cache already (:func:`prepare` then only loads it)."""
    from host.bench import kernel_build  # deferred: numba

    return kernel_build.cached(method)


def _probe_scenario() -> Scenario:
    from host.scenarios.scenario import parse  # a two-tick hold: compiles every branch's code

    return parse({"name": "kernel-probe", "duration_s": 0.02, "reference": [
        {"hold": 0.0, "for_s": 0.02}]})  # fmt: skip


def simulate(opts: BenchOptions, *, keep_records: bool = True) -> RunResult:
    """The bench run of ``opts`` in the compiled loop: :func:`host.bench.lockstep.simulate`'s
    result (nothing written but the trace).

    ``keep_records`` False: the result's ``records`` left empty (an evaluation reads
    its metrics only; they come from the frame arrays either way).

    Raises :class:`KernelUnavailable` when :func:`unsupported` says why; the
    bus path's errors otherwise (a plant that cannot be integrated: BenchError),
    and :class:`~host.bench.lockstep.RunInterrupted` on Ctrl-C, as it does.
    """
    why = unsupported(opts)
    if why is not None:
        raise KernelUnavailable(why)
    return _Run(opts, keep_records=keep_records).finish()


def run(opts: BenchOptions) -> BenchResult:
    """:func:`simulate`, then metrics.json and the plots (:func:`host.bench.lockstep.run`'s)."""
    try:
        result = simulate(opts)
    except RunInterrupted as stopped:
        files = write_artifacts(stopped.result, Path(opts.out_dir), plots=opts.plots)
        raise RunInterrupted(BenchResult(stopped.result, files)) from None
    return BenchResult(result, write_artifacts(result, Path(opts.out_dir), plots=opts.plots))


@dataclass
class _Frames:
    """The loop's frame arrays: id, tick, length, own (sent by the recorder's node), bytes."""

    fid: np.ndarray
    ftick: np.ndarray
    flen: np.ndarray
    fown: np.ndarray
    fdata: np.ndarray

    @classmethod
    def empty(cls, n: int) -> _Frames:
        return cls(
            np.zeros(n, np.int32), np.zeros(n, np.int32), np.zeros(n, np.uint8),
            np.zeros(n, np.uint8), np.zeros((n, 8), np.uint8),
        )  # fmt: skip

    def table(self, count: int, epoch: float) -> FrameTable:
        """The first ``count`` frames as the metrics read them (timestamps as the recorder's)."""
        t = epoch + self.ftick[:count] * dbc.PERIOD_S
        return FrameTable.of(t, self.fid[:count], self.flen[:count], self.fdata[:count])

    def records(self, count: int, epoch: float) -> tuple[list[Record], list[bool]]:
        """The first ``count`` frames as the recorder's records, and whether each was received."""
        t = (epoch + self.ftick[:count] * dbc.PERIOD_S).tolist()
        rows = self.fdata[:count].tobytes()
        starts = range(0, 8 * count, 8)
        data = [rows[a : a + n] for a, n in zip(starts, self.flen[:count].tolist(), strict=True)]
        recs = list(map(Record, t, self.fid[:count].tolist(), data))
        return recs, (self.fown[:count] == 0).tolist()


def change_ticks(changes: tuple[GainChange, ...], n_ticks: int) -> list[tuple[int, GainChange]]:
    """The tick each gain change is pushed at, by lockstep.run's rule (one per tick at most)."""
    out = []
    pending = list(changes)
    k = 0
    while pending and k < n_ticks:
        t = k * dbc.PERIOD_S
        if pending[0].t_s <= t + 1e-9:
            out.append((k, pending.pop(0)))
            k += 1
            continue
        # the first tick at or after the change (checked by the rule itself, then on)
        k = max(k + 1, math.floor((pending[0].t_s - 1e-9) / dbc.PERIOD_S))
    return out


class _Run:
    """One kernel run: its inputs, state arrays, C structs and frames, and what it leaves."""

    def __init__(self, opts: BenchOptions, *, keep_records: bool = True) -> None:
        from firmware_c import binding  # deferred: the compiled extension
        from host.bench import kernel_build  # deferred: numba

        self.opts = opts
        self.keep_records = keep_records
        sc = self.sc = opts.scenario
        self.n = sc.n_ticks
        params = PlantParams.from_mapping(dict(sc.plant))
        check_boot_source(opts)
        fw = self.fw = firmware_impl.get("c")
        self.cal = fw.calibration(initial_params(sc))
        self.driver = _NoDriver()
        self.node = fw.node(self.driver, params=self.cal.active(), calibration=self.cal)
        model = Plant(params, implementation="pure")
        integ = model.integration()
        self.loop = kernel_build.loop(integ.method)
        self.ffi = binding.require().ffi
        self._host_inputs()
        self._plant_inputs(params, model)
        self._c_structs(binding.require().lib)
        self.changes = change_ticks(sc.gain_changes, self.n)
        self.xcp: _Xcp | None = None
        self.ticks_run = 0
        self.wall = 0.0
        self.interrupted = False

    def _host_inputs(self) -> None:
        """What the host sends, per tick: reference, trial starts, payload, INFO, EXCITATION."""
        sc, n = self.sc, self.n
        self.reference = np.asarray(sc.reference, np.float64)
        self.trial = np.zeros(n, np.uint8)
        self.trial[[k for k in sc.trial_starts if 0 <= k < n]] = 1
        self.payload_host = np.array([sc.payload_at(k * dbc.PERIOD_S) for k in range(n)])
        info = info_payloads(sc)
        self.info = np.zeros((len(info), 8), np.uint8)
        self.info_len = np.array([len(b) for b in info], np.uint8)
        for j, b in enumerate(info):
            self.info[j, : len(b)] = np.frombuffer(b, np.uint8)
        volts = self.opts.excitation or ()
        self.exc = np.zeros((len(volts), 8), np.uint8)
        self.exc_on = np.zeros(len(volts), np.uint8)
        for k in range(min(len(volts), n)):
            data = excitation_payload(volts, k)
            if data is not None:
                self.exc[k, : len(data)] = np.frombuffer(bytes(data), np.uint8)
                self.exc_on[k] = 1
        self.table = e2e.crc_table()

    def _plant_inputs(self, params: PlantParams, model: Plant) -> None:
        """The plant's constants, the sensor's options and draws, and the initial state."""
        integ = model.integration()
        sensor = PositionSensor(params)
        self.sensor = (sensor.delay, bool(sensor.noise_std_m), float(sensor.quantum_m))
        self.noise = np.asarray(sensor.noise(self.n), np.float64)
        self.line = np.zeros(sensor.delay + 1, np.float64)
        self.plant = (
            PAIRS[integ.method], params.voltage_max_v, params.spool_max_m, params.piston_mass_kg,
            params.gravity_m_s2, params.orientation == "vertical",
            bool(params.spool_time_constant_s), integ.constants, integ.atol, integ.rtol,
            integ.clamp_tolerance_m,
        )  # fmt: skip
        self.valve_offset = float(params.valve_offset_v)
        self.ist = np.zeros(L.N_INT, np.int64)
        self.ist[L.I_STOP] = FREE
        self.ist[L.I_KEY_STOP] = -1
        self.ist[L.I_TIMED_OUT] = 1  # no command seen yet: 0 V
        self.ist[L.I_WITHOUT] = VALVE_TIMEOUT_PERIODS
        self.ist[L.I_FW_STATE] = -1
        self.fst = np.zeros(L.N_FLOAT, np.float64)
        self.fst[L.F_Y : L.F_Y + 9] = model.state
        self.fst[L.F_H] = integ.first_step_s
        self.fst[L.F_KEY_V] = self.fst[L.F_KEY_P] = math.nan
        self.fst[L.F_PAYLOAD] = model.payload_kg

    def _c_structs(self, lib: Any) -> None:
        """The node's own host driver, the bridge's C E2E receiver, the frame arrays."""
        ffi = self.ffi
        self.node_addr = int(ffi.cast("uintptr_t", self.node.c))
        host = self.node.host_driver
        self.host_addr = int(ffi.cast("uintptr_t", host))
        self.hostv = np.frombuffer(ffi.buffer(host), np.uint8)
        self.rx = ffi.new("fw_e2e_rx_t *")
        lib.fw_e2e_rx_init(self.rx, dbc.e2e_data_id(dbc.VALVE_COMMAND_ID),
                           dbc.frame_length(dbc.VALVE_COMMAND_ID))  # fmt: skip
        self.rx_addr = int(ffi.cast("uintptr_t", self.rx))
        self.rxv = np.frombuffer(ffi.buffer(self.rx), np.uint8)
        self.cmd = np.zeros((4, 8), np.uint8)
        self.cmd_len = np.zeros(4, np.uint8)
        self.voided = np.zeros(1, np.uint8)
        per_tick = 3 + int(lib.FW_HOST_TX_MAX) + (1 if len(self.exc_on) else 0)
        capacity = self.n * per_tick + (self.n // 100 + 1) * len(self.info) + 64
        self.frames = _Frames.empty(capacity)

    # ------------------------------------------------------------------ the ticks
    def _segment(self, k0: int, k1: int, foreign: list[Record]) -> None:
        fid = np.array([r.can_id for r in foreign], np.int32)
        flen = np.array([len(r.data) for r in foreign], np.uint8)
        fdata = np.zeros((len(foreign), 8), np.uint8)
        for i, r in enumerate(foreign):
            fdata[i, : len(r.data)] = np.frombuffer(r.data, np.uint8)
        rxb = np.zeros((len(foreign) + 32) * 11, np.uint8)
        while True:
            f = self.frames
            status, k = self.loop(
                k0, k1, self.ist, self.fst, self.reference, self.trial, self.payload_host,
                CONTROLLER_NAMES[self.sc.controller], True, self.info, self.info_len,
                self.exc, self.exc_on, fid, flen, fdata, self.plant, self.valve_offset,
                self.sensor, self.noise, self.line, self.table, self.node_addr, self.host_addr,
                self.hostv, self.rx_addr, self.rxv, rxb, self.cmd, self.cmd_len, self.voided,
                f.fid, f.ftick, f.flen, f.fown, f.fdata,
            )  # fmt: skip
            self.ticks_run = k
            if status != L.FULL:
                break
            self._grow()  # more frames than foreseen (a burst of XCP): room, then on
            if k > k0:
                fid, flen, fdata = fid[:0], flen[:0], fdata[:0]  # seen at tick k0 already
            k0 = k
        if status == L.COLLAPSED:
            self._collapsed(k)

    def _grow(self) -> None:
        old, count = self.frames, int(self.ist[L.I_FRAMES])
        new = _Frames.empty(2 * len(old.fid))
        for name in ("fid", "ftick", "flen", "fown", "fdata"):
            getattr(new, name)[:count] = getattr(old, name)[:count]
        self.frames = new

    def _collapsed(self, k: int) -> None:
        """lockstep's PlantTick: the plant's own error, the trace so far kept aside."""
        t_fail = self.ist[L.I_PERIODS] * dbc.PERIOD_S + self.fst[L.F_T_FAILED]
        where = self._write_partial()
        raise BenchError(
            f"the plant could not be integrated at t = {k * dbc.PERIOD_S:.2f} s (step size "
            f"collapsed at t = {t_fail:.6g} s): check the scenario's [plant] values; the run's "
            f"trace so far is in {where}"
        )

    def _write_partial(self) -> Path | None:
        if self.opts.trace_name is None:
            return None
        path = partial_trace_path(Path(self.opts.out_dir) / self.opts.trace_name)
        self._write_trace(path)
        return path

    def run(self) -> None:
        """Every tick, in segments; a gain change pushed between two."""
        changes = list(self.changes)
        foreign: list[Record] = []
        stop = StopFlag()
        with contextlib.ExitStack() as stack:
            stack.enter_context(stop_on_signals(stop))
            if changes:
                self.xcp = stack.enter_context(_Xcp(self))
            wall0 = time.perf_counter()
            k = 0
            while k < self.n:
                if changes and changes[0][0] == k:
                    assert self.xcp is not None
                    _, change = changes.pop(0)
                    pending = self.xcp.pusher.stage(change, k, k * dbc.PERIOD_S)
                    self._segment(k, k + 1, foreign + self.xcp.heard())
                    self.xcp.pusher.confirm(pending)
                    foreign = self.xcp.heard()
                    k += 1
                else:
                    end = min(self.n, k + SEGMENT_TICKS, changes[0][0] if changes else self.n)
                    self._segment(k, end, foreign)
                    foreign = []
                    k = end
                if self.opts.progress is not None:
                    self.opts.progress(k, self.n)
                if stop and k < self.n:
                    self.interrupted = True
                    break
            self.wall = time.perf_counter() - wall0

    # ------------------------------------------------------------------ what it leaves
    def _write_trace(self, path: Path) -> None:
        recs, received = self.frames.records(int(self.ist[L.I_FRAMES]), self.opts.epoch_s)
        writer = open_record_writer(path)
        try:
            for rec, rx in zip(recs, received, strict=True):
                writer.write(rec, rx)
        finally:
            writer.stop()

    def nodes(self) -> dict[str, object]:
        ist = self.ist
        rejected = {
            reason: int(ist[i])
            for reason, i in (("length", L.I_REJ_LENGTH), ("crc", L.I_REJ_CRC),
                              ("counter", L.I_REJ_COUNTER), ("range", L.I_REJ_RANGE))
            if ist[i]
        }  # fmt: skip
        return {
            "plant": {
                "implementation": "compiled",
                "commands_used": int(ist[L.I_USED]),
                "rejected": rejected,
                "valve_timeouts": int(ist[L.I_TIMEOUTS]),
                "dropped": {},
            },
            "firmware": firmware_summary(self.node, self.driver),  # type: ignore[arg-type]
            "host": {
                "setpoints_sent": int(ist[L.I_SP_SENT]),
                "send_errors": 0,
                "late_frames": int(ist[L.I_LATE]),
                "receive_queue": None,  # frames in arrays: no kernel socket to drop them
                "rearms": int(ist[L.I_REARMS]),
                "rearm_retries": int(ist[L.I_RETRIES]),
            },
        }

    def finish(self) -> RunResult:
        """Run, then what lockstep.simulate gives: the trace written, the metrics assembled."""
        opts = self.opts
        self.run()
        count = int(self.ist[L.I_FRAMES])
        records = self.frames.records(count, opts.epoch_s)[0] if self.keep_records else []
        trace_path = Path(opts.out_dir) / opts.trace_name if opts.trace_name is not None else None
        if trace_path is not None:
            partial = partial_trace_path(trace_path)
            self._write_trace(partial)
            os.replace(partial, trace_path)
        sc = self.sc
        extra: dict[str, Any] = {"engine": ENGINE}
        if opts.warnings:
            extra["warnings"] = list(opts.warnings)
        m, series = results.assemble(
            sc.replace(reference=sc.reference[: self.ticks_run]) if self.interrupted else sc,
            self.frames.table(count, opts.epoch_s),  # the arrays, through the one results function
            clock="lockstep",
            processes=False,
            wall_s=self.wall,
            nodes=self.nodes(),
            gain_changes=self.xcp.pusher.log if self.xcp is not None else [],
            interrupted=self.interrupted,
            t0=opts.epoch_s,
            extra=extra,
        )
        result = RunResult(m, series, trace_path, None, records=records, t0=opts.epoch_s)
        if self.interrupted:
            raise RunInterrupted(result)
        return result


class _NoDriver:
    """The C node's driver as firmware_summary reads it: the kernel hands it frames itself."""

    def __init__(self) -> None:
        self.dropped: dict[str, int] = {}

    def receive(self) -> list[object]:
        raise RuntimeError("the kernel ticks the C node itself")

    def send(self, frame: object) -> bool:
        raise RuntimeError("the kernel ticks the C node itself")


class _Xcp:
    """The gain pushes' side: the C firmware's XCP slave on a private channel, a tap on it.

    As in lockstep.run, each push is the :class:`GainPusher`'s, against an
    :class:`XcpAdapter` over the run's calibration pages; :meth:`heard` gives
    the frames since the last call, in bus order, as the nodes saw them.
    """

    def __init__(self, owner: _Run) -> None:
        config = private_bus()
        self.tap = open_bus(config)
        # DAQ offered as the bus path offers it: only to a master the run invites (--xcp)
        slave = owner.fw.xcp_slave(
            owner.cal, ticks=lambda: owner.node.ticks, daq=bool(owner.opts.xcp)
        )
        self.adapter = XcpAdapter(slave, open_bus(config), encode=owner.fw.nvm_encode)
        self.pusher = GainPusher(lambda: open_bus(config))

    def __enter__(self) -> _Xcp:
        self.adapter.start()
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            self.adapter.stop()
        finally:
            self.tap.shutdown()

    def heard(self) -> list[Record]:
        out = []
        while (msg := self.tap.recv(timeout=0)) is not None:
            if not msg.is_error_frame:
                out.append(Record(0.0, msg.arbitration_id, bytes(msg.data)))
        return out
