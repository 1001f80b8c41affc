"""Node processes' wall-clock loop, on an injected clock: no test here sleeps."""

from __future__ import annotations

import math
import os

import can
import pytest

import dbc
from firmware_model import codec, e2e
from firmware_model.node import STATE_READY, STATE_RUN, STATE_SAFE, FirmwareNode
from host.nodes import CATCH_UP_PERIODS, NodeLoop, WindowCounter
from host.nodes.firmware import FirmwareProgram, QueuedDriver
from host.nodes.host import SETPOINT_PHASE_S, HostProgram
from host.nodes.plant import PlantProgram
from host.nodes.realtime import GridClock, Percentiles, StopFlag
from host.scenarios.scenario import load
from sim_bridge.node import BridgeNode
from sim_bridge.params import PlantParams
from sim_bridge.plant import Plant
from tests.helpers.fakebus import T0, FakeBus, FakeTime


def clock(now: FakeTime, phase_s: float = 0.0) -> GridClock:
    return GridClock(phase_s, wall=now, mono=now)


class Recorder(NodeLoop):
    def __init__(self, *args, work_s: dict[int, float] | None = None, **kwargs) -> None:  # noqa: ANN002, ANN003
        super().__init__(*args, **kwargs)
        self.work_s = work_s or {}
        self.at: list[tuple[int, float]] = []

    def on_tick(self, k: int, late_s: float) -> bool:
        self.at.append((k, self.clock.now()))
        self.clock._mono.t += self.work_s.get(len(self.at), 0.0)  # type: ignore[attr-defined]
        return True


def test_grid_deadlines_are_absolute_and_shifted_by_the_phase() -> None:
    now = FakeTime(T0 + 0.0042)
    c = clock(now, phase_s=0.003)
    k = c.index_after(now())
    assert c.deadline(k) == pytest.approx(T0 + 0.013)
    assert c.deadline(k + 100) - c.deadline(k) == pytest.approx(1.0)


def test_the_loop_ticks_on_the_grid_until_its_end() -> None:
    now = FakeTime(T0 + 0.0005)
    loop = Recorder(FakeBus(now), clock(now), end_t=T0 + 0.1)
    stats = loop.run()
    assert [(t - T0) * 1e3 for _, t in loop.at] == pytest.approx(
        [10.0 * i for i in range(1, 10)], abs=1e-3
    )
    assert stats["ticks"] == 9 and stats["overruns"] == 0 and stats["stopped_by"] == "end"
    assert stats["period_error_ms"]["max"] == 0.0


def test_a_stall_is_an_overrun_and_the_missed_periods_are_caught_up() -> None:
    now = FakeTime(T0)
    loop = Recorder(FakeBus(now), clock(now), end_t=T0 + 0.2, work_s={3: 0.035})
    stats = loop.run()
    assert [k for k, _ in loop.at] == list(range(loop.at[0][0], loop.at[0][0] + 19))
    assert stats["overruns"] == 3  # ticks 4, 5, 6 start 25, 15 and 5 ms late
    assert stats["skipped_periods"] == 0
    assert stats["period_error_ms"]["max"] == pytest.approx(25.0)


def test_a_long_stall_skips_ahead_and_counts_the_periods() -> None:
    now = FakeTime(T0)
    stall = (CATCH_UP_PERIODS + 5) * 0.01
    loop = Recorder(FakeBus(now), clock(now), end_t=T0 + 0.5, work_s={2: stall})
    stats = loop.run()
    assert stats["skipped_periods"] == CATCH_UP_PERIODS + 5
    assert stats["ticks"] + stats["skipped_periods"] == 49


def test_a_stop_signal_ends_the_loop_with_final_figures() -> None:
    now = FakeTime(T0)
    stop = StopFlag()

    class StopAtThird(Recorder):
        def on_tick(self, k: int, late_s: float) -> bool:
            super().on_tick(k, late_s)
            if len(self.at) == 3:
                stop.set()
            return True

    stats = StopAtThird(FakeBus(now), clock(now), stop=stop).run()
    assert stats["ticks"] == 3 and stats["stopped_by"].startswith("signal")


def test_window_counter_tells_late_from_missing() -> None:
    w = WindowCounter()
    for n in (0, 1, 0, 2, 0, 0, 1, 1):
        for _ in range(n):
            w.arrived()
        w.close()
    assert (w.missing, w.late) == (3, 1)  # the leading empty period is before the first frame


def test_percentiles_are_the_nearest_rank_to_one_bin_above() -> None:
    p = Percentiles()
    for i in range(1, 201):
        p.add(i / 10_000)  # 0.1 .. 20 ms
    s = p.summary()
    assert s is not None and s["n"] == 200 and s["max"] == 20.0
    assert 10.0 <= s["p50"] <= 10.0 + Percentiles.BIN_S * 1e3
    assert 19.8 <= s["p99"] <= 19.8 + Percentiles.BIN_S * 1e3
    assert Percentiles().summary() is None


def test_a_stall_beyond_the_histogram_keeps_its_exact_maximum() -> None:
    p = Percentiles()
    for _ in range(99):
        p.add(0.0001)
    p.add(0.75)  # a 750 ms stall
    s = p.summary()
    assert s is not None and s["max"] == 750.0 and s["p50"] <= 0.11


def _valve(counter: int, mv: int) -> can.Message:
    data = bytearray(codec.valve_command_pack(codec.ValveCommand(0, counter, mv)))
    e2e.protect(dbc.VALVE_COMMAND_ID, data, counter)
    return can.Message(arbitration_id=dbc.VALVE_COMMAND_ID, data=data, is_extended_id=False)


def test_the_plant_measures_the_round_trip_and_holds_the_newest_command() -> None:
    now = FakeTime(T0 + 0.0001)
    arrivals = [(T0 + 0.0107, _valve(1, 1500)), (T0 + 0.0209, _valve(2, -800))]
    bus = FakeBus(now, arrivals)
    bridge = BridgeNode(bus, Plant(PlantParams()))  # type: ignore[arg-type]
    plant = PlantProgram(bus, bridge, clock(now), epoch=T0, end_t=T0 + 0.04)  # type: ignore[arg-type]
    stats = plant.run()
    assert bus.ids_sent() == [dbc.PLANT_FEEDBACK_ID] * 3
    assert stats["reply_latency_ms"]["max"] == pytest.approx(0.9)
    assert stats["reply_latency_ms"]["p50"] == pytest.approx(0.7)
    assert stats["commands_used"] == 2 and bridge.voltage_v == pytest.approx(-0.8)
    assert stats["missing_commands"] == 0


def _feedback(counter: int, pos_um: int = 50_000) -> can.Message:
    data = bytearray(
        codec.plant_feedback_pack(codec.PlantFeedback(0, counter, 0, 0, pos_um + 1000, 5000, 5000))
    )
    e2e.protect(dbc.PLANT_FEEDBACK_ID, data, counter)
    return can.Message(arbitration_id=dbc.PLANT_FEEDBACK_ID, data=data, is_extended_id=False)


def _firmware(
    now: FakeTime, arrivals: list[tuple[float, can.Message]], trigger: str, phase_s: float
) -> tuple[FirmwareProgram, FakeBus]:
    bus = FakeBus(now, arrivals)
    driver = QueuedDriver(bus)  # type: ignore[arg-type]
    node = FirmwareNode(driver)
    return FirmwareProgram(
        bus,
        node,
        driver,
        clock(now, phase_s),
        trigger=trigger,  # type: ignore[arg-type]
        end_t=T0 + 0.1,
    ), bus


def test_the_frame_trigger_replies_on_arrival_and_its_timer_covers_silence() -> None:
    now = FakeTime(T0)
    arrivals = [(T0 + 0.0103 + 0.01 * i, _feedback(i + 1)) for i in range(4)]  # then silence
    fw, bus = _firmware(now, arrivals, "frame", 0.005)
    stats = fw.run()
    valve_at = [t for t, m in bus.sent if m.arbitration_id == dbc.VALVE_COMMAND_ID]
    assert valve_at[:4] == pytest.approx([T0 + 0.0103 + 0.01 * i for i in range(4)])
    assert stats["reply_latency_ms"]["max"] == 0.0  # the fake clock does not move during a step
    assert stats["watchdog_ticks"] >= 4  # the silent periods still tick: feedback ages out
    assert stats["state"] == "READY" and stats["missing_feedback"] >= 4


def test_the_timer_trigger_uses_the_newest_position_at_its_tick() -> None:
    now = FakeTime(T0)
    arrivals = [(T0 + 0.0004 + 0.01 * i, _feedback(i + 1)) for i in range(1, 10)]
    fw, bus = _firmware(now, arrivals, "timer", 0.003)
    stats = fw.run()
    valve_at = [t for t, m in bus.sent if m.arbitration_id == dbc.VALVE_COMMAND_ID]
    phases_ms = [((t - T0) * 1e3 + 5.0) % 10.0 - 5.0 for t in valve_at]
    assert phases_ms == pytest.approx([3.0] * len(valve_at), abs=1e-3)
    assert stats["reply_latency_ms"]["p50"] == pytest.approx(2.6)
    assert fw.node.state == STATE_READY


def test_the_timer_trigger_takes_an_on_time_position_after_late_ones() -> None:
    """Seen in a run of separate processes: positions 6 and 7 came just after the firmware's
    tick, position 8 on time beside 7; every later position was refused until the feedback
    timed out (SAFE), although none was lost or more than a period late."""
    now = FakeTime(T0)
    late = {6: 0.0035, 7: 0.0035}
    arrivals = [(T0 + 0.01 * i + late.get(i, 0.0004), _feedback(i)) for i in range(1, 10)]
    fw, _ = _firmware(now, arrivals, "timer", 0.003)
    stats = fw.run()
    assert stats["rejected"] == {} and stats["timeouts"] == 0
    assert fw.node.state == STATE_READY


def test_the_frame_triggers_second_step_in_a_period_is_not_a_period() -> None:
    """Positions 3 and 6 come after the watchdog's tick (+5 ms) and get their own steps: two
    steps in each of those periods, and every position is still on time for the alive-counter
    rule (counted as periods, the two extra steps made the last positions look stale)."""
    now = FakeTime(T0)
    late = {3: 0.0068, 6: 0.0068}
    arrivals = [(T0 + 0.01 * i + late.get(i, 0.0003), _feedback(i)) for i in range(1, 10)]
    fw, bus = _firmware(now, arrivals, "frame", 0.005)
    stats = fw.run()
    assert stats["watchdog_ticks"] >= 2  # periods 3 and 6: the watchdog ran before the position
    assert stats["rejected"] == {} and stats["timeouts"] == 0
    assert fw.node.state == STATE_READY
    # one VALVE_COMMAND a period: the late position's step sends nothing (two in one period,
    # two counts ahead, are refused as ahead of time by the plant, and so is what follows)
    periods = [
        math.floor((t - T0) / 0.01) for t, m in bus.sent if m.arbitration_id == dbc.VALVE_COMMAND_ID
    ]
    assert len(periods) == len(set(periods)) and {3, 6} <= set(periods)


def _status(counter: int, state: int) -> can.Message:
    data = bytearray(
        codec.controller_status_pack(codec.ControllerStatus(0, counter, state, 0, 0, 0, 0, 0, 0))
    )
    e2e.protect(dbc.CONTROLLER_STATUS_ID, data, counter)
    return can.Message(arbitration_id=dbc.CONTROLLER_STATUS_ID, data=data, is_extended_id=False)


def test_the_host_starts_at_the_epoch_and_rearms_a_safe_firmware_once() -> None:
    now = FakeTime(T0)
    epoch = T0 + 0.05
    sc = load("paper-tracking", duration_s=0.2)
    states = [STATE_RUN] * 6 + [STATE_SAFE] * 6 + [STATE_READY] * 3 + [STATE_RUN] * 10
    arrivals = [(epoch + 0.004 + 0.01 * i, _status(i & 0xF, s)) for i, s in enumerate(states)]
    bus = FakeBus(now, arrivals)
    host = HostProgram(bus, sc, clock(now, SETPOINT_PHASE_S), epoch=epoch)  # type: ignore[arg-type]
    stats = host.run()
    setpoints = [(t, m) for t, m in bus.sent if m.arbitration_id == dbc.SETPOINT_ID]
    assert len(setpoints) == sc.n_ticks == stats["setpoints_sent"]
    assert setpoints[0][0] == pytest.approx(epoch + SETPOINT_PHASE_S)
    enables = [codec.setpoint_unpack(m.data).enable for _, m in setpoints]
    assert enables.count(0) == 1 and stats["rearms"] == 1
    assert stats["firmware_state_entries"] == {"RUN": 2, "SAFE": 1, "READY": 1}


def _trial_marks(bus: FakeBus, epoch: float) -> list[int]:
    """The scenario ticks of the SETPOINT frames the host sent with TrialStart."""
    return [
        round((t - epoch - SETPOINT_PHASE_S) / 0.01)
        for t, m in bus.sent
        if m.arbitration_id == dbc.SETPOINT_ID and codec.setpoint_unpack(m.data).trial_start
    ]


def test_a_trial_start_in_periods_the_host_skipped_goes_out_on_its_next_frame() -> None:
    """A stall of 15 periods just before trial 1's start (CI: a real-time learn measured 29
    of 30 trials, one TrialStart lost with the periods the host skipped): the host's next
    SETPOINT carries it, and the event log says so."""
    now = FakeTime(T0)
    epoch = T0 + 0.05
    sc = load("fast-cycle")
    start = sc.trial_starts[1]
    sc = load("fast-cycle", duration_s=(start + 40) * dbc.PERIOD_S)

    class Stalling(HostProgram):
        def on_tick(self, k: int, late_s: float) -> bool:
            i = round((self.clock.deadline(k) - self.clock.phase_s - self.epoch) / 0.01)
            more = super().on_tick(k, late_s)
            if i == start - 3:
                now.t += 0.15  # held for 15 periods: more than the loop catches up
            return more

    bus = FakeBus(now)
    host = Stalling(bus, sc, clock(now, SETPOINT_PHASE_S), epoch=epoch)  # type: ignore[arg-type]
    stats = host.run()
    marks = _trial_marks(bus, epoch)
    assert stats["skipped_periods"] > 0 and stats["trial_starts_carried"] == 1
    assert len(marks) == 2 and marks[0] == 0 and start < marks[1] <= start + 15, marks
    assert stats["events"]["by_kind"].get("trial_start_carried") == 1


def test_a_trial_start_whose_setpoint_the_bus_refused_goes_out_on_the_next_frame() -> None:
    now = FakeTime(T0)
    epoch = T0 + 0.05
    start = load("fast-cycle").trial_starts[1]
    sc = load("fast-cycle", duration_s=(start + 10) * dbc.PERIOD_S)

    class Refusing(FakeBus):
        def send(self, msg: can.Message, timeout: float | None = None) -> None:
            i = round((self.now.t - epoch - SETPOINT_PHASE_S) / 0.01)
            if msg.arbitration_id == dbc.SETPOINT_ID and i == start:
                raise can.CanOperationError("no buffer space (a test's)")
            super().send(msg, timeout)

    bus = Refusing(now)
    host = HostProgram(bus, sc, clock(now, SETPOINT_PHASE_S), epoch=epoch)  # type: ignore[arg-type]
    stats = host.run()
    marks = _trial_marks(bus, epoch)
    assert marks == [0, start + 1] and stats["trial_starts_carried"] == 1
    assert stats["send_errors"] == 1


def test_a_re_arm_pulse_that_did_not_get_through_is_repeated_while_safe_persists() -> None:
    """Seen in a loaded CI-like run: the one Enable = 0 frame was refused in the burst after
    a machine stall, and the firmware ended the run in SAFE with the host sending Enable = 1."""
    from host.nodes.sender import REARM_RETRY_PERIODS, HostSender

    sc = load("paper-tracking", duration_s=5.0)
    bus = can.Bus(interface="virtual", channel="rearm-retry", receive_own_messages=False)
    try:
        sender = HostSender(bus, sc)
        enables = []
        for k in range(2 * REARM_RETRY_PERIODS + 10):
            sender.note_state(STATE_SAFE if 5 <= k < 2 * REARM_RETRY_PERIODS + 5 else STATE_RUN)
            (sp, *_) = sender.send(k, k * dbc.PERIOD_S)
            enables.append(codec.setpoint_unpack(bytes(sp.data)).enable)
    finally:
        bus.shutdown()
    pulses = [k for k, e in enumerate(enables) if e == 0]
    assert pulses == [5, 5 + REARM_RETRY_PERIODS]
    assert sender.rearms == 1 and sender.rearm_retries == 1


def test_a_status_frame_failing_its_e2e_check_does_not_start_a_re_arm() -> None:
    """A corrupt CONTROLLER_STATUS saying SAFE is not the firmware's word: no Enable = 0 pulse
    (it would interrupt a running controller); the same frame intact starts one."""
    from dbc import e2e
    from dbc.codec import codec as dbc_codec
    from host.nodes.sender import HostSender

    status = dbc_codec(dbc.CONTROLLER_STATUS_ID)
    fields = {"Crc": 0, "AliveCounter": 3, "NodeState": STATE_SAFE, "ActiveController": 0,
              "FaultFlags": 1, "TrackingError": 0, "RejectedFrames": 0, "TimeoutCount": 0,
              "OverrunCount": 0}  # fmt: skip
    safe = bytearray(status.encode(fields))
    e2e.protect(dbc.e2e_data_id(dbc.CONTROLLER_STATUS_ID), safe, 3)
    corrupt = bytearray(safe)
    corrupt[4] ^= 0x01
    sc = load("paper-tracking", duration_s=1.0)
    bus = can.Bus(interface="virtual", channel="status-e2e", receive_own_messages=False)
    try:
        sender = HostSender(bus, sc)
        assert sender.take_status(dbc.CONTROLLER_STATUS_ID, bytes(corrupt)) is None
        assert sender.take_status(dbc.CONTROLLER_STATUS_ID, bytes(safe[:-1])) is None
        assert sender.take_status(dbc.SETPOINT_ID, bytes(safe)) is None
        (sp, *_) = sender.send(0, 0.0)
        assert codec.setpoint_unpack(bytes(sp.data)).enable == 1 and sender.rearms == 0
        assert sender.take_status(dbc.CONTROLLER_STATUS_ID, bytes(safe)) == STATE_SAFE
        (sp, *_) = sender.send(1, dbc.PERIOD_S)
        assert codec.setpoint_unpack(bytes(sp.data)).enable == 0 and sender.rearms == 1
    finally:
        bus.shutdown()


# -- every late period explained, and logged with its time -------------------------------


class FakeRunQueue:
    """Run-queue readings a test scripts: ``waits[i]`` seconds waited before wake ``i``."""

    def __init__(self, waits: dict[int, float]) -> None:
        self.waits = waits
        self.i = 0
        self.total = 0.0

    def read(self) -> tuple[float, float]:
        self.total += self.waits.get(self.i, 0.0)
        self.i += 1
        return 0.0, self.total

    def close(self) -> None:
        pass


class Stalled(Recorder):
    """A tick that takes ``work_s`` of wall time, ``cpu_s`` of it on the CPU."""

    def __init__(self, *args, cpu_s: dict[int, float] | None = None, **kwargs) -> None:  # noqa: ANN002, ANN003
        self.cpu_used = 0.0
        self.cpu_s = cpu_s or {}
        super().__init__(*args, cpu=lambda: self.cpu_used, **kwargs)

    def on_tick(self, k: int, late_s: float) -> bool:
        self.cpu_used += self.cpu_s.get(len(self.at) + 1, 0.0)
        return super().on_tick(k, late_s)


class FakeContext:
    """What a test scripts to happen after the ``i``-th mark (1: the loop's start, 2: the
    idle part after the first tick, ...): ``steal[i]`` s taken from CPU 1 (the kernel's
    counts in whole 10 ms ticks), ``preempted[i]`` involuntary switches.  A tick that
    overruns leaves no idle part, so no mark: the window runs from the last one."""

    def __init__(
        self, steal: dict[int, float] | None = None, preempted: dict[int, int] | None = None
    ) -> None:
        from host.nodes.sched import MissContext

        self.steal_s = steal or {}
        self.preempted = preempted or {}
        self.marks = 0
        self.cpu1 = 0.0
        self.switches = 0
        self.real = MissContext(
            stat_path="/nonexistent", usage=self._usage, cpu=lambda: 1, mono=lambda: 0.0
        )
        self.real.steal = self._steal  # type: ignore[method-assign]

    def _steal(self) -> tuple[float, ...]:
        return (0.0, math.floor(self.cpu1 / 0.01 + 1e-9) * 0.01)

    def _usage(self) -> tuple[int, int, int]:
        return self.switches, 0, 0

    def mark(self) -> None:
        self.real.mark()
        self.marks += 1
        self.cpu1 += self.steal_s.get(self.marks, 0.0)
        self.switches += self.preempted.get(self.marks, 0)

    def since(self):  # noqa: ANN201
        return self.real.since()

    def close(self) -> None:
        self.real.close()


def _run_stalled(tmp_path, **kwargs):  # noqa: ANN001, ANN003, ANN202
    from host.nodes.realtime import StatsFile, events_path, read_events
    from host.nodes.sched import Granted

    now = FakeTime(T0)
    stats = StatsFile(tmp_path / "n.json", mono=now)
    runq = kwargs.pop("runq", FakeRunQueue({}))
    context = kwargs.pop("context", FakeContext())
    loop = Stalled(
        FakeBus(now), clock(now), end_t=T0 + 0.1, stats=stats, runq=runq, context=context, **kwargs
    )
    granted = Granted("fifo", "SCHED_FIFO", 10, 0, True, (0, 1))
    final = loop.run(granted)
    stats.events.close()
    return final, read_events(events_path(tmp_path / "n.json"))


def test_a_period_late_because_the_process_waited_to_run_is_not_scheduled(tmp_path) -> None:  # noqa: ANN001
    # wake 3 comes 5 ms late, and the kernel says the process waited 4.5 ms to run
    final, events = _run_stalled(tmp_path, work_s={2: 0.015}, runq=FakeRunQueue({3: 0.0045}))
    (e,) = [e for e in events if e["kind"] == "overrun"]
    assert e["cause"] == "not_scheduled" and e["late_ms"] == pytest.approx(5.0)
    assert e["waited_ms"] == pytest.approx(4.5)
    assert final["overruns"] == final["overruns_not_scheduled"] == 1


def test_a_period_late_after_the_nodes_own_work_is_its_own(tmp_path) -> None:  # noqa: ANN001
    final, events = _run_stalled(tmp_path, work_s={2: 0.015}, cpu_s={2: 0.015})
    (e,) = [e for e in events if e["kind"] == "overrun"]
    assert e["cause"] == "own_work" and e["work_cpu_ms"] == pytest.approx(15.0)
    assert final["overruns_own_work"] == 1


def test_a_period_late_with_neither_a_wait_nor_work_is_the_machines(tmp_path) -> None:  # noqa: ANN001
    # the tick took 15 ms of wall time but no CPU, and the process never waited: a stall
    final, events = _run_stalled(tmp_path, work_s={2: 0.015})
    (e,) = [e for e in events if e["kind"] == "overrun"]
    assert e["cause"] == "machine"
    assert e["t"] == pytest.approx(T0 + 0.03, abs=1e-4)  # the deadline it missed


def test_a_late_period_carries_the_steal_preemptions_and_faults_over_it(tmp_path) -> None:  # noqa: ANN001
    context = FakeContext(preempted={2: 2})
    final, events = _run_stalled(
        tmp_path, work_s={2: 0.015}, runq=FakeRunQueue({3: 0.0045}), context=context
    )
    (e,) = [e for e in events if e["kind"] == "overrun"]
    assert e["cause"] == "not_scheduled"
    assert e["steal_ms"] == 0.0 and e["steal_ms_by_cpu"] == [0.0, 0.0]
    assert e["preempted"] == 2 and e["faults"] == [0, 0] and e["cpu"] == 1


def test_a_period_late_while_the_hypervisor_took_the_cpu_is_the_vm_hosts(tmp_path) -> None:  # noqa: ANN001
    # wake 3 comes 15 ms late; the kernel says it waited 14 ms, and CPU 1 lost 20 ms of
    # steal over the period (at least 10 ms, the counts being in 10 ms ticks)
    context = FakeContext(steal={2: 0.02})
    final, events = _run_stalled(
        tmp_path, work_s={2: 0.025}, runq=FakeRunQueue({3: 0.014}), context=context
    )
    e = next(e for e in events if e["kind"] == "overrun")
    assert e["cause"] == "hypervisor" and e["steal_ms"] == pytest.approx(20.0)
    assert e["steal_ms_by_cpu"] == [0.0, pytest.approx(20.0)]
    assert final["overruns_hypervisor"] == 1 and final["overruns_not_scheduled"] == 0


def test_one_tick_of_steal_does_not_outweigh_a_measured_run_queue_wait(tmp_path) -> None:  # noqa: ANN001
    # one tick could be any steal from 0 to 20 ms: the wait the kernel measured stands
    context = FakeContext(steal={2: 0.01})
    final, events = _run_stalled(
        tmp_path, work_s={2: 0.025}, runq=FakeRunQueue({3: 0.014}), context=context
    )
    e = next(e for e in events if e["kind"] == "overrun")
    assert e["cause"] == "not_scheduled" and e["steal_ms"] == pytest.approx(10.0)


def test_a_stall_with_no_wait_and_any_steal_is_the_hypervisors(tmp_path) -> None:  # noqa: ANN001
    context = FakeContext(steal={2: 0.01})
    final, events = _run_stalled(tmp_path, work_s={2: 0.015}, context=context)
    (e,) = [e for e in events if e["kind"] == "overrun"]
    assert e["cause"] == "hypervisor"


def test_a_wait_that_did_not_make_the_period_late_is_logged_too(tmp_path) -> None:  # noqa: ANN001
    final, events = _run_stalled(tmp_path, runq=FakeRunQueue({4: 0.003}))
    assert [e["kind"] for e in events] == ["waited"] and final["overruns"] == 0


def test_late_and_missing_frames_are_logged_at_their_periods() -> None:
    seen: list[tuple[float, str, str]] = []
    w = WindowCounter("PLANT_FEEDBACK", lambda t, kind, frame: seen.append((t, kind, frame)))
    for i, n in enumerate((1, 0, 2, 1, 0, 0, 1)):
        for _ in range(n):
            w.arrived()
        w.close(T0 + i * 0.01)
    assert [(round((t - T0) * 100), kind) for t, kind, _ in seen] == [
        (1, "missing"), (2, "late"), (4, "missing"), (5, "missing"),
    ]  # fmt: skip
    assert {f for _, _, f in seen} == {"PLANT_FEEDBACK"}


def test_the_event_log_keeps_a_bounded_number_and_a_cut_line_is_left_out(tmp_path) -> None:  # noqa: ANN001
    from host.nodes.realtime import EventLog, read_events

    path = tmp_path / "e.jsonl"
    log = EventLog(path, limit=3)
    for i in range(5):
        log.add(T0 + i, "overrun", late_ms=float(i))
    log.close()
    assert [e["late_ms"] for e in read_events(path)] == [0.0, 1.0, 2.0]
    assert log.dropped == 2 and log.figures()["by_kind"] == {"overrun": 5}
    with path.open("a") as f:
        f.write('{"t": 1, "kind": "ov')  # a node killed mid-line
    assert len(read_events(path)) == 3


def test_the_start_line_gives_epoch_and_end_on_the_grid() -> None:
    from host.base.errors import UsageError
    from host.nodes.cli import parse_start

    assert parse_start("start 1700000000.004 1700000020.5\n") == (
        pytest.approx(1700000000.00), 1700000020.5,
    )  # fmt: skip
    assert parse_start("start 1700000000.01 -")[1] is None
    for bad in ("go 1 2", "start", "start x", "start 1 2 3", "start nan"):
        with pytest.raises(UsageError):
            parse_start(bad)


def test_a_node_waiting_for_its_start_line_stops_on_a_signal_or_its_deadline() -> None:
    from host.base.errors import BenchError
    from host.nodes.cli import read_start

    r, w = os.pipe()
    with os.fdopen(r) as stream, os.fdopen(w, "w") as writer:
        stop = StopFlag()
        stop.set()
        assert read_start(stop, stream=stream, timeout=5.0) is None
        with pytest.raises(BenchError, match="no start line"):
            read_start(StopFlag(), stream=stream, timeout=0.05)
        writer.write("start 1700000000.0 -\n")
        writer.flush()
        assert read_start(StopFlag(), stream=stream, timeout=5.0) == (1700000000.0, None)


def test_periods_started_late_back_to_back_after_an_overrun_are_catching_up(tmp_path) -> None:  # noqa: ANN001
    # a 35 ms stall in tick 2 with the process waiting the whole time: tick 3 is not
    # scheduled, ticks 4 and 5 run back to back without waiting, catching up
    final, events = _run_stalled(tmp_path, work_s={2: 0.035}, runq=FakeRunQueue({3: 0.035}))
    causes = [e["cause"] for e in events if e["kind"] == "overrun"]
    assert causes == ["not_scheduled", "catching_up", "catching_up"]


def test_work_held_in_its_middle_is_logged_as_a_stall(tmp_path) -> None:  # noqa: ANN001
    final, events = _run_stalled(tmp_path, work_s={5: 0.004})  # 4 ms of wall, no CPU
    (e,) = [e for e in events if e["kind"] == "stalled"]
    assert e["wall_ms"] == pytest.approx(4.0) and e["cpu_ms"] == 0.0


def test_posted_figures_are_written_on_the_stats_writer_thread_and_the_final_write_waits(
    tmp_path, monkeypatch
) -> None:  # noqa: ANN001
    """A real-time loop posts its figures; encoding and the disk happen on a thread of their
    own (a write on the loop's thread took 3.8-10.5 ms and made deadline misses)."""
    import json
    import threading
    import time

    from host.nodes import realtime
    from host.nodes.realtime import StatsFile, events_path, read_events

    writers: list[str] = []
    slow = threading.Event()
    real = realtime.write_json

    def recording(path, data, **kw):  # noqa: ANN001, ANN003, ANN202
        writers.append(threading.current_thread().name)
        slow.wait(timeout=5)
        real(path, data, **kw)

    monkeypatch.setattr(realtime, "write_json", recording)
    stats = StatsFile(tmp_path / "n.json")
    stats.events.add(1.0, "overrun", late_ms=2.0)
    stats.post({"ticks": 1})  # returns while the writer is held in its write
    assert stats.due() is False
    deadline = time.monotonic() + 5.0
    while not writers and time.monotonic() < deadline:
        time.sleep(0.005)
    assert writers == ["stats-writer"]  # the writer took it, and waits in its write
    stats.post({"ticks": 2})  # replaces the figures not yet written
    slow.set()
    stats.events.add(2.0, "overrun", late_ms=3.0)
    stats.write({"ticks": 3, "final": True})  # after the posted write, on this thread
    stats.events.close()
    assert writers[0] == "stats-writer" and writers[-1] == threading.current_thread().name
    assert json.loads((tmp_path / "n.json").read_text()) == {"ticks": 3, "final": True}
    assert [e["late_ms"] for e in read_events(events_path(tmp_path / "n.json"))] == [2.0, 3.0]


def test_events_added_while_the_writer_flushes_are_all_written(tmp_path) -> None:  # noqa: ANN001
    import threading

    from host.nodes.realtime import EventLog, read_events

    log = EventLog(tmp_path / "e.jsonl")

    def add(n0: int) -> None:
        for i in range(2000):
            log.add(float(n0 + i), "x")

    threads = [threading.Thread(target=add, args=(n * 10_000,)) for n in range(3)]
    for t in threads:
        t.start()
    while any(t.is_alive() for t in threads):
        log.flush()
    for t in threads:
        t.join()
    log.close()
    assert len(read_events(tmp_path / "e.jsonl")) == 6000 == log.written
