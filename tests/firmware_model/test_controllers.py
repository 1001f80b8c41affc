"""Specification tests of the fixed-point control laws (firmware_model.controllers)."""

from __future__ import annotations

import pytest

from firmware_model.controllers import E_ABS_MAX_UM, LILC_BUFFER_BYTES, Ilc58, LearningIlc, Pid
from firmware_model.params import PARAM_BY_NAME, Params
from tests.helpers.linear import LINEAR_PLANT_GAINS, linear_plant_run

UV_PER_V = 1_000_000
MAX_GAINS = {
    n: PARAM_BY_NAME[n].max_raw
    for n in (
        "ilc_m0_q16",
        "ilc_m1_q16",
        "pid_kp_q16",
        "pid_ki_q16",
        "pid_kd_q16",
        "lilc_lp_q16",
        "lilc_ld_q16",
    )
}


# ------------------------------------------------------------------ ILC eq. 58
def test_ilc_zero_error_holds_zero_output() -> None:
    ilc = Ilc58(Params())
    assert all(ilc.step(0) == 0 for _ in range(100))


def test_ilc_first_sample_is_m0_times_error_and_second_adds_the_recursion() -> None:
    ilc = Ilc58(Params())
    assert ilc.step(1000) == 60_000  # 60 V/m * 1 mm = 60 mV
    assert ilc.step(1000) == 45_000 + 60_000 + 60_000  # 0.75 u + 60 e + 60 e_prev


def test_ilc_dc_gain_is_480_v_per_m() -> None:
    ilc = Ilc58(Params())
    for _ in range(200):
        u = ilc.step(1000)
    assert abs(u - 480_000) <= 1  # 480 V/m * 1 mm, within 1 uV


def test_ilc_saturates_at_12_v_and_stores_the_saturated_output() -> None:
    ilc = Ilc58(Params())
    assert ilc.step(201_000) == 12 * UV_PER_V  # 60 V/m * 201 mm = 12.06 V
    assert ilc.u_uv == 12 * UV_PER_V
    # the recursion continues from the saturated 12 V, not from 12.06 V
    assert ilc.step(-201_000) == 9 * UV_PER_V - 12_060_000 + 12_060_000
    assert ilc.step(-201_000) == -12 * UV_PER_V


def test_ilc_decay_from_saturation_is_0_75_per_sample() -> None:
    ilc = Ilc58(Params())
    ilc.track(12 * UV_PER_V, 0)
    outs = [ilc.step(0) for _ in range(4)]
    assert outs == [9_000_000, 6_750_000, 5_062_500, 3_796_875]


def test_ilc_accumulator_at_its_limits_saturates_without_overflow() -> None:
    ilc = Ilc58(Params(**{k: v for k, v in MAX_GAINS.items() if k.startswith("ilc")}))
    for k in range(50):
        e = E_ABS_MAX_UM if k % 2 else -E_ABS_MAX_UM
        acc = ilc.keep_q16 * ilc.u_uv + ilc.m0_q16 * e + ilc.m1_q16 * ilc.e_prev_um
        assert abs(acc) < 2**62
        assert abs(ilc.step(e)) <= 12 * UV_PER_V


# ------------------------------------------------------------------ PID eq. 60
def test_pid_zero_error_holds_zero_output() -> None:
    pid = Pid(Params())
    assert all(pid.step(0) == 0 for _ in range(100))


def test_pid_first_sample_has_no_derivative_kick() -> None:
    pid = Pid(Params())
    u = pid.step(10_000)  # 10 mm
    assert pid.d_uv == 0
    assert u == 1_000_000 + 1_000  # P 100 V/m * 10 mm + I 10 V/(m s) * 10 mm * 10 ms


def test_pid_derivative_of_a_step_decays_with_tf() -> None:
    pid = Pid(Params(pid_kp_q16=0, pid_ki_q16=0))
    pid.step(0)
    d0 = pid.step(1000)  # Kd/(Tf+T) * 1 mm = 1/0.135 V/m * 1 mm
    assert abs(d0 - 1000 / 0.135) <= 1
    d1 = pid.step(1000)
    assert abs(d1 - d0 * 0.125 / 0.135) <= 1


def test_pid_integrator_keeps_sub_millivolt_increments() -> None:
    pid = Pid(Params(pid_kp_q16=0, pid_kd_q16=0))
    for _ in range(1000):
        u = pid.step(1)  # 1 um adds 0.1 uV per sample
    assert u == 100  # 1000 * 0.1 uV: would stall at 0 in whole millivolts or microvolts


def test_pid_integrator_clamps_at_its_limit() -> None:
    pid = Pid(Params(pid_kp_q16=0, pid_kd_q16=0, pid_i_limit_mv=1000))
    for _ in range(2000):
        u = pid.step(100_000)
    assert u == 1_000_000


@pytest.mark.slow
def test_pid_anti_windup_freezes_the_integrator_in_saturation_and_recovers_at_once() -> None:
    pid = Pid(Params())
    pid.step(150_000)  # 15 V of P alone: saturated from the first sample
    i_start = pid.i_q32
    for _ in range(500):
        assert pid.step(150_000) == 12 * UV_PER_V
    assert pid.i_q32 == i_start  # no wind-up while pushing into the limit
    u = pid.step(-1000)  # error reverses: output leaves saturation on the next sample
    assert u < 0


def test_pid_integrates_out_of_saturation() -> None:
    pid = Pid(Params())
    pid.track(12 * UV_PER_V, 150_000)
    pid.step(150_000)
    i0 = pid.i_q32
    pid.step(-150_000)  # saturated low now, error negative: frozen; then a small error unfreezes
    pid.step(1)
    assert pid.i_q32 != i0


def test_pid_accumulators_at_their_limits_saturate_without_overflow() -> None:
    pid = Pid(
        Params(
            **{k: v for k, v in MAX_GAINS.items() if k.startswith("pid")},
            pid_tf_q16=PARAM_BY_NAME["pid_tf_q16"].min_raw,
        )
    )
    for k in range(200):
        e = E_ABS_MAX_UM if (k // 3) % 2 else -E_ABS_MAX_UM
        de = e - pid.e_prev_um
        for term in (
            pid.kp_q16 * e,
            pid.i_q32 + pid.ki_t_q32 * e,
            pid.a_q30 * pid.d_uv,
            pid.b_q16 * de,
        ):
            assert abs(term) < 2**62
        assert abs(pid.step(e)) <= 12 * UV_PER_V
        assert abs(pid.d_uv) <= 24 * UV_PER_V


def test_pid_track_is_bumpless() -> None:
    pid = Pid(Params())
    pid.track(3_000_000, 2000)
    u = pid.step(2000)
    assert abs(u - 3_000_000) <= 2_000 + 1  # only the new sample's Ki*T*e is added


# ------------------------------------------------------------------ learning ILC


def _linear_plant_trials(lilc: LearningIlc, trials: int, n: int) -> list[float]:
    return linear_plant_run(lilc, trials, n)[0]


def _trials(lilc: LearningIlc, errors: list[int], count: int) -> None:
    """``count`` trials, each with the same error sequence (one trial = len(errors) samples),
    the due update run after each period's output as the node does."""
    for _ in range(count):
        for i, e in enumerate(errors):
            lilc.step(e, 1 if i == 0 else 0)
            lilc.run_due_update()


def test_learning_ilc_buffer_memory_is_stated() -> None:
    assert LILC_BUFFER_BYTES == 8000


def test_learning_curve_decreases_monotonically_on_a_linear_plant() -> None:
    n = 200
    rms = _linear_plant_trials(LearningIlc(Params(lilc_trial_len=n, **LINEAR_PLANT_GAINS)), 12, n)
    assert rms[3] < 0.25 * rms[0]
    assert rms[-1] < 0.02 * rms[0]
    assert all(b < a for a, b in zip(rms, rms[1:], strict=False))


def test_first_trial_replays_zero_feedforward() -> None:
    lilc = LearningIlc(Params(lilc_trial_len=10))
    ilc = Ilc58(Params())
    errs = [1000 * k for k in range(10)]
    outs = [lilc.step(e, 1 if i == 0 else 0) for i, e in enumerate(errs)]
    assert outs == [ilc.step(e) for e in errs]


def test_the_stored_trial_changes_only_at_a_trial_end() -> None:
    n = 20
    lilc = LearningIlc(Params(lilc_trial_len=n))
    _trials(lilc, [500] * n, 1)
    learned = list(lilc.uff[:n])
    assert any(learned) and lilc.updates == 1
    for i in range(n - 1):  # the next trial reads uff[i] and records e[i], nothing else
        lilc.step(-700, 1 if i == 0 else 0)
        lilc.run_due_update()
        assert list(lilc.uff[:n]) == learned
    lilc.step(-700, 0)  # its last sample: the output first, then the update is due ...
    assert list(lilc.uff[:n]) == learned and lilc.update_due
    lilc.run_due_update()  # ... and runs
    assert list(lilc.uff[:n]) != learned and lilc.updates == 2


def test_the_q_filter_is_zero_phase_and_the_lead_shifts_by_l() -> None:
    n, j, lead = 60, 30, 6
    lilc = LearningIlc(Params(lilc_trial_len=n, lilc_lead=lead, lilc_ff_limit_mv=12000))
    lilc.ebuf[j] = 1000  # 1 mm at sample j, nothing else
    lilc.learn()
    ff = list(lilc.uff[:n])
    centre = j - lead
    assert ff.index(max(ff)) == centre
    assert all(abs(ff[centre - d] - ff[centre + d]) <= 1 for d in range(1, 20))
    # DC gain 1: the whole impulse is spread, not lost (600 V/m * 1 mm = 600 mV)
    assert abs(sum(ff) - 600_000) <= n


def test_learning_is_frozen_for_a_trial_with_missing_data_and_resumes_after() -> None:
    n = 20
    lilc = LearningIlc(Params(lilc_trial_len=n))
    _trials(lilc, [500] * n, 1)
    learned = list(lilc.uff[:n])
    lilc.step(500, 1)  # trial 2 starts ...
    lilc.note_missing()  # ... then loses a period: trial 2 is invalid
    assert lilc.trial_frozen
    for _ in range(n - 2):
        lilc.step(-700, 0)
    assert list(lilc.uff[:n]) == learned and lilc.frozen == 1 and lilc.updates == 1
    _trials(lilc, [500] * n, 1)  # trial 3 is valid: learning resumes
    assert list(lilc.uff[:n]) != learned and lilc.updates == 2


def test_a_trial_cut_short_is_not_learned_from() -> None:
    n = 20
    lilc = LearningIlc(Params(lilc_trial_len=n))
    _trials(lilc, [500] * n, 1)
    before = list(lilc.uff[:n])
    _trials(lilc, [500] * (n // 2), 1)  # stops half way: the next TrialStart comes early
    lilc.step(500, 1)
    assert list(lilc.uff[:n]) == before and lilc.frozen == 1


def test_a_trial_saturated_beyond_its_share_is_not_learned_from() -> None:
    n = 20
    lilc = LearningIlc(Params(lilc_trial_len=n, lilc_sat_pct=25))  # at most 5 saturated samples

    def errors(saturated: int) -> list[int]:
        # 201 mm saturates eq. 58 at 12 V; -201 mm right after brings it back to 9 V;
        # 0.5 mm over the trial's second half gives the update something to learn
        return [201_000] * saturated + [-201_000] + [0] * (9 - saturated) + [500] * 10

    _trials(lilc, errors(5), 1)
    assert lilc.sat_count == 5 and lilc.updates == 1 and not lilc.trial_frozen
    learned = list(lilc.uff[:n])
    assert any(learned)
    _trials(lilc, errors(6), 1)  # the 6th saturated sample freezes it
    assert lilc.sat_count == 6 and lilc.frozen == 1 and list(lilc.uff[:n]) == learned


def test_reset_keeps_the_stored_trial_forget_and_a_new_length_clear_it() -> None:
    n = 20
    lilc = LearningIlc(Params(lilc_trial_len=n))
    _trials(lilc, [500] * n, 1)
    learned = list(lilc.uff[:n])
    lilc.reset()  # entering RUN again
    lilc.init(Params(lilc_trial_len=n, lilc_lp_q16=300 << 16, pid_kp_q16=50 << 16))
    assert list(lilc.uff[:n]) == learned
    lilc.init(Params(lilc_trial_len=n + 1))
    assert not any(lilc.uff) and lilc.updates == 0
    _trials(lilc, [500] * (n + 1), 1)
    lilc.forget()
    assert not any(lilc.uff)


def test_feedforward_saturates_at_its_limit() -> None:
    n = 10
    lilc = LearningIlc(
        Params(
            lilc_trial_len=n,
            lilc_ff_limit_mv=500,
            lilc_lp_q16=MAX_GAINS["lilc_lp_q16"],
            lilc_sat_pct=100,
            ilc_alpha_q16=0,  # eq. 58 with an integrator: any Lp converges at DC
        )
    )
    _trials(lilc, [E_ABS_MAX_UM] * n, 5)
    assert max(lilc.uff[:n]) == 500_000


def test_learning_update_at_its_limits_stays_within_int32_and_int64() -> None:
    n = 50
    p = Params(
        lilc_trial_len=n,
        lilc_lp_q16=MAX_GAINS["lilc_lp_q16"],
        lilc_ld_q16=MAX_GAINS["lilc_ld_q16"],
        lilc_q_q16=PARAM_BY_NAME["lilc_q_q16"].max_raw,
        lilc_sat_pct=100,
    )
    lilc = LearningIlc(p)
    for i in range(n):
        lilc.uff[i] = 12_000_000 * (-1) ** i
        lilc.ebuf[i] = E_ABS_MAX_UM * (-1) ** (i // 3)
    lilc.learn()
    assert all(abs(v) <= 12_000_000 for v in lilc.uff[:n])
