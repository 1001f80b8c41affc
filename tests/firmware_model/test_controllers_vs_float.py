"""Fixed-point laws against their float reference (helpers.float_laws) on the same errors.

Stated bounds, in microvolts of controller output (the valve command LSB is 1 mV):

* ILC eq. 58: 2 uV.  One rounding of <= 0.5 uV per step, decaying by 0.75 per
  step: <= 0.5 / (1 - 0.75) = 2 uV; gains 60 and 0.75 are exact in Q16.
* PID eq. 60: 25 uV for |e| <= 50 mm while the output does not saturate.  P and I
  round once each (<= 1 uV, the Q32 integrator is exact to 1e-9); D rounds twice
  per step and its Q16 coefficient b is off by <= 2**-17 V/m, both decaying by
  a = Tf/(Tf+T) = 0.926: <= (1 + 2**-17 * 1e5) / (1 - a) ~= 23 uV.
* Learning ILC, the trial-end update alone (:meth:`LearningIlc.learn`): 1 uV, one LSB
  of the stored feedforward, per sample.  The learning filter is exact in Q16; the
  Q-filter's two passes keep Q16 in their state and Q7 between them, so the only
  rounding that matters is the last one, to uV (<= 0.5 uV; see its docstring).
* Learning ILC, whole trials: 5 uV over 4 trials of 30 samples: the feedback's 2 uV
  plus <= 1 uV per update (three of them), which the Q-filter does not amplify.

Saturated PID runs are excluded from the PID bound: conditional integration is a
discontinuous decision, and two outputs within 1 uV of the 12 V limit may freeze
the integrator in one model and not in the other.
"""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from firmware_model.controllers import E_ABS_MAX_UM, Ilc58, LearningIlc, Pid
from firmware_model.params import PARAM_BY_NAME, Params
from tests.helpers.float_laws import FloatIlc58, FloatLearningIlc, FloatPid
from tests.helpers.hyp import light

ILC_BOUND_UV = 2.0
PID_BOUND_UV = 25.0
LILC_UPDATE_BOUND_UV = 1.0
LILC_BOUND_UV = 5.0

errors_full = st.lists(st.integers(-E_ABS_MAX_UM, E_ABS_MAX_UM), min_size=1, max_size=300)
errors_50mm = st.lists(st.integers(-50_000, 50_000), min_size=1, max_size=300)


def _max_dev(fixed, ref, errs: list[int]) -> float:  # noqa: ANN001
    return max(abs(fixed.step(e) - ref.step(e * 1e-6) * 1e6) for e in errs)


@light
@given(errors_full)
def test_ilc_fixed_point_stays_within_2_uv_of_float(errs: list[int]) -> None:
    assert _max_dev(Ilc58(Params()), FloatIlc58(Params()), errs) <= ILC_BOUND_UV + 1e-6


@pytest.mark.slow
@light
@given(errors_50mm)
def test_pid_fixed_point_stays_within_25_uv_of_float_unsaturated(errs: list[int]) -> None:
    fx, fl = Pid(Params()), FloatPid(Params())
    for e in errs:
        ref = fl.step(e * 1e-6)
        if abs(ref) >= 11.999:
            return  # saturation: outside the bound's scope (see module docstring)
        assert abs(fx.step(e) - ref * 1e6) <= PID_BOUND_UV


def test_pid_bound_holds_on_a_long_slow_ramp() -> None:
    errs = [round(40_000 * ((k % 400) / 200 - 1)) for k in range(4000)]
    assert _max_dev(Pid(Params()), FloatPid(Params()), errs) <= PID_BOUND_UV


@pytest.mark.slow
@light
@given(st.lists(st.integers(-20_000, 20_000), min_size=120, max_size=120))
def test_learning_ilc_fixed_point_stays_within_5_uv_of_float(errs: list[int]) -> None:
    p = Params(lilc_trial_len=30, lilc_sat_pct=100)
    fx, fl = LearningIlc(p), FloatLearningIlc(p)
    for k, e in enumerate(errs):
        start = 1 if k % 30 == 0 else 0
        assert abs(fx.step(e, start) - fl.step(e * 1e-6, start) * 1e6) <= LILC_BOUND_UV


def _raw(name: str) -> st.SearchStrategy[int]:
    p = PARAM_BY_NAME[name]
    return st.integers(p.min_raw, p.max_raw)


@st.composite
def learning_trials(draw: st.DrawFn) -> tuple[Params, list[int], list[int]]:
    """A parameter set, a stored feedforward within its limit and a recorded trial."""
    n = draw(st.integers(2, 80))
    ff_max_mv = draw(st.integers(0, 12_000))
    params = Params(
        lilc_trial_len=n,
        lilc_lp_q16=draw(_raw("lilc_lp_q16")),
        lilc_ld_q16=draw(_raw("lilc_ld_q16")),
        lilc_q_q16=draw(_raw("lilc_q_q16")),
        lilc_forget_q16=draw(_raw("lilc_forget_q16")),
        lilc_lead=draw(_raw("lilc_lead")),
        lilc_ff_limit_mv=ff_max_mv,
    )
    ff = st.integers(-1000 * ff_max_mv, 1000 * ff_max_mv)
    uff = draw(st.lists(ff, min_size=n, max_size=n))
    errs = draw(st.lists(st.integers(-E_ABS_MAX_UM, E_ABS_MAX_UM), min_size=n, max_size=n))
    return params, uff, errs


@pytest.mark.slow
@light
@given(learning_trials())
def test_learning_update_equals_its_float_reference_within_one_lsb(
    case: tuple[Params, list[int], list[int]],
) -> None:
    params, uff, errs = case
    fx, fl = LearningIlc(params), FloatLearningIlc(params)
    n = params.lilc_trial_len
    for i in range(n):
        fx.uff[i], fx.ebuf[i] = uff[i], errs[i]
        fl.uff[i], fl.ebuf[i] = uff[i] * 1e-6, errs[i] * 1e-6
    fx.learn()
    fl.learn()
    worst = max(abs(fx.uff[i] - fl.uff[i] * 1e6) for i in range(n))
    assert worst <= LILC_UPDATE_BOUND_UV + 1e-6
