"""The two comparison laws of the paper (eq. 61 IT2 T-S fuzzy, T-S fuzzy observer) in fixed point.

Against their float references (helpers.float_laws) within one LSB (1 uV) at every
step of random error sequences, with take-overs; and no int64 overflow at the
worst cases their "Scaling and overflow" notes name: every product of these laws
goes through ``rshift_round`` / ``div_round``, so the tests wrap those two and
check each argument (with the rounding's headroom) stays inside int64.
"""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from firmware_model import controllers
from firmware_model.controllers import (
    E_ABS_MAX_UM,
    Q30_ONE,
    U_ABS_MAX_UV,
    It2Fuzzy,
    TsObserver,
    cos2_q30,
)
from firmware_model.fixedpoint import INT64_MAX
from firmware_model.params import PARAM_BY_NAME, Q16_ONE, Params
from tests.helpers.float_laws import FloatIt2Fuzzy, FloatTsObserver
from tests.helpers.hyp import light

LSB_UV = 1.0
"""The bound: one LSB of the controllers' output (1 uV)."""

errors = st.integers(-E_ABS_MAX_UM, E_ABS_MAX_UM)
gain = st.integers(PARAM_BY_NAME["it2_k1_q16"].min_raw, PARAM_BY_NAME["it2_k1_q16"].max_raw)
# one step: (error, None) or a take-over (error, applied command in uV)
steps = st.lists(
    st.tuples(errors, st.one_of(st.none(), st.integers(-U_ABS_MAX_UV, U_ABS_MAX_UV))),
    min_size=1,
    max_size=200,
)


def _drive(fixed, ref, seq) -> float:  # noqa: ANN001
    worst = 0.0
    for e, take_over in seq:
        if take_over is not None:
            fixed.track(take_over, e)
            ref.track(take_over * 1e-6, e * 1e-6)
        worst = max(worst, abs(fixed.step(e) - ref.step(e * 1e-6) * 1e6))
    return worst


def test_cos2_is_within_2_lsb_of_the_double_over_the_whole_error_range() -> None:
    worst = max(
        abs(cos2_q30(x * Q16_ONE) - math.cos(x * 1e-6) ** 2 * Q30_ONE)
        for x in range(-E_ABS_MAX_UM, E_ABS_MAX_UM + 1, 97)
    )
    assert worst <= 2.0


def test_it2_near_zero_is_the_linear_law_k1_plus_g1() -> None:
    law = It2Fuzzy(Params())
    assert law.step(1000) == round(5.8123 * 1000)  # 1 mm: K1 x, x_prev = 0
    assert abs(law.step(1000) - (5.8123 + 9.1279) * 1000) <= 1  # cos^2(1 mm) = 1 - 1e-6


@pytest.mark.slow
@light
@given(st.tuples(gain, gain, gain, gain), steps)
def test_it2_stays_within_one_lsb_of_float_at_every_step(gains, seq) -> None:  # noqa: ANN001
    names = ("it2_k1_q16", "it2_k2_q16", "it2_g1_q16", "it2_g2_q16")
    p = Params(**dict(zip(names, gains, strict=True)))
    assert _drive(It2Fuzzy(p), FloatIt2Fuzzy(p), seq) <= LSB_UV


@pytest.mark.slow
@light
@given(gain, gain, st.integers(0, Q16_ONE), steps)
def test_ts_observer_stays_within_one_lsb_of_float_at_every_step(k1, k2, obs_l, seq) -> None:  # noqa: ANN001
    # the observer's model is eq. 54's (the defaults); gains and correction at random
    p = Params(tso_k1_q16=k1, tso_k2_q16=k2, tso_l_q16=obs_l)
    assert _drive(TsObserver(p), FloatTsObserver(p), seq) <= LSB_UV


def test_ts_observer_with_full_correction_is_the_static_fuzzy_law() -> None:
    law = TsObserver(Params(tso_l_q16=Q16_ONE))
    for e in (1000, -50_000, 150_000):
        want = (5.37 * math.cos(e * 1e-6) ** 2 - 5.37 * math.sin(e * 1e-6) ** 2) * e
        assert abs(law.step(e) - want) <= 1.0


def test_take_over_starts_from_the_applied_command_and_decays_to_the_law() -> None:
    for law in (It2Fuzzy(Params()), TsObserver(Params())):
        law.step(10_000)
        law.track(3_000_000, 10_000)
        assert law.step(10_000) == 3_000_000
        ref = type(law)(Params())
        ref.track(0, 10_000)
        ref.transfer.reset()
        for _ in range(200):
            out, free = law.step(10_000), ref.step(10_000)
        assert abs(out - free) <= 1


# ------------------------------------------------------------------ overflow
def _check_int64(mp: pytest.MonkeyPatch) -> list[int]:
    """Wrap the laws' rounding primitives: every argument must fit int64 with headroom.

    Returns a one-element list holding the largest |argument| seen.
    """
    seen: list[int] = [0]
    real_shift, real_div = controllers.rshift_round, controllers.div_round

    def shift(x: int, n: int) -> int:
        assert abs(x) + (1 << (n - 1)) <= INT64_MAX, f"rshift_round({x}, {n}) overflows int64"
        seen[0] = max(seen[0], abs(x))
        return real_shift(x, n)

    def div(a: int, b: int) -> int:
        assert abs(a) + abs(b) // 2 <= INT64_MAX, f"div_round({a}, {b}) overflows int64"
        seen[0] = max(seen[0], abs(a))
        return real_div(a, b)

    mp.setattr(controllers, "rshift_round", shift)
    mp.setattr(controllers, "div_round", div)
    return seen


@pytest.fixture
def int64_checked(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    return _check_int64(monkeypatch)


def _extreme(name: str, high: bool) -> int:
    p = PARAM_BY_NAME[name]
    return p.max_raw if high else p.min_raw


@pytest.mark.parametrize("sign", [1, -1])
def test_it2_worst_case_gains_and_errors_do_not_overflow(int64_checked, sign: int) -> None:  # noqa: ANN001
    p = Params(
        it2_k1_q16=_extreme("it2_k1_q16", sign > 0),
        it2_k2_q16=_extreme("it2_k2_q16", sign < 0),
        it2_g1_q16=_extreme("it2_g1_q16", sign > 0),
        it2_g2_q16=_extreme("it2_g2_q16", sign < 0),
    )
    law = It2Fuzzy(p)
    for k in range(60):
        e = E_ABS_MAX_UM if k % 2 else -E_ABS_MAX_UM
        if k == 30:
            law.track(-U_ABS_MAX_UV, e)
        assert abs(law.step(e)) <= U_ABS_MAX_UV
    assert int64_checked[0] > 2**60  # the worst case was reached, not skipped


@pytest.mark.parametrize("obs_l", [0, Q16_ONE // 2, Q16_ONE])
def test_ts_observer_worst_case_model_and_errors_do_not_overflow(int64_checked, obs_l: int) -> None:  # noqa: ANN001
    p = Params(tso_k1_q16=_extreme("tso_k1_q16", True), tso_k2_q16=_extreme("tso_k2_q16", False),
               tso_a_q16=_extreme("tso_a_q16", True), tso_b_q16=_extreme("tso_b_q16", True),
               tso_l_q16=obs_l)  # fmt: skip
    law = TsObserver(p)
    for k in range(200):
        e = E_ABS_MAX_UM if (k // 7) % 2 else -E_ABS_MAX_UM
        if k == 100:
            law.track(U_ABS_MAX_UV, e)
        assert abs(law.step(e)) <= U_ABS_MAX_UV
        assert abs(law.ehat_q16) <= E_ABS_MAX_UM * Q16_ONE
    assert int64_checked[0] > 2**60


def _table_value(name: str) -> st.SearchStrategy[int]:
    p = PARAM_BY_NAME[name]
    return st.sampled_from([p.min_raw, p.max_raw]) | st.integers(p.min_raw, p.max_raw)


FUZZY_PARAMS = [n for n in PARAM_BY_NAME if n.startswith(("it2_", "tso_"))]


@pytest.mark.slow
@light
@given(st.fixed_dictionaries({n: _table_value(n) for n in FUZZY_PARAMS}), steps)
def test_fuzzy_laws_never_overflow_at_random_table_values(raw, seq) -> None:  # noqa: ANN001
    with pytest.MonkeyPatch.context() as mp:
        _check_int64(mp)
        for law in (It2Fuzzy(Params(**raw)), TsObserver(Params(**raw))):
            for e, take_over in seq:
                if take_over is not None:
                    law.track(take_over, e)
                assert abs(law.step(e)) <= U_ABS_MAX_UV
