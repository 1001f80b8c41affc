"""The learning ILC in the node and on the bench: it learns from good trials only and keeps it."""

from __future__ import annotations

import json
import struct
from collections.abc import Callable
from pathlib import Path

import pytest

from firmware_model import codec, e2e
from firmware_model.calibration import Calibration
from firmware_model.hal import CanFrame
from firmware_model.node import FAULT_LEARNING_FROZEN, REJ_CRC, STATE_RUN, STATE_SAFE
from firmware_model.params import PARAM_BY_NAME, Params
from host.commands.cli import main
from tests.helpers.node import Bench, bad_frames

N = 20
"""Trial length of the node tests (samples)."""
SP_UM = 50_500
"""Setpoint of the node tests: 0.5 mm above the harness's fixed 50 mm position."""


def trial(b: Bench, fault: Callable[[Bench], None] | None = None, sp_um: int = SP_UM) -> None:
    """One trial of N periods; ``fault`` replaces the tick at sample N // 2."""
    b.tick(b.sp_frame(sp_um=sp_um, select=2, trial=1), b.fb_frame())
    for i in range(1, N):
        if fault is not None and i == N // 2:
            fault(b)
        else:
            b.tick(b.sp_frame(sp_um=sp_um, select=2), b.fb_frame())


def running(params: Params | None = None) -> Bench:
    b = Bench(params or Params(lilc_trial_len=N))
    b.run(2, select=2)
    assert b.node.state == STATE_RUN
    return b


def stored(b: Bench) -> list[int]:
    return list(b.node.lilc.uff[:N])


def _no_feedback(b: Bench) -> None:
    b.tick(b.sp_frame(sp_um=SP_UM, select=2))


def _rejected_feedback(b: Bench) -> None:
    b.tick(b.sp_frame(sp_um=SP_UM, select=2), bad_frames(b)[REJ_CRC])


def _no_setpoint(b: Bench) -> None:
    b.tick(b.fb_frame())


def _valve_timeout(b: Bench) -> None:
    b.cf = (b.cf + 1) & 0xF
    data = bytearray(
        codec.plant_feedback_pack(
            codec.PlantFeedback(0, b.cf, 1, 0, b.pos_um + 1000, 5000, 5000)  # ValveTimeout = 1
        )
    )
    e2e.protect(codec.PLANT_FEEDBACK_FRAME_ID, data, b.cf)
    b.tick(b.sp_frame(sp_um=SP_UM, select=2), CanFrame(codec.PLANT_FEEDBACK_FRAME_ID, bytes(data)))


FAULTS = {
    "no feedback": _no_feedback,
    "rejected feedback": _rejected_feedback,
    "no setpoint": _no_setpoint,
    "valve timeout": _valve_timeout,
}


@pytest.mark.parametrize("fault", FAULTS.values(), ids=FAULTS.keys())
def test_a_trial_with_a_fault_does_not_update_the_stored_trial_and_the_next_good_one_does(
    fault: Callable[[Bench], None],
) -> None:
    b = running()
    trial(b)  # the first recorded trial, learned from at its end
    learned = stored(b)
    assert any(learned)
    trial(b, fault)
    assert b.status().fault_flags & FAULT_LEARNING_FROZEN
    assert stored(b) == learned
    assert (b.node.lilc.updates, b.node.lilc.frozen) == (1, 1)
    trial(b)
    assert stored(b) != learned and b.node.lilc.updates == 2
    assert not b.status().fault_flags & FAULT_LEARNING_FROZEN


def test_a_safe_entry_freezes_the_trial_and_the_stored_trial_survives_the_rearm() -> None:
    b = running()
    trial(b)
    learned = stored(b)

    def safe(b: Bench) -> None:
        for _ in range(3):  # the feedback timeout
            _no_feedback(b)
        assert b.node.state == STATE_SAFE
        b.run(10, sp_um=SP_UM, select=2, enable=0)  # the host re-arms: Enable low ...
        b.run(1, sp_um=SP_UM, select=2)  # ... then high: RUN again, mid-trial

    trial(b, safe)
    assert b.node.state == STATE_RUN
    assert stored(b) == learned and b.node.lilc.frozen == 1
    b.tick(b.sp_frame(sp_um=SP_UM, select=2, trial=1), b.fb_frame())
    assert b.node.lilc.ff_uv == learned[0] != 0  # the next trial plays what was learned
    for _ in range(N - 1):
        b.tick(b.sp_frame(sp_um=SP_UM, select=2), b.fb_frame())
    assert stored(b) != learned and b.node.lilc.updates == 2


def test_a_trial_saturated_beyond_lilc_sat_pct_is_not_learned_from() -> None:
    b = running()
    trial(b)
    learned = stored(b)
    trial(b, sp_um=201_000)  # 151 mm of error: 12 V on every sample but the first
    assert b.node.lilc.sat_count > N * 25 // 100
    assert stored(b) == learned and b.node.lilc.frozen == 1
    trial(b)
    assert b.node.lilc.updates == 2


def test_a_set_that_diverges_at_dc_never_learns_and_a_commit_that_fixes_it_learns_again() -> None:
    params = Params(lilc_trial_len=N)
    b = running(params)
    cal = Calibration(params)
    b.node.calibration = cal
    trial(b)
    learned = stored(b)
    _commit(cal, lilc_lp_q16=2000 << 16)  # issue 12's case: 2000 / 480 = 4.2 > 2 at DC
    b.run(1, sp_um=SP_UM, select=2)
    assert b.node.params.lilc_lp_q16 == 2000 << 16  # accepted: eq. 58 may run with it
    for _ in range(3):
        trial(b)
        assert b.status().fault_flags & FAULT_LEARNING_FROZEN
    assert stored(b) == learned and b.node.lilc.frozen >= 3
    _commit(cal, lilc_lp_q16=900 << 16)
    b.run(1, sp_um=SP_UM, select=2)
    trial(b)
    trial(b)
    assert stored(b) != learned and b.node.lilc.updates == 1 + 2


def test_learn_refuses_a_set_the_learning_ilc_would_not_learn_with(tmp_path: Path, capsys) -> None:  # noqa: ANN001
    scenario = tmp_path / "short.toml"
    scenario.write_text(
        SHORT_CYCLE.replace("lilc_trial_len = 100", "lilc_trial_len = 100\nlilc_lp = 2000")
    )
    assert main(["learn", "--scenario", str(scenario), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: short-cycle: the learning ILC will not learn with lilc_lp =")
    assert "Lp < 960 V/m" in err and not (tmp_path / "o").exists()


def _commit(cal: Calibration, **raw: int) -> None:
    for name, value in raw.items():
        p = PARAM_BY_NAME[name]
        cal.write_working(p.offset, struct.pack(p.fmt, value))
    assert cal.request_commit() is None


def test_the_stored_trial_survives_a_gain_commit_that_does_not_touch_it() -> None:
    params = Params(lilc_trial_len=N)
    b = running(params)
    cal = Calibration(params)
    b.node.calibration = cal
    trial(b)
    trial(b)
    learned = stored(b)
    _commit(cal, ilc_m0_q16=50 << 16, pid_kp_q16=80 << 16, lilc_lp_q16=400 << 16, lilc_q_q16=0)
    b.run(1, sp_um=SP_UM, select=2)  # the commit is taken at this tick
    assert b.node.params.lilc_lp_q16 == 400 << 16
    assert stored(b) == learned  # kept; the next update uses the new gains
    trial(b)
    assert stored(b) != learned and b.node.lilc.updates == 3
    _commit(cal, lilc_trial_len=N + 5)  # a trial of another length: the stored one cannot fit
    b.run(1, sp_um=SP_UM, select=2)
    assert not any(b.node.lilc.uff)


def test_power_on_clears_the_stored_trial() -> None:
    b = running()
    trial(b)
    assert any(stored(b))
    b.node.reset()
    assert not any(b.node.lilc.uff)


SHORT_CYCLE = """
name = "short-cycle"
controller = "learning_ilc"
expect = "clean"
start_m = 0.07
payload = [[0.0, 10.0]]
[[reference]]
ramp_to = 0.10
for_s = 0.3
[[reference]]
hold = 0.10
for_s = 0.2
[[reference]]
ramp_to = 0.07
for_s = 0.3
[[reference]]
hold = 0.07
for_s = 0.2
[gains]
lilc_trial_len = 100
[plant]
orientation = "vertical"
initial_position_m = 0.07
initial_p_a_pa = 3.0e5
"""


@pytest.mark.slow
def test_the_learning_curve_falls_on_the_bench(tmp_path: Path, capsys) -> None:  # noqa: ANN001
    scenario = tmp_path / "short.toml"
    scenario.write_text(SHORT_CYCLE)
    out = tmp_path / "out"
    args = ["learn", "--scenario", str(scenario), "--trials", "6", "--out", str(out)]
    # 6 trials: the growth goals need more than 20, so the verdict is INCONCLUSIVE (3)
    assert main([*args, "--epoch", "0"]) == 3
    report = json.loads((out / "learn.json").read_text())
    rms = report["rms_error_m"]
    assert len(rms) == 6
    # trial 1 is the first the firmware records (it enters RUN one tick into trial 0):
    # its feedforward plays from trial 2 on
    assert min(rms[3:]) < rms[1] / 4 and rms[-1] < rms[1] / 3
    assert report["run"]["clean"] and report["frozen_trials"] == []
    assert report["firmware_learning"] == {"trials": 5, "updates": 5, "frozen": 0}
    goals = {g["goal"].split(":")[0]: g["met"] for g in report["goals"]}
    assert goals["RMS error 10x lower than trial 0 within 20 trials"] is True
    assert goals["no growth"] is None  # six trials cannot tell ...
    assert report["good"] is False  # ... so the run is not called good
    for name in ("learning.png", "trials.png", "metrics.json", "trace.blf"):
        assert (out / name).stat().st_size > 0
    printed = capsys.readouterr().out
    assert "learning goals" in printed and "not evaluated" in printed


def test_learn_refuses_a_trial_the_firmware_does_not_learn_over(tmp_path: Path, capsys) -> None:  # noqa: ANN001
    scenario = tmp_path / "short.toml"
    scenario.write_text(SHORT_CYCLE.replace("lilc_trial_len = 100", "lilc_trial_len = 90"))
    out = tmp_path / "out"
    assert main(["learn", "--scenario", str(scenario), "--trials", "3", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.splitlines() == [
        "error: short-cycle: a trial is 100 samples (1 s) but the firmware learns over "
        "lilc_trial_len = 90 samples: set [gains] lilc_trial_len = 100 in the scenario"
    ]
    assert not out.exists()


def test_run_warns_when_the_firmware_learns_over_another_trial_length() -> None:
    from host.commands.run import _warnings
    from host.scenarios.scenario import load
    from host.studies.learn import trial_length_problem

    assert trial_length_problem(load("fast-cycle")) is None
    assert _warnings(load("repetitive-cycle")) == []
    shorter = load("fast-cycle").replace(gains={})  # the firmware's default N = 400
    (line,) = _warnings(shorter)
    assert "a trial is 170 samples (1.7 s)" in line and "lilc_trial_len = 400" in line
