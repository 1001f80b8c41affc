"""A bench test's bench: the API in the DBC's terms, its checks, and verdicts that keep the
bench's failures apart from the firmware's."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from host.analysis.verdict import Verdict
from host.base.errors import BenchError, InputError
from host.benchtest.benchfile import loads
from host.benchtest.record import RequirementFailed
from host.benchtest.session import BenchSession
from host.interfaces.faultspec import parse

MODEL = b'[device]\nfirmware = "model"\n'
LSB_M = 1e-6
"""One LSB of PositionSetpoint."""
REALTIME = b'[device]\nfirmware = "model"\n[clock]\nmode = "realtime"\n'


def session(tmp_path: Path, text: bytes = MODEL, **kw: object) -> BenchSession:
    return BenchSession(loads(text), tmp_path / "bench", **kw)  # type: ignore[arg-type]


def test_an_unknown_signal_fails_at_first_use_naming_the_nearest(tmp_path: Path) -> None:
    with session(tmp_path) as bench:
        with pytest.raises(InputError, match="did you mean NodeState"):
            bench.expect("NodeStat", "==", "RUN", within=0.1)
        with pytest.raises(InputError, match="did you mean VALVE_COMMAND"):
            bench.expect_absent("VALVE_COMAND", for_s=0.01)
        with pytest.raises(InputError, match="no value 'RUNNING'"):
            bench.expect("NodeState", "==", "RUNNING", within=0.1)
        assert bench.now == 0.0  # nothing ran: the names were refused first


def test_an_expectation_records_when_what_was_measured_and_its_limit(tmp_path: Path) -> None:
    with session(tmp_path) as bench:
        check = bench.start(setpoint=0.1, within=0.5)
    assert check.verdict is Verdict.PASS
    assert (check.t_s, check.measured, check.limit, check.unit) == (0.01, 0.01, "<= 0.5", "s")


def test_a_missed_expectation_raises_and_is_judged_fail(tmp_path: Path) -> None:
    with session(tmp_path) as bench:
        bench.start()
        with pytest.raises(RequirementFailed) as err:
            bench.expect("NodeState", "==", "SAFE", within=0.05)
        assert bench.now == pytest.approx(0.08)  # it ran its deadline's tick, no further
    assert err.value.check.verdict is Verdict.FAIL
    assert "not by 0.07 s" in err.value.check.detail
    assert bench.verdict is Verdict.FAIL


def test_a_reaction_is_timed_from_its_cause(tmp_path: Path) -> None:
    with session(tmp_path, faults=(parse("silent:node=plant,from=0.5,to=1"),)) as bench:
        bench.start()
        bench.run_to(0.5)
        bench.expect("NodeState", "==", "SAFE", within=0.03)  # at 0.52: the bench is at 0.53
        check = bench.expect("ValveVoltage", "==", 0.0, within=0.03, since=0.5)
    assert check.verdict is Verdict.PASS
    assert check.t_s == pytest.approx(0.52)
    assert check.measured == pytest.approx(0.02)


def test_the_host_sends_what_the_test_drives_from_the_next_period(tmp_path: Path) -> None:
    with session(tmp_path) as bench:
        bench.start(setpoint=0.05)
        bench.run(0.1)
        t = bench.now
        bench.drive(setpoint=0.12, payload=15.0, controller="PID")
        bench.run(0.05)
        sp = bench.samples("PositionSetpoint", t - 0.02, t + 0.05)
        kg = bench.samples("PayloadMass", t, t + 0.05)
        bench.expect("ActiveController", "==", "PID", within=0.02, since=t)
    assert sp.values == pytest.approx([0.05] * 2 + [0.12] * 5, abs=LSB_M)
    assert kg.values == pytest.approx([15.0] * 5)


def test_a_driven_value_outside_the_dbc_range_is_refused(tmp_path: Path) -> None:
    with session(tmp_path) as bench:
        with pytest.raises(InputError, match="PositionSetpoint: 0.25 m is outside"):
            bench.drive(setpoint=0.25)
        with pytest.raises(InputError, match="no controller 'PD'"):
            bench.drive(controller="PD")


def test_frames_the_test_sends_reach_the_firmware_and_the_trace(tmp_path: Path) -> None:
    with session(tmp_path) as bench:
        bench.start()
        bench.run(0.1)
        before = bench.latest("RejectedFrames")
        bench.send("SETPOINT", {"Enable": 1, "PositionSetpoint": 0.1}, crc=0x00)
        bench.send("SETPOINT", {"Enable": 1, "PositionSetpoint": 0.1}, extended=True)
        bench.send("PLANT_FEEDBACK", {"RodPosition": 0.1}, length=5)
        bench.run(0.03)
        after = bench.latest("RejectedFrames")
    sent = [r for r in bench.records if r.can_id == 0x120 and r.data[0] == 0x00]
    assert after - before == 2  # the bad CRC and the short one; the extended frame never counts
    assert sent, "the test's own frames are in the trace"


def test_a_played_scenario_drives_its_reference_and_returns_its_window(tmp_path: Path) -> None:
    with session(tmp_path) as bench:
        bench.drive(enable=True)
        start, end = bench.play("paper-tracking", run=False)
        bench.run(1.0)
        sp = bench.samples("PositionSetpoint", 0.0, 1.0)
    assert (start, end) == (0.0, 20.0)
    assert sp.values == pytest.approx([0.0] * 50 + [0.1] * 50, abs=LSB_M)  # 0 for 0.5 s, 0.1 m


def test_a_reboot_starts_the_firmware_from_its_nvm_image(tmp_path: Path) -> None:
    with session(tmp_path) as bench:
        bench.start()
        bench.send("SETPOINT", {"Enable": 1}, crc=0x00)
        bench.run(0.1)
        assert bench.latest("RejectedFrames") == 1
        bench.reboot()
        bench.expect("NodeState", "==", "READY", within=0.05)
        assert bench.latest("RejectedFrames") == 0


@pytest.mark.slow
def test_gains_are_refused_and_applied_as_judged_expectations(tmp_path: Path) -> None:
    with session(tmp_path) as bench:
        bench.start()
        refused = bench.gains.expect_refused({"ilc_m0": 61}, rule="SATURATION")
        applied = bench.gains.expect_applied({"ilc_m0": 55})
        assert bench.gains.read()["ilc_m0"] == 55.0
        with pytest.raises(RequirementFailed, match="refused by SATURATION, not RHO"):
            bench.gains.expect_refused({"ilc_m0": 61}, rule="RHO")
    assert refused.verdict is applied.verdict is Verdict.PASS
    assert "refused (SATURATION), set kept" in refused.detail


def test_an_external_device_that_never_answers_is_an_error_within_its_deadline(
    tmp_path: Path,
) -> None:
    text = (
        b'[device]\nfirmware = "external"\nanswer_timeout_s = 0.3\n[clock]\nmode = "realtime"\n'
        b'[bus]\ninterface = "virtual"\nchannel = "nobody-here"\n'
    )
    t0 = time.monotonic()
    with pytest.raises(BenchError, match="sent no CONTROLLER_STATUS within 0.3 s"):
        session(tmp_path, text).open()
    assert time.monotonic() - t0 < 5.0


@pytest.mark.realtime
def test_a_fail_while_the_bench_missed_its_deadlines_is_inconclusive(tmp_path: Path) -> None:
    with session(tmp_path, REALTIME) as bench:
        bench.start()
        bench.run(0.05)
        time.sleep(0.05)  # the bench's own stall: the next tick starts 50 ms late
        check = bench.expect("NodeState", "==", "SAFE", within=0.05)  # would be a FAIL
    assert check.verdict is Verdict.INCONCLUSIVE
    assert "the bench missed" in check.detail and "alone said FAIL" in check.detail
    assert bench.verdict is Verdict.INCONCLUSIVE


@pytest.mark.realtime
def test_a_pass_over_a_window_where_the_bench_stalled_is_inconclusive(tmp_path: Path) -> None:
    with session(tmp_path, REALTIME) as bench:
        bench.start()
        bench.run(0.02)

        def stall() -> None:
            time.sleep(0.05)

        bench.drive(setpoint=0.1)
        bench.bench.nodes.insert(0, _Once(stall))  # a tick of the bench that ran long
        check = bench.expect_always("NodeState", "==", "RUN", for_s=0.1)
    assert check.verdict is Verdict.INCONCLUSIVE
    assert "alone said PASS" in check.detail


class _Once:
    """A node that stalls the bench's loop once."""

    def __init__(self, fn):  # type: ignore[no-untyped-def]
        self.fn = fn

    def tick(self, k: int, t: float) -> None:
        if self.fn is not None:
            self.fn()
            self.fn = None


def test_a_fault_counts_what_it_gave_the_device_and_an_absent_fault_is_the_benchs_error(
    tmp_path: Path,
) -> None:
    spec = parse("malformed:kind=length,rate=2,ids=0x100,from=0.5,to=0.6")
    with session(tmp_path, faults=(spec,)) as bench:
        bench.start()
        bench.run_to(0.45)
        assert bench.fault_did("malformed", "injected") == 0
        bench.run_to(0.7)
        assert bench.fault_did("malformed", "injected") == 20  # 10 periods, 2 a period
        with pytest.raises(BenchError, match="no 'bad-crc' fault"):
            bench.fault_did("bad-crc", "corrupted")
