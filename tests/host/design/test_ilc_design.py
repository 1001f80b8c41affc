"""The learning ILC's design check (host.design.learning) against what the learning does."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from scipy import signal

from firmware_model.controllers import LearningIlc, learning_dc_ok
from firmware_model.params import PARAM_BY_NAME, Params
from host.design import learning as ilc_design
from tests.helpers.float_laws import FloatIlc58, FloatPid
from tests.helpers.hyp import heavy, light
from tests.helpers.linear import LINEAR_PLANT_GAINS, LINEAR_PLANT_POLE, linear_plant_run

N = 200


def linear_plant() -> tuple[np.ndarray, np.ndarray]:
    """The exact model of tests/firmware_model/test_controllers.py's plant:
    y_i = y_(i-1) + 0.01 v_(i-1)."""
    a = LINEAR_PLANT_POLE
    return np.array([0.0, 0.0, 0.01 * 0.05 * (1 - a)]), np.convolve([1.0, -1.0], [1.0, -a])


@heavy
@given(st.lists(st.floats(-0.01, 0.01), min_size=1, max_size=60))
def test_feedback_transfer_functions_are_the_float_laws(errors: list[float]) -> None:
    for select, law in ((0, FloatIlc58), (1, FloatPid)):
        p = Params(lilc_fb_select=select)
        b, a = ilc_design.feedback_tf(p)
        ref = law(p)
        ref.track(0.0, 0.0)  # from rest, as lfilter starts (|e| <= 10 mm: never saturated)
        want = [ref.step(e) for e in errors]
        np.testing.assert_allclose(signal.lfilter(b, a, errors), want, atol=1e-9)


def test_the_check_tells_a_converging_design_from_a_diverging_one_on_the_linear_plant() -> None:
    designed = Params(lilc_trial_len=N, **LINEAR_PLANT_GAINS)
    defaults = Params(lilc_trial_len=N, lilc_sat_pct=100)  # designed for the pneumatic plant
    good = ilc_design.convergence(designed, linear_plant())
    bad = ilc_design.convergence(defaults, linear_plant())
    assert good.loop_stable and good.converges and good.norm < 0.7
    assert not bad.converges and bad.norm > 2
    rms_good = linear_plant_run(LearningIlc(designed), 10, N)[0]
    rms_bad = linear_plant_run(LearningIlc(defaults), 10, N)[0]
    assert all(b < a for a, b in zip(rms_good, rms_good[1:], strict=False))
    assert max(rms_bad[3:]) > 2 * rms_bad[0]


def test_the_loop_identified_from_trials_gives_the_exact_models_figures() -> None:
    p = Params(lilc_trial_len=N, **LINEAR_PLANT_GAINS)
    _, ys, us = linear_plant_run(LearningIlc(p), 8, N)
    model = ilc_design.identify(ys, us, list(range(0, 8 * N, N)))
    assert model.fit > 0.999 and model.trials == (1, 2, 3, 4, 5)
    exact = ilc_design.convergence(p, linear_plant())
    found = ilc_design.convergence(p, model.tf())
    assert abs(found.norm - exact.norm) < 0.01 and abs(found.at_hz - exact.at_hz) < 0.5


def test_identification_needs_three_equal_trials() -> None:
    for starts in ([0, 10], [0, 10, 25]):
        try:
            ilc_design.identify([0.0] * 40, [0.0] * 40, starts)
        except ValueError:
            continue
        raise AssertionError(f"{starts} was accepted")


def _raw(name: str) -> st.SearchStrategy[int]:
    p = PARAM_BY_NAME[name]
    return st.integers(p.min_raw, p.max_raw)


@light
@given(_raw("lilc_lp_q16"), _raw("lilc_forget_q16"), _raw("ilc_alpha_q16"), st.integers(1, 120))
def test_the_learning_ilcs_own_check_is_the_condition_at_dc(
    lp: int, forget: int, alpha: int, m1_v_per_m: int
) -> None:
    p = Params(
        lilc_lp_q16=lp, lilc_forget_q16=forget, ilc_alpha_q16=alpha, ilc_m1_q16=m1_v_per_m << 16
    )
    dc = ilc_design.convergence(p, linear_plant(), n_freq=2).dc
    if abs(dc - 1.0) > 1e-9:  # away from the boundary float and integer must agree
        assert learning_dc_ok(p) == (dc < 1.0)
