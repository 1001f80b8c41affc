"""Measurement in bench tests: ``@pytest.mark.measure``, ``bench.measured``, ``expect_measured``.

The measured values are the firmware's own (the valve command it measured is the one on the
bus at the same tick, on the model, the C build and a firmware in its own process); each
verdict is truthful (a lost sample is INCONCLUSIVE, and so is a test on a device that
cannot measure, with the device's answer; a variable not measured is an error); the test's
measurement is kept beside its trace as MF4.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from firmware_model.measurements import MEAS_BY_NAME
from host.analysis.measurement import Measurement
from host.analysis.verdict import Check, Verdict
from host.base.errors import InputError
from host.benchtest.benchfile import load
from host.benchtest.daq import Measured, judge, qualify
from host.benchtest.record import Unsupported
from host.benchtest.session import BenchSession

pytest_plugins = ["pytester"]
U = MEAS_BY_NAME["law_output_uv"]


def _m(t: list[float], v: list[float], lost: str | None = None) -> Measured:
    return Measured(U, tuple(t), tuple(v), tuple(round(x * 1e6) for x in v), 0.01, lost)


# ------------------------------------------------------------------ judging
def test_every_sample_in_the_window_is_judged_and_the_first_miss_fails() -> None:
    m = _m([0.0, 0.01, 0.02, 0.03], [1.0, 2.0, 13.0, 1.0])
    ok = judge(m.between(0, 0.02), "abs<=", 12.0, None, longest=None, title="t", start_s=0,
               end_s=0.02)  # fmt: skip
    assert ok.verdict is Verdict.PASS and "all 2 samples" in ok.detail
    bad = judge(m, "abs<=", 12.0, None, longest=None, title="t", start_s=0, end_s=0.04)
    assert bad.verdict is Verdict.FAIL and bad.t_s == 0.02 and bad.measured == 13.0


def test_longest_counts_consecutive_samples_each_one_period() -> None:
    m = _m([k * 0.01 for k in range(8)], [12, 12, 0, 12, 12, 12, 0, 12])
    assert m.longest(lambda v: v >= 12) == (0.03, 0.03)
    c = judge(m, ">=", 12, None, longest=0.02, title="t", start_s=0, end_s=0.08)
    assert c.verdict is Verdict.FAIL and c.measured == 0.03 and c.t_s == 0.03
    assert judge(m, ">=", 12, None, longest=0.03, title="t", start_s=0,
                 end_s=0.08).verdict is Verdict.PASS  # fmt: skip


def test_a_gap_or_an_empty_window_is_inconclusive_never_a_pass() -> None:
    gap = _m([0.0, 0.01, 0.04], [1.0, 1.0, 1.0]).between(0, 1)
    assert gap.lost is not None and "2 sample(s)" in gap.lost
    c = judge(gap, "abs<=", 12, None, longest=None, title="t", start_s=0, end_s=1)
    assert c.verdict is Verdict.INCONCLUSIVE and "the check alone said PASS" in c.detail
    none = judge(_m([], []), "abs<=", 12, None, longest=None, title="t", start_s=0, end_s=1)
    assert none.verdict is Verdict.INCONCLUSIVE and "no sample" in none.detail
    lost = _m([0.0], [1.0], lost="3 of 9 DTOs the firmware sent were not decoded")
    assert qualify(Check("x", Verdict.FAIL, "d"), (lost,)).verdict is Verdict.INCONCLUSIVE
    assert qualify(Check("x", Verdict.PASS, "d"), (_m([0.0], [1.0]),)).verdict is Verdict.PASS


# ------------------------------------------------------------------ on the devices
@pytest.mark.parametrize(
    "device",
    ["model", pytest.param("c", marks=pytest.mark.c),
     pytest.param("process", marks=[pytest.mark.slow, pytest.mark.processes])],
)  # fmt: skip
def test_the_measured_command_is_the_one_on_the_bus_at_the_same_tick(
    tmp_path: Path, device: str
) -> None:
    if device == "c":
        from tests.helpers.c_twin import need_c

        need_c()
    s = BenchSession(load(device), tmp_path)
    s.measure(["valve_command", "law_output", "active_controller"])
    with s:
        s.start(setpoint=0.0, controller="PID")
        s.drive(setpoint=0.15)
        s.run(2.0)
        got = s.measured("valve_command")
        bus = s.samples("ValveVoltage")
        assert len(got.t_s) == s.bench.k and got.lost is None  # every tick, from tick 0
        on_bus = dict(zip(bus.t_s, bus.values, strict=True))
        assert len(on_bus) > 150
        for t, v in zip(got.t_s, got.values, strict=True):
            if t in on_bus:
                assert v == pytest.approx(on_bus[t], abs=1e-9), t
        assert max(abs(v) for v in s.measured("law_output").values) == 12.0  # it saturated
        assert s.measured("active_controller").values[-1] == 1  # PID
        assert s.measured_gains()["u_max"] == 12.0
        check = s.expect_measured("law_output", "abs<=", 12.0)
        assert check.verdict is Verdict.PASS
        with pytest.raises(InputError, match="not measured in this test"):
            s.measured("pid_integrator")
        with pytest.raises(InputError, match="one master"):
            s.gains.read()
        with pytest.raises(Unsupported, match="cannot reboot"):
            s.reboot()
    back = Measurement.read_mf4(tmp_path / "measurements.mf4")  # kept beside the trace
    t_back, ch_back = back.channel("valve_command_mv")
    assert ch_back.raw == list(got.raw)
    assert t_back == pytest.approx(list(got.t_s), abs=1e-6)  # the times the test judged
    assert not (tmp_path / "measurements.journal.jsonl").exists()
    assert s.to_json()["measurement"]["problems"] == []


def test_a_measure_marker_with_an_unknown_name_is_refused_naming_the_choices(
    tmp_path: Path,
) -> None:
    s = BenchSession(load("model"), tmp_path)
    with pytest.raises(InputError, match="unknown variable 'pid_integrater'.*pid_integrator"):
        s.measure(["pid_integrater"])
    with pytest.raises(InputError, match="prescaler must be 1..255"):
        s.measure(["law_output"], prescaler=0)


TESTS = """
import pytest

@pytest.mark.measure("law_output")
def test_in_bounds(bench):
    bench.start(setpoint=0.0, controller="PID")
    bench.drive(setpoint=0.15)
    bench.run(1.0)
    bench.expect_measured("law_output", "abs<=", bench.measured_gains()["u_max"])

@pytest.mark.measure("law_output")
def test_out_of_bounds(bench):
    bench.start(setpoint=0.0, controller="PID")
    bench.drive(setpoint=0.15)
    bench.run(1.0)
    bench.expect_measured("law_output", "abs<=", 1.0, name="never over 1 V")

@pytest.mark.measure("law_output", prescaler=10)
def test_not_measured(bench):
    bench.run(0.1)
    bench.measured("pid_integrator")
"""


@pytest.mark.slow
def test_measured_bench_tests_give_pass_fail_and_error(pytester: pytest.Pytester) -> None:
    pytester.makepyfile(test_daq=TESTS)
    res = pytester.runpytest_subprocess("--bench-out", "out", "-p", "no:cacheprovider")
    res.assert_outcomes(passed=1, failed=1, errors=1)  # an ERROR in the call: pytest's error
    out = res.stdout.str()
    assert "session verdict: ERROR" in out
    data = json.loads((pytester.path / "out" / "results.json").read_text())
    verdicts = {t["nodeid"].rpartition("::")[2]: t["verdict"] for t in data["tests"]}
    assert verdicts == {"test_in_bounds": "PASS", "test_out_of_bounds": "FAIL",
                        "test_not_measured": "ERROR"}  # fmt: skip
    checks = json.loads(next((pytester.path / "out").glob("*out_of_bounds*/checks.json"))
                        .read_text())  # fmt: skip
    failed = next(c for c in checks["checks"] if c["name"] == "never over 1 V")
    assert failed["verdict"] == "FAIL" and failed["limit"] == "abs<= 1" and failed["unit"] == "V"
    assert checks["measurement"]["variables"] == ["law_output_uv"]
    assert Path(checks["measurement"]["file"]).is_file()


@pytest.mark.slow
@pytest.mark.processes
def test_a_device_that_cannot_measure_makes_the_test_inconclusive_with_its_answer(
    pytester: pytest.Pytester,
) -> None:
    head, first, *_ = TESTS.split("\n\n@pytest.mark.measure")
    pytester.makepyfile(test_daq=f"{head}\n\n@pytest.mark.measure{first}\n")  # test_in_bounds
    command = [sys.executable, "-P", "-m", "host", "firmware", "--no-xcp"]
    pytester.makefile(
        ".toml",
        noxcp=f'name = "no-xcp"\n[device]\nfirmware = "process"\ncommand = {json.dumps(command)}\n',
    )
    res = pytester.runpytest_subprocess(
        "--bench", "noxcp.toml", "--bench-out", "out", "-p", "no:cacheprovider", "-rs"
    )
    out = res.stdout.str()
    assert "1 inconclusive" in out.splitlines()[-1]  # a skip of its own kind, never a pass
    assert "session verdict: INCONCLUSIVE" in out
    checks = json.loads(next((pytester.path / "out").glob("*in_bounds*/checks.json")).read_text())
    assert checks["verdict"] == "INCONCLUSIVE"
    first = checks["checks"][0]
    assert first["verdict"] == "INCONCLUSIVE" and first["name"] == "measure law_output_uv"
    assert first["detail"].startswith("the device cannot measure over XCP DAQ: CONNECT")
